"""Analysis figures of the scene models (paper Fig. 3, 7, 9, 10), composed from :mod:`blockrl.viz.images`.

Inputs are plain arrays (images ``[H, W, 3]`` float/uint8, weights ``[H, W, N]``), so the figures do not depend
on a model; :mod:`blockrl.cli.analyze` renders what they show.
"""
from __future__ import annotations

import os
from typing import Sequence

import numpy as np

from blockrl.viz.images import (
    save_figure,
    colorize_segmentation,
    composite,
    image_grid,
    label,
    stack_vertical,
    to_uint8,
    upscale,
)


def _scale_for(h: int) -> int:
    return max(1, 96 // max(1, h))


def novel_view_figure(
    inputs: Sequence[np.ndarray],
    targets: Sequence[np.ndarray],
    preds: Sequence[np.ndarray],
    seg_true: Sequence[np.ndarray] | None = None,
    seg_pred: Sequence[np.ndarray] | None = None,
    psnrs: Sequence[float] | None = None,
    title: str = "",
) -> np.ndarray:
    """One scene: input views, then for each novel view the ground truth, the prediction and the segmentations.

    ``inputs [Vin]`` and ``targets``/``preds [T]`` are lists of ``[H, W, 3]``; ``seg_*`` lists of ``[H, W]`` ids.
    """
    h = to_uint8(targets[0]).shape[0]
    s = _scale_for(h)
    rows = [[upscale(i, s) for i in targets], [upscale(p, s) for p in preds]]
    names = ["ground truth", "prediction"]
    if seg_true is not None:
        rows.append([upscale(colorize_segmentation(g), s) for g in seg_true])
        names.append("GT segments")
    if seg_pred is not None:
        rows.append([upscale(colorize_segmentation(g), s) for g in seg_pred])
        names.append("slot argmax")
    cols = [f"novel {i}" + (f" {psnrs[i]:.1f}dB" if psnrs is not None else "") for i in range(len(targets))]
    grid = image_grid(rows, row_labels=names, col_labels=cols, row_label_width=80)
    top = image_grid([[upscale(i, s) for i in inputs]], row_labels=["inputs"], col_labels=[f"input {i}" for i in range(len(inputs))],
                     row_label_width=80)
    parts = ([label(np.full((1, grid.shape[1], 3), 255, np.uint8), title)] if title else []) + [top, grid]
    return stack_vertical(parts)


def decomposition_figure(
    preds: Sequence[np.ndarray], weights: Sequence[np.ndarray], slot_names: Sequence[str],
    targets: Sequence[np.ndarray] | None = None, background: float = 0.0,
) -> np.ndarray:
    """Per-slot decomposition (Fig. 7): per view, the prediction and each slot's share ``rgb * w + bg (1 - w)``.

    The default black ``background`` keeps a white table/background slot visible.

    ``preds`` ``[H, W, 3]`` and ``weights`` ``[H, W, N]`` per row (view or scene).
    """
    n = np.asarray(weights[0]).shape[-1]
    if len(slot_names) != n:
        raise ValueError(f"{len(slot_names)} slot names for {n} slots")
    s = _scale_for(to_uint8(preds[0]).shape[0])
    rows = []
    for i, (p, w) in enumerate(zip(preds, weights)):
        w = np.asarray(w)
        row = ([upscale(targets[i], s)] if targets is not None else []) + [upscale(p, s)]
        row += [upscale(composite(p, w[..., k], background), s) for k in range(n)]
        rows.append(row)
    cols = (["ground truth"] if targets is not None else []) + ["prediction"] + list(slot_names)
    return image_grid(rows, col_labels=cols)


def swap_figure(rows: Sequence[Sequence[np.ndarray]], row_labels: Sequence[str], col_labels: Sequence[str]) -> np.ndarray:
    """Block swaps (Fig. 3, 8): rows are novel views, columns are the original and each swapped variant."""
    s = _scale_for(to_uint8(rows[0][0]).shape[0])
    return image_grid([[upscale(c, s) for c in r] for r in rows], row_labels=row_labels, col_labels=col_labels,
                      row_label_width=70)


def kmeans_figure(clusters: Sequence[Sequence[np.ndarray]], cluster_labels: Sequence[str], title: str = "") -> np.ndarray:
    """K-means of one block (Fig. 9): one row per cluster with example object crops."""
    grid = image_grid(clusters, row_labels=cluster_labels, row_label_width=90)
    return label(grid, title, height=16) if title else grid


def importance_heatmap(
    importance: np.ndarray,
    factor_names: Sequence[str],
    unit_names: Sequence[str],
    out: str | os.PathLike,
    title: str = "feature importance",
) -> str:
    """Fig. 10 to PNG: rows are ground-truth factors, columns are blocks (or slot units); each row normalised."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    m = np.abs(np.asarray(importance, dtype=np.float64))  # [F, M]
    if m.shape != (len(factor_names), len(unit_names)):
        raise ValueError(f"importance {m.shape} does not match {len(factor_names)} factors x {len(unit_names)} units")
    rows = m.sum(axis=1, keepdims=True)
    norm = np.where(rows > 0, m / np.where(rows > 0, rows, 1.0), 0.0)
    fig, ax = plt.subplots(figsize=(0.6 * len(unit_names) + 2.0, 0.5 * len(factor_names) + 1.4))
    im = ax.imshow(norm, cmap="viridis", vmin=0.0, vmax=max(1e-9, norm.max()), aspect="auto")
    ax.set_xticks(range(len(unit_names)), unit_names, fontsize=8)
    ax.set_yticks(range(len(factor_names)), factor_names, fontsize=9)
    for i in range(norm.shape[0]):
        for j in range(norm.shape[1]):
            ax.text(j, i, f"{norm[i, j]:.2f}", ha="center", va="center", fontsize=6,
                    color="white" if norm[i, j] < 0.6 * norm.max() else "black")
    ax.set_title(title, fontsize=10)
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    fig.tight_layout()
    return save_figure(fig, out, dpi=110)
