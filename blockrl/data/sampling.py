"""Per-scene randomness shared by the dataset generators.

Every scene draws from its own generator seeded by ``(seed, part, index)``, so a scene's content depends on
nothing else: not on worker count, chunk size, generation order or on how often a run was interrupted.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from blockrl.data.storage import PART_IDS


def scene_rng(seed: int, part: str, index: int) -> np.random.Generator:
    """The random generator of scene ``index`` of ``part`` (``train``/``test``) for a dataset ``seed``."""
    if part not in PART_IDS:
        raise ValueError(f"unknown part {part!r}; allowed values are {list(PART_IDS)}")
    return np.random.default_rng(np.random.SeedSequence([int(seed), PART_IDS[part], int(index)]))


def sample_positions(
    rng: np.random.Generator,
    radii: Sequence[float],
    low: Sequence[float],
    high: Sequence[float],
    gap: float = 0.01,
    max_tries: int = 1000,
) -> np.ndarray:
    """Non-overlapping ``[K,2]`` xy positions in the box ``[low, high]``, by rejection.

    Objects ``i`` and ``j`` keep ``|p_i - p_j| >= r_i + r_j + gap`` (``r`` = footprint radius).
    """
    low, high = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
    pos = np.zeros((len(radii), 2))
    for i, r in enumerate(radii):
        for _ in range(max_tries):
            p = rng.uniform(low, high)
            if all(np.linalg.norm(p - pos[j]) >= r + radii[j] + gap for j in range(i)):
                pos[i] = p
                break
        else:
            raise RuntimeError(
                f"could not place {len(radii)} objects of radii {list(radii)} without overlap in {low}..{high}; "
                "enlarge the placement area or use fewer/smaller objects"
            )
    return pos
