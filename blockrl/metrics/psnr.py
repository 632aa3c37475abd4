"""Peak signal-to-noise ratio of rendered views (paper Sec. 4.1, Table 1 and 7).

The paper reports PSNR on *novel* views: views of a scene that were not given to the encoder. Use
:func:`novel_views` to pick them, render them, and score them here.
"""
from __future__ import annotations

from typing import Sequence

import torch


def _check_pair(pred: torch.Tensor, target: torch.Tensor) -> None:
    if pred.shape != target.shape:
        raise ValueError(f"psnr: pred {tuple(pred.shape)} and target {tuple(target.shape)} must have the same shape")
    if pred.dim() < 2 or pred.shape[-1] != 3:
        raise ValueError(f"psnr expects RGB images [B, ..., 3] with a batch dim; got {tuple(pred.shape)}")
    if not (pred.is_floating_point() and target.is_floating_point()):
        raise ValueError("psnr expects float images in [0, 1] (convert uint8 with .float() / 255)")


def mse_to_psnr(mse: torch.Tensor, max_val: float = 1.0) -> torch.Tensor:
    """``10 log10(max^2 / mse)``; a perfect match (mse 0) gives ``inf``."""
    return 10.0 * torch.log10(max_val**2 / mse)


def psnr(pred: torch.Tensor, target: torch.Tensor, max_val: float = 1.0) -> torch.Tensor:
    """Per-item PSNR in dB.

    Args:
        pred, target: ``[B, ..., 3]`` float images in ``[0, max_val]`` (any layout after the batch dim, e.g.
            rays ``[B, R, 3]`` or views ``[B, V, H, W, 3]``); all non-batch elements of an item are pooled.
    Returns:
        ``[B]`` PSNR of each item (scene). Report the mean over scenes, as OSRT does per scene batch.
    """
    _check_pair(pred, target)
    mse = (pred.float() - target.float()).pow(2).flatten(1).mean(dim=1)
    return mse_to_psnr(mse, max_val)


def novel_views(num_views: int, input_views: Sequence[int]) -> list[int]:
    """The view indices not given to the encoder (the ones PSNR and FG-ARI are measured on)."""
    bad = [v for v in input_views if not 0 <= v < num_views]
    if bad or len(set(input_views)) != len(input_views):
        raise ValueError(f"input views {list(input_views)} must be distinct indices in [0, {num_views})")
    rest = [v for v in range(num_views) if v not in set(input_views)]
    if not rest:
        raise ValueError(f"no novel view left: all {num_views} views are inputs {list(input_views)}")
    return rest
