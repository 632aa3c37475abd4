"""blockrl.envs."""
