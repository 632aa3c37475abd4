"""Scripted demonstrations before learning (``rl.demo_episodes``; not in the paper, off by default).

Push is an exploration problem: few random episodes touch an object. :class:`~blockrl.envs.scripted.ScriptedPusher`
episodes (action noise ``rl.demo_noise``) fill a separate demonstration buffer, ``rl.demo_fraction`` of every batch
comes from it, and ``rl.bc_weight`` > 0 adds Q-filtered behaviour cloning on those rows. They count as env frames
and episodes."""
from __future__ import annotations

import math

import torch


def add_demonstrations(run, episodes: int) -> float:
    """Collect ``episodes`` scripted episodes into ``run.demo_buffer``; returns their success rate."""
    from blockrl.envs.scripted import ScriptedPusher

    if run.demo_buffer is None:
        raise ValueError("add_demonstrations needs rl.demo_episodes > 0 (it sizes the demonstration buffer)")
    pusher = ScriptedPusher(action_scale=run.task.action_scale, noise=float(run.rl["demo_noise"]))
    success = []
    for i in range(math.ceil(episodes / run.num_envs)):
        run.env.set_seed(run.iteration_seed(0) + 500_009 + 1013 * i)  # apart from the training iterations
        data = run.env.rollout(run.task.horizon, pusher, break_when_any_done=False)
        run.demo_buffer.extend(data)
        run.demo_buffer.assembler.reset()
        done = data["next", "done"].squeeze(-1)
        success.append(data["next", "is_success"].squeeze(-1)[done].float())
        run.state["frames"] += data.numel()
        run.state["episodes"] += int(done.sum())
    rate = torch.cat(success).mean().item()
    print(f"[blockrl-train] {run.demo_buffer.num_episodes} demonstration episodes ({run.state['frames']} "
          f"frames, success {rate:.2f}) in the demonstration buffer")
    return rate
