"""Hungarian matching of current and goal objects on their static (non-position) blocks (paper Sec. 2.2).

Two solvers give the same assignment (the one of minimum total Euclidean cost):

- ``bruteforce``: all K! permutations scored at once in torch. For the K <= 6 objects of the push tasks this
  is a single gather + sum (K=3: 6 permutations, K=6: 720), runs on the tensors' device without a host sync,
  and is vmap-safe, which matters because TorchRL's ``TD3Loss`` vmaps the critic over its twin parameters.
- ``scipy``: ``scipy.optimize.linear_sum_assignment`` per batch element on CPU numpy; for larger K (cubic,
  not factorial). It cannot run inside ``vmap`` (use ``TD3Loss(..., deactivate_vmap=True)``).

``auto`` picks brute force up to ``BRUTEFORCE_MAX_K`` objects. Matching is not differentiable: costs are
computed from detached tensors.
"""
from __future__ import annotations

import itertools
from functools import lru_cache

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment

from blockrl.policies.common import select_slots

MATCHERS = ("auto", "bruteforce", "scipy")
BRUTEFORCE_MAX_K = 6


def matching_cost(current: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """Pairwise Euclidean distances ``[*, K, K]`` between ``current [*, K, F]`` and ``goal [*, K, F]`` (detached)."""
    current, goal = current.detach(), goal.detach()
    return (current.unsqueeze(-2) - goal.unsqueeze(-3)).pow(2).sum(-1).clamp_min(0).sqrt()


@lru_cache(maxsize=32)
def _permutations(k: int, device: str) -> torch.Tensor:
    """All K! permutations ``[K!, K]``, cached per device (no host-to-device copy per call)."""
    return torch.tensor(tuple(itertools.permutations(range(k))), dtype=torch.long, device=device)


def assign_bruteforce(cost: torch.Tensor) -> torch.Tensor:
    """Minimum-cost assignment by enumerating permutations: ``cost [*, K, K] -> perm [*, K]`` (row i -> column)."""
    k = cost.shape[-1]
    perms = _permutations(k, str(cost.device))  # [P, K]
    rows = torch.arange(k, device=cost.device)
    totals = cost[..., rows, perms].sum(-1)  # [*, P]
    return perms[totals.argmin(-1)]


def assign_scipy(cost: torch.Tensor) -> torch.Tensor:
    """Minimum-cost assignment with scipy's Hungarian solver per batch element (CPU numpy, not vmap-safe)."""
    if torch._C._functorch.is_batchedtensor(cost):
        raise RuntimeError(
            "scipy matching cannot run inside torch.func.vmap; use matcher='bruteforce' (K <= "
            f"{BRUTEFORCE_MAX_K}) or TD3Loss(..., deactivate_vmap=True)"
        )
    k = cost.shape[-1]
    flat = cost.reshape(-1, k, k).cpu().numpy()
    out = np.empty((flat.shape[0], k), dtype=np.int64)
    for b in range(flat.shape[0]):
        _, out[b] = linear_sum_assignment(flat[b])
    return torch.from_numpy(out).to(cost.device).reshape(*cost.shape[:-1])


def hungarian_match(cost: torch.Tensor, matcher: str = "auto") -> torch.Tensor:
    """Assignment ``perm [*, K]`` minimising ``sum_i cost[..., i, perm[i]]`` for square ``cost [*, K, K]``."""
    if cost.dim() < 2 or cost.shape[-1] != cost.shape[-2]:
        raise ValueError(f"cost must be [*, K, K], got {tuple(cost.shape)}")
    if matcher not in MATCHERS:
        raise ValueError(f"unknown matcher {matcher!r}; allowed values are {list(MATCHERS)}")
    if matcher == "bruteforce" or (matcher == "auto" and cost.shape[-1] <= BRUTEFORCE_MAX_K):
        return assign_bruteforce(cost)
    return assign_scipy(cost)


def match_goal_objects(
    current: torch.Tensor, goal: torch.Tensor, static_blocks, num_blocks: int, matcher: str = "auto"
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reorder goal objects so that goal object i is the one matched to current object i.

    ``current``/``goal``: ``[*, K, D]`` object slots of ``num_blocks`` blocks; matching compares only
    ``static_blocks``. Returns ``(goal_matched [*, K, D], perm [*, K])``; the gather is differentiable w.r.t.
    ``goal`` (only the choice of permutation is not).
    """
    static = tuple(int(b) for b in static_blocks)
    if not static:
        raise ValueError("matching needs at least one static (non-position) block")
    cur_s = select_slots(current.unflatten(-1, (num_blocks, -1)), static).flatten(-2)
    goal_s = select_slots(goal.unflatten(-1, (num_blocks, -1)), static).flatten(-2)
    perm = hungarian_match(matching_cost(cur_s, goal_s), matcher)
    matched = torch.gather(goal, -2, perm.unsqueeze(-1).expand_as(goal))
    return matched, perm
