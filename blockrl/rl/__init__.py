"""blockrl.rl: goal-conditioned TD3 + HER as a library (factories, loss, exploration, evaluation, checkpoints)."""
