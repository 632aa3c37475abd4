"""How much of each view the scene's parts cover: background, agent and object pixel shares of a segmentation,
and the median pixel count of a visible object. Small objects are what slot models find last (an object of 12
pixels in a 64x64 view adds almost nothing to a reconstruction loss), so every dataset manifest records these."""
from __future__ import annotations

import torch

from blockrl.envs.attributes import AGENT_ID, BACKGROUND_ID, OBJECT_ID_OFFSET


@torch.no_grad()
def pixel_shares(segmentation: torch.Tensor, chunk: int = 256) -> dict:
    """Shares of ``segmentation [S, V, H, W]`` (ids of ``blockrl.envs.attributes``) per class, and the median
    pixel count of an object over every (view, visible object) pair."""
    if segmentation.dim() != 4:
        raise ValueError(f"segmentation must be [scenes, views, H, W], got {tuple(segmentation.shape)}")
    counts = {"background": 0, "agent": 0, "objects": 0}
    per_object = []
    for start in range(0, segmentation.shape[0], chunk):
        seg = torch.as_tensor(segmentation[start:start + chunk]).long().flatten(2)  # [s, V, HW]
        counts["background"] += int((seg == BACKGROUND_ID).sum())
        counts["agent"] += int((seg == AGENT_ID).sum())
        counts["objects"] += int((seg >= OBJECT_ID_OFFSET).sum())
        views = seg.flatten(0, 1)  # [s*V, HW]
        n_ids = int(views.max()) + 1 if views.numel() else 0
        if n_ids > OBJECT_ID_OFFSET:
            rows = torch.arange(views.shape[0]).unsqueeze(-1) * n_ids
            hist = torch.bincount((views + rows).flatten(), minlength=views.shape[0] * n_ids).view(-1, n_ids)
            obj = hist[:, OBJECT_ID_OFFSET:]
            per_object.append(obj[obj > 0])
    total = max(int(segmentation.numel()), 1)
    visible = torch.cat(per_object) if per_object else torch.zeros(0, dtype=torch.long)
    return {**{k: v / total for k, v in counts.items()},
            "median_object_pixels": float(visible.float().median()) if visible.numel() else 0.0,
            "visible_objects_per_view": visible.numel() / max(segmentation.shape[0] * segmentation.shape[1], 1),
            "image_size": [int(segmentation.shape[-2]), int(segmentation.shape[-1])]}


def format_shares(shares: dict) -> str:
    return (f"background {100 * shares['background']:.1f}%, agent {100 * shares['agent']:.1f}%, objects "
            f"{100 * shares['objects']:.2f}% of pixels; a visible object covers a median of "
            f"{shares['median_object_pixels']:.0f} pixels of a {shares['image_size'][0]}x{shares['image_size'][1]} "
            f"view ({shares['visible_objects_per_view']:.2f} visible objects per view)")
