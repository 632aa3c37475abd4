"""The push task's definition in one place: goal distance, reward, success, episode length.

Every part that scores the task imports these: the env (:class:`~blockrl.envs.env.FrankaPushEnv`), hindsight
relabelling (:mod:`blockrl.replay.her`), the training diagnostics (:mod:`blockrl.rl.diagnostics`) and the
evaluation metrics (:mod:`blockrl.metrics.rl`).

- Reward (paper Eq. 11): ``r = -(1/K) sum_i ||g_i^d - g_i^a||_2`` over the objects' xy positions.
- Success (paper Eq. 12): every object within ``R`` of its goal (xy); ECRL's ``R`` is 4 cm.
- Episode length (ECRL): 30/50/100 steps for 1/2/3 objects; beyond 3 objects, 50 more steps per object (150 for 4),
  the step ECRL takes from 2 to 3 objects.

The functions take torch tensors or numpy arrays and compute in the caller's library and dtype, so the env's
float64 MuJoCo positions and the replay's float32 tensors give exactly the numbers they gave before this module.
Positions are ``[..., K, 2]`` (a trailing z is ignored).
"""
from __future__ import annotations

import numpy as np
import torch

#: ECRL's episode length per object count
ECRL_HORIZON: dict[int, int] = {1: 30, 2: 50, 3: 100}
#: steps added per object beyond ECRL's table (its step from 2 to 3 objects)
EXTRA_OBJECT_STEPS = 50
#: ECRL's success radius R (metres, xy)
SUCCESS_RADIUS = 0.04


def horizon_for(num_objects: int, horizon: int | None = None) -> int:
    """Episode length: ``horizon`` when given, else ECRL's 30/50/100 for 1/2/3 objects and
    ``100 + 50 * (K - 3)`` for ``K > 3`` objects."""
    if horizon is not None:
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1 (or None for ECRL's), got {horizon}")
        return int(horizon)
    k = int(num_objects)
    if k < 1:
        raise ValueError(f"num_objects must be >= 1, got {num_objects}")
    last = max(ECRL_HORIZON)
    return ECRL_HORIZON.get(k, ECRL_HORIZON[last] + EXTRA_OBJECT_STEPS * (k - last))


def goal_distance(achieved, desired):
    """``[..., K]`` xy distance of each object to its goal; ``achieved``/``desired`` ``[..., K, 2]`` (or ``3``)."""
    diff = desired[..., :2] - achieved[..., :2]
    if isinstance(diff, torch.Tensor):
        return torch.linalg.vector_norm(diff, dim=-1)
    return np.linalg.norm(diff, axis=-1)


def push_reward(achieved, desired):
    """Eq. 11, ``[...]``: minus the mean object-goal xy distance."""
    return -goal_distance(achieved, desired).mean(-1)


def is_success(achieved, desired, radius: float = SUCCESS_RADIUS):
    """Eq. 12, ``[...]`` bool: every object strictly within ``radius`` (metres) of its goal."""
    return (goal_distance(achieved, desired) < radius).all(-1)


def moved_objects(achieved: torch.Tensor, next_achieved: torch.Tensor, threshold: float) -> torch.Tensor:
    """Whether some object of each episode ``[..., L, K, 2]`` (torch; positions before and after every step)
    moved more than ``threshold`` metres (xy) from where it started; shape ``[...]``."""
    shift = goal_distance(next_achieved, achieved[..., :1, :, :])  # [..., L, K]
    return shift.flatten(-2).max(-1).values > threshold
