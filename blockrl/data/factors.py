"""Ground-truth factor table for disentanglement metrics (DCI), aligned with the dataset's object order.

Row ``(s, k)`` describes object ``k`` of scene ``s``: the same object whose segmentation id is ``2 + k`` and whose
centre is ``object_pos[s, k]``, so a slot matched to object ``k`` (e.g. by mask overlap) reads its factors here.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict

from blockrl.envs.attributes import CLEVR_FACTOR_NAMES, FACTOR_NAMES

CONTINUOUS_FACTORS = ("x", "y")


def factor_names_for(num_categorical: int) -> tuple[str, ...]:
    """Categorical column names of ``object_factors`` with ``F`` columns (3: franka3d, 4: clevr3d)."""
    if num_categorical == len(FACTOR_NAMES):
        return FACTOR_NAMES
    if num_categorical == len(CLEVR_FACTOR_NAMES):
        return CLEVR_FACTOR_NAMES
    raise ValueError(f"object_factors has {num_categorical} columns; expected {len(FACTOR_NAMES)} "
                     f"{FACTOR_NAMES} or {len(CLEVR_FACTOR_NAMES)} {CLEVR_FACTOR_NAMES}")


def factor_table(td: TensorDict) -> tuple[torch.Tensor, tuple[str, ...]]:
    """``values [S,K,F']`` float32 and their ``names``: shape, size, color(, material) ids, then x, y (metres).

    Categorical columns hold integer ids (as floats; see :func:`is_categorical`); ``x``/``y`` are the object
    centre. Accepts a dataset TensorDict (``[S]``) or a loader batch (``[B]``): both carry ``object_factors``
    and ``object_pos``.
    """
    for key in ("object_factors", "object_pos"):
        if key not in td.keys():
            raise KeyError(f"factor_table needs {key!r}; the TensorDict holds {sorted(td.keys())}")
    factors = torch.as_tensor(td.get("object_factors"))
    pos = torch.as_tensor(td.get("object_pos"))
    if factors.shape[:-1] != pos.shape[:-1] or pos.shape[-1] != 3:
        raise ValueError(f"object_factors {tuple(factors.shape)} and object_pos {tuple(pos.shape)} do not align")
    names = factor_names_for(factors.shape[-1]) + CONTINUOUS_FACTORS
    values = torch.cat([factors.to(torch.float32), pos[..., :2].to(torch.float32)], dim=-1)
    return values, names


def is_categorical(name: str) -> bool:
    """Whether a factor-table column is a class id (classification) rather than a coordinate (regression)."""
    return name not in CONTINUOUS_FACTORS
