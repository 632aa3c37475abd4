"""Goal-conditioned RL metrics of the paper (App. A.3, Eq. 11-16; the five metrics of ECRL).

All functions take per-episode arrays (numpy or torch; returned as numpy):
- ``achieved`` / ``desired``: ``[E, K, 2]`` final object xy positions and their goals (metres),
- ``rewards``: ``[E, T]`` per-step rewards (or a list of E 1-D arrays for episodes of unequal length).
Distances, reward (Eq. 11) and success (Eq. 12) are :mod:`blockrl.envs.task`'s, computed here in float64.
"""
from __future__ import annotations

from typing import Iterable, Mapping, Sequence

import numpy as np

from blockrl.envs.task import goal_distance, is_success, push_reward

METRIC_NAMES: tuple[str, ...] = (
    "success_rate",
    "success_fraction",
    "avg_return",
    "max_obj_dist",
    "avg_obj_dist",
)


def _np(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _positions(achieved, desired) -> tuple[np.ndarray, np.ndarray]:
    a, d = _np(achieved), _np(desired)
    if a.shape != d.shape or a.ndim < 2 or a.shape[-1] < 2:
        raise ValueError(f"achieved {a.shape} and desired {d.shape} must both be [..., K, 2] positions")
    return a, d


def object_distances(achieved, desired) -> np.ndarray:
    """``[..., K]`` xy distance of each object to its goal; inputs ``[..., K, 2]`` (extra coords ignored)."""
    return goal_distance(*_positions(achieved, desired))


def reward(achieved, desired) -> np.ndarray:
    """Eq. 11: minus the mean object-goal distance, ``[...]``."""
    return push_reward(*_positions(achieved, desired))


def success(achieved, desired, radius: float) -> np.ndarray:
    """Eq. 12: 1 where every object is within ``radius`` of its goal, ``[...]``."""
    return is_success(*_positions(achieved, desired), radius).astype(np.float64)


def success_fraction(achieved, desired, radius: float) -> np.ndarray:
    """Eq. 13: the fraction of objects within ``radius`` of their goal, ``[...]``."""
    return (object_distances(achieved, desired) < radius).mean(axis=-1)


def average_return(rewards) -> np.ndarray:
    """Eq. 14: ``(1/T) sum_t r_t`` of each episode, ``[E]`` (episodes may differ in length T)."""
    if isinstance(rewards, (list, tuple)):
        if any(_np(r).size == 0 for r in rewards):
            raise ValueError("average_return: an episode has no reward")
        return np.asarray([float(_np(r).reshape(-1).mean()) for r in rewards])
    r = _np(rewards)
    if r.ndim != 2 or r.shape[1] == 0:
        raise ValueError(f"rewards must be [E, T] with T >= 1 (or a list of 1-D arrays); got {r.shape}")
    return r.mean(axis=1)


def max_object_distance(achieved, desired) -> np.ndarray:
    """Eq. 15: the furthest object from its goal at the end of each episode, ``[...]``."""
    return object_distances(achieved, desired).max(axis=-1)


def average_object_distance(achieved, desired) -> np.ndarray:
    """Eq. 16: the mean object-goal distance at the end of each episode, ``[...]``."""
    return object_distances(achieved, desired).mean(axis=-1)


def episode_metrics(final_achieved, final_desired, rewards, radius: float) -> dict[str, float]:
    """The five metrics averaged over E episodes (one seed's evaluation; paper Tables 2, 8, 9)."""
    a, d = _np(final_achieved), _np(final_desired)
    ret = average_return(rewards)
    if a.ndim != 3 or ret.shape[0] != a.shape[0]:
        raise ValueError(
            f"final positions must be [E, K, 2] for the same E episodes as rewards; got {a.shape} and {ret.shape[0]} episodes"
        )
    return {
        "success_rate": float(success(a, d, radius).mean()),
        "success_fraction": float(success_fraction(a, d, radius).mean()),
        "avg_return": float(ret.mean()),
        "max_obj_dist": float(max_object_distance(a, d).mean()),
        "avg_obj_dist": float(average_object_distance(a, d).mean()),
    }


def object_progress(start_achieved, final_achieved, desired, threshold: float = 0.02) -> dict[str, float]:
    """What the policy did to each object, not in the paper: a diagnostic of where learning stands.

    ``moved_objects``: the share of (episode, object) pairs whose object moved more than ``threshold`` (m) from
    its start; ``closer_objects``: the share that ended more than ``threshold`` closer to their goal than they
    started. With several objects, ``closer_object_<i>`` gives the latter per object slot ``i`` (1-based): a policy
    that pushes only one of them (say the slot its 1-object warm start knew) shows there before it shows in success.
    Inputs ``[E, K, 2]`` (extra coords ignored).
    """
    a0, a, d = _np(start_achieved), _np(final_achieved), _np(desired)
    if not (a0.shape == a.shape == d.shape) or a.ndim != 3 or a.shape[-1] < 2:
        raise ValueError(f"start {a0.shape}, final {a.shape} and desired {d.shape} must all be [E, K, 2] positions")
    moved = goal_distance(a, a0) > threshold
    closer = object_distances(a, d) < object_distances(a0, d) - threshold
    out = {"moved_objects": float(moved.mean()), "closer_objects": float(closer.mean())}
    if a.shape[1] > 1:
        out.update({f"closer_object_{i + 1}": float(c) for i, c in enumerate(closer.mean(axis=0))})
    return out


def mean_std_over_seeds(per_seed: Sequence[Mapping[str, float]], ddof: int = 0) -> dict[str, dict[str, float]]:
    """``{metric: {"mean", "std", "n"}}`` over seeds (the paper's ``mean +- std`` over 3 seeds).

    ``ddof=0`` is numpy's population std; pass ``ddof=1`` for the sample std. Metrics missing from some seed
    are reported over the seeds that have them.
    """
    per_seed = list(per_seed)
    if not per_seed:
        raise ValueError("mean_std_over_seeds needs at least one seed's metrics")
    keys: list[str] = []
    for m in per_seed:
        keys += [k for k in m if k not in keys]
    out = {}
    for k in keys:
        v = np.asarray([float(m[k]) for m in per_seed if k in m])
        std = float(v.std(ddof=ddof)) if v.size > ddof else float("nan")
        out[k] = {"mean": float(v.mean()), "std": std, "n": int(v.size)}
    return out


def format_mean_std(stats: Mapping[str, float], digits: int = 3) -> str:
    """``"0.967 ± 0.017"`` from a ``{"mean", "std"}`` entry."""
    return f"{stats['mean']:.{digits}f} \u00b1 {stats['std']:.{digits}f}"


def stack_episodes(episodes: Iterable[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Stack per-episode dicts (``achieved [K,2]``, ``desired [K,2]``) into ``[E, K, 2]`` arrays."""
    eps = list(episodes)
    if not eps:
        raise ValueError("no episodes")
    return {k: np.stack([_np(e[k]) for e in eps]) for k in eps[0]}
