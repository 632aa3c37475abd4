"""Evaluation of a deterministic actor on a batch of goals (paper Eq. 12-16)."""
from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase

from blockrl.rl.diagnostics import MOVED_M


@torch.no_grad()
def evaluate(env, actor, episodes: int, horizon: int, radius: float, seed: int,
             progress: bool = False) -> tuple[dict, TensorDictBase]:
    """Deterministic actor on ``episodes`` goals (in batches of the env's size); returns the five metrics
    (:func:`blockrl.metrics.rl.episode_metrics`), with ``progress`` also what happened to each object
    (:func:`blockrl.metrics.rl.object_progress`), and the stacked rollouts."""
    from blockrl.metrics.rl import episode_metrics, object_progress

    n = env.batch_size[0]
    rolls = []
    for i in range(math.ceil(episodes / n)):
        env.set_seed(seed + 7919 * i)
        rolls.append(env.rollout(horizon, actor, break_when_any_done=False, auto_reset=True))
    td = torch.cat(rolls, 0)[:episodes]
    nxt = td.get("next")
    # an episode can end before the horizon (an object pushed off the table): score each env's first episode
    done = nxt["done"].reshape(td.shape).clone()
    done[:, -1] = True
    end = done.float().argmax(1)
    rows = torch.arange(td.shape[0])
    rewards = [nxt["reward"][i, : int(end[i]) + 1, 0] for i in range(td.shape[0])]
    final, desired = nxt["achieved_goal"][rows, end], nxt["desired_goal"][rows, end]
    metrics = episode_metrics(final, desired, rewards, radius)
    if progress:
        metrics.update(object_progress(td["achieved_goal"][:, 0], final, desired, threshold=MOVED_M))
    return metrics, td
