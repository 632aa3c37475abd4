"""Camera rays from blockrl's camera convention (see :mod:`blockrl.envs.cameras`).

One function for every module: datasets sample target rays with it, encoders encode input pixels with it, and
RL encodes live views with it, so a convention change cannot split them.
"""
from __future__ import annotations

import torch


def pixel_grid(height: int, width: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """``[H*W, 2]`` pixel centres ``(u, v)`` in row-major order (row i, col j -> index i*W + j)."""
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype) + 0.5,
        torch.arange(width, device=device, dtype=dtype) + 0.5,
        indexing="ij",
    )
    return torch.stack([u.reshape(-1), v.reshape(-1)], dim=-1)


def get_rays(extrinsics: torch.Tensor, intrinsics: torch.Tensor, uv: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """World-frame ray origins and unit directions through pixel coordinates ``uv``.

    Args:
        extrinsics: ``[..., 4, 4]`` OpenCV camera-to-world.
        intrinsics: ``[..., 3, 3]`` pinhole K.
        uv: ``[..., R, 2]`` pixel coordinates (u right, v down); pixel centres are at ``+0.5``.
    Returns:
        origins ``[..., R, 3]`` and directions ``[..., R, 3]`` (unit length).
    """
    if extrinsics.shape[-2:] != (4, 4) or intrinsics.shape[-2:] != (3, 3) or uv.shape[-1] != 2:
        raise ValueError(
            f"get_rays expects extrinsics [...,4,4], intrinsics [...,3,3], uv [...,R,2]; got "
            f"{tuple(extrinsics.shape)}, {tuple(intrinsics.shape)}, {tuple(uv.shape)}"
        )
    extrinsics = extrinsics.to(uv.dtype)
    intrinsics = intrinsics.to(uv.dtype)
    fx, fy = intrinsics[..., 0, 0, None], intrinsics[..., 1, 1, None]
    cx, cy = intrinsics[..., 0, 2, None], intrinsics[..., 1, 2, None]
    x = (uv[..., 0] - cx) / fx
    y = (uv[..., 1] - cy) / fy
    dirs_cam = torch.stack([x, y, torch.ones_like(x)], dim=-1)
    rot = extrinsics[..., :3, :3]
    dirs = torch.einsum("...ij,...rj->...ri", rot, dirs_cam)
    dirs = dirs / dirs.norm(dim=-1, keepdim=True)
    origins = extrinsics[..., None, :3, 3].expand_as(dirs)
    return origins, dirs


def image_rays(extrinsics: torch.Tensor, intrinsics: torch.Tensor, height: int, width: int):
    """Rays through every pixel centre: origins/directions ``[..., H*W, 3]`` in row-major pixel order."""
    uv = pixel_grid(height, width, device=extrinsics.device)
    uv = uv.expand(*extrinsics.shape[:-2], *uv.shape)
    return get_rays(extrinsics, intrinsics, uv)
