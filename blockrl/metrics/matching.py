"""Which slot is which ground-truth object: Hungarian matching on masks (as SysBinder's evaluation).

DCI and the block analyses need, for each ground-truth object, the slot that represents it. Slots own rays by
the argmax of the Slot Mixer weights; each object owns the rays of its segmentation id; the assignment
maximises the total IoU (``scipy.optimize.linear_sum_assignment``), one distinct slot per object.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment


@dataclass
class SlotMatch:
    """Result of :func:`match_slots_to_objects` (all ``[B, K]``)."""

    slot_index: torch.Tensor  # long: the slot of each ground-truth object
    iou: torch.Tensor  # float: IoU of that slot's mask with the object's mask
    visible: torch.Tensor  # bool: the object owns at least one ray (else its match is arbitrary)


def slot_masks(slot_weights: torch.Tensor) -> torch.Tensor:
    """``[B, R, N]`` bool one-hot of the argmax slot of each ray."""
    if slot_weights.dim() != 3:
        raise ValueError(f"slot_weights must be [B, R, N]; got {tuple(slot_weights.shape)}")
    idx = slot_weights.argmax(dim=-1)
    return torch.nn.functional.one_hot(idx, slot_weights.shape[-1]).bool()


def object_masks(segmentation: torch.Tensor, num_objects: int, first_object_id: int = 2) -> torch.Tensor:
    """``[B, R, K]`` bool masks of objects ``first_object_id + k`` in a ``[B, R]`` segmentation."""
    if segmentation.dim() != 2:
        raise ValueError(f"segmentation must be [B, R] (flatten views and pixels); got {tuple(segmentation.shape)}")
    ids = first_object_id + torch.arange(num_objects, device=segmentation.device)
    return segmentation.long()[..., None] == ids


def mask_iou(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """IoU of every mask pair: ``a [B, R, P]``, ``b [B, R, Q]`` bool -> ``[B, P, Q]`` (0 where both are empty)."""
    a, b = a.to(torch.float64), b.to(torch.float64)
    inter = torch.einsum("brp,brq->bpq", a, b)
    union = a.sum(1)[:, :, None] + b.sum(1)[:, None, :] - inter
    return torch.where(union > 0, inter / union.clamp_min(1), torch.zeros_like(inter))


def match_slots_to_objects(
    slot_weights: torch.Tensor,
    segmentation: torch.Tensor,
    num_objects: int,
    candidate_slots: Sequence[int] | None = None,
    first_object_id: int = 2,
) -> SlotMatch:
    """Match each ground-truth object to a distinct slot by maximum total IoU.

    Args:
        slot_weights: ``[B, R, N]`` mixer weights on the rays of (novel) views of each scene.
        segmentation: ``[B, R]`` ground-truth ids of the same rays.
        num_objects: K, the number of ground-truth objects per scene.
        candidate_slots: slots that may be matched (e.g. ``layout.objects``); default all N.
        first_object_id: segmentation id of object 0 (blockrl: 2, after background 0 and agent 1).
    Returns:
        :class:`SlotMatch` with ``slot_index [B, K]`` indices into the N slots.
    """
    n = slot_weights.shape[-1]
    cands = list(range(n)) if candidate_slots is None else [int(s) for s in candidate_slots]
    if any(not 0 <= s < n for s in cands) or len(set(cands)) != len(cands):
        raise ValueError(f"candidate_slots {cands} must be distinct slot indices in [0, {n})")
    if len(cands) < num_objects:
        raise ValueError(f"cannot match {num_objects} objects to only {len(cands)} candidate slots {cands}")
    if segmentation.shape != slot_weights.shape[:2]:
        raise ValueError(
            f"segmentation {tuple(segmentation.shape)} must be [B, R] of slot_weights {tuple(slot_weights.shape)}"
        )
    s_masks = slot_masks(slot_weights)[..., cands]
    o_masks = object_masks(segmentation, num_objects, first_object_id)
    iou = mask_iou(o_masks, s_masks).cpu().numpy()  # [B, K, C]
    cand_arr = np.asarray(cands)
    slot_index = np.zeros((iou.shape[0], num_objects), dtype=np.int64)
    best = np.zeros((iou.shape[0], num_objects), dtype=np.float64)
    for b in range(iou.shape[0]):
        rows, cols = linear_sum_assignment(iou[b], maximize=True)
        slot_index[b, rows] = cand_arr[cols]
        best[b, rows] = iou[b, rows, cols]
    return SlotMatch(
        slot_index=torch.from_numpy(slot_index),
        iou=torch.from_numpy(best),
        visible=o_masks.any(dim=1).cpu(),
    )


def gather_slots(slots: torch.Tensor, slot_index: torch.Tensor) -> torch.Tensor:
    """``slots [B, N, D]`` and ``slot_index [B, K]`` -> the matched slots ``[B, K, D]`` in object order."""
    idx = slot_index.to(slots.device).long()[..., None].expand(-1, -1, slots.shape[-1])
    return torch.gather(slots, 1, idx)
