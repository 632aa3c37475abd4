"""Adjusted Rand index and FG-ARI (paper Sec. 4.1; OSRT's foreground ARI on novel-view rays).

FG-ARI scores how well the Slot Mixer's per-ray slot assignment (argmax of its weights) partitions the
foreground: rays whose ground-truth id is in ``ignore_ids`` (by default only the background, id 0) are left
out, so the agent (id 1) and each object (2+i) are segments to recover.

Conventions (the same as ``sklearn.metrics.adjusted_rand_score`` wherever that is defined):
- a scene where both partitions are identical in the degenerate way (one segment and one cluster, e.g. one
  visible foreground object covered by one slot; or every ray its own segment and cluster) scores 1.0;
- one foreground segment split over several slots scores 0.0 (chance level, as sklearn);
- a scene with **no** foreground ray (all background) has no FG-ARI: it is ``nan`` per scene, and
  :func:`mean_ignoring_nan` leaves it out of the average (sklearn would return 1.0 on an empty labelling).
"""
from __future__ import annotations

from typing import Sequence

import torch


def _comb2(x: torch.Tensor) -> torch.Tensor:
    return x * (x - 1) / 2


def adjusted_rand_index(
    pred_labels: torch.Tensor,
    true_labels: torch.Tensor,
    mask: torch.Tensor | None = None,
    num_pred: int | None = None,
    num_true: int | None = None,
) -> torch.Tensor:
    """Batched ARI between two labellings, vectorised through the contingency table.

    Args:
        pred_labels: ``[B, R]`` int cluster ids in ``[0, num_pred)``.
        true_labels: ``[B, R]`` int segment ids in ``[0, num_true)``.
        mask: ``[B, R]`` bool, which points count (default all).
    Returns:
        ``[B]`` float64 ARI; ``nan`` for an item with no counted point.
    """
    if pred_labels.shape != true_labels.shape or pred_labels.dim() != 2:
        raise ValueError(
            f"ARI expects pred and true labels of the same shape [B, R]; got {tuple(pred_labels.shape)} "
            f"and {tuple(true_labels.shape)}"
        )
    if mask is None:
        mask = torch.ones_like(true_labels, dtype=torch.bool)
    elif mask.shape != true_labels.shape:
        raise ValueError(f"ARI mask {tuple(mask.shape)} must match labels {tuple(true_labels.shape)}")
    pred_labels, true_labels = pred_labels.long(), true_labels.long()
    if (pred_labels < 0).any() or (true_labels < 0).any():
        raise ValueError("ARI labels must be non-negative integer ids")
    num_pred = int(pred_labels.max()) + 1 if num_pred is None else num_pred
    num_true = int(true_labels.max()) + 1 if num_true is None else num_true
    w = mask.to(torch.float64)
    pred_oh = torch.nn.functional.one_hot(pred_labels, num_pred).to(torch.float64) * w[..., None]
    true_oh = torch.nn.functional.one_hot(true_labels, num_true).to(torch.float64)
    table = torch.einsum("brt,brp->btp", true_oh, pred_oh)  # contingency [B, T, P]
    n = table.sum(dim=(1, 2))
    index = _comb2(table).sum(dim=(1, 2))
    sum_true = _comb2(table.sum(dim=2)).sum(dim=1)
    sum_pred = _comb2(table.sum(dim=1)).sum(dim=1)
    pairs = _comb2(n)
    expected = torch.where(pairs > 0, sum_true * sum_pred / pairs.clamp_min(1), torch.zeros_like(pairs))
    max_index = (sum_true + sum_pred) / 2
    denom = max_index - expected
    # denom == 0 only when both partitions are one block each or all singletons: identical, ARI 1 (as sklearn).
    ari = torch.where(denom != 0, (index - expected) / torch.where(denom != 0, denom, 1.0), torch.ones_like(denom))
    return torch.where(n > 0, ari, torch.full_like(ari, float("nan")))


def fg_ari(
    slot_weights: torch.Tensor, segmentation: torch.Tensor, ignore_ids: Sequence[int] = (0,)
) -> torch.Tensor:
    """Foreground ARI of the mixer's slot assignment.

    Args:
        slot_weights: ``[B, R, N]`` Slot Mixer weights of each ray over the N slots (or any per-slot scores:
            only the argmax matters).
        segmentation: ``[B, R]`` ground-truth ids of the same rays (0 background, 1 agent, 2+i object i).
        ignore_ids: ground-truth ids left out (default the background).
    Returns:
        ``[B]`` FG-ARI per scene, ``nan`` where a scene has no foreground ray (see the module docstring).
    """
    if slot_weights.dim() != 3 or segmentation.shape != slot_weights.shape[:2]:
        raise ValueError(
            f"fg_ari expects slot_weights [B, R, N] and segmentation [B, R]; got {tuple(slot_weights.shape)} "
            f"and {tuple(segmentation.shape)}"
        )
    seg = segmentation.long()
    fg = torch.ones_like(seg, dtype=torch.bool)
    for i in ignore_ids:
        fg &= seg != int(i)
    pred = slot_weights.argmax(dim=-1)
    return adjusted_rand_index(pred, seg, fg, num_pred=slot_weights.shape[-1])


def mean_ignoring_nan(values: torch.Tensor) -> float:
    """Mean over the defined entries (``nan`` if none is defined)."""
    values = torch.as_tensor(values, dtype=torch.float64)
    ok = ~torch.isnan(values)
    return float(values[ok].mean()) if ok.any() else float("nan")
