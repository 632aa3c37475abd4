"""Analytic multi-view tabletop scenes: a dependency-free data source for tests, benchmarks and smoke runs.

Scenes are ray-cast exactly (no renderer): a table plane (background, seg 0), an optional floating "agent"
sphere (seg 1) and K object spheres resting on the table (seg 2+i), Lambertian-shaded, seen from random
cameras on the front hemisphere (blockrl's OpenCV convention via :mod:`blockrl.envs.cameras`). Batches carry
exactly the keys of ``blockrl.data.make_loader``, so ``blockrl-pretrain data=synthetic`` exercises the whole
loop without a generated dataset.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from blockrl.data.rays import get_rays, image_rays
from blockrl.envs.cameras import HemisphereSampler, intrinsics

PALETTE = torch.tensor([[0.9, 0.15, 0.1], [0.1, 0.7, 0.2], [0.15, 0.3, 0.95], [0.95, 0.85, 0.1],
                        [0.8, 0.2, 0.8], [0.1, 0.85, 0.85]])
RADII = torch.tensor([0.07, 0.1])
LIGHT = F.normalize(torch.tensor([0.4, 0.3, 1.0]), dim=0)


def cast(origins, dirs, centres, radii, colors):
    """Per ray: ``rgb [...,3]`` and ``seg [...]`` for spheres ``centres [K,3]`` (seg 1+k) over a table plane."""
    far = torch.full(origins.shape[:-1], 1e9)
    # plane z = 0
    t_plane = torch.where(dirs[..., 2] < -1e-6, -origins[..., 2] / dirs[..., 2].clamp(max=-1e-6), far)
    hit = origins + t_plane[..., None] * dirs
    on_table = (hit[..., 0].abs() < 0.35) & (hit[..., 1].abs() < 0.45)
    checker = ((torch.floor(hit[..., 0] / 0.1) + torch.floor(hit[..., 1] / 0.1)) % 2)[..., None]
    table = torch.where(on_table[..., None], 0.55 + 0.1 * checker, torch.tensor([0.3, 0.25, 0.2]))
    sky = torch.tensor([0.75, 0.85, 0.95]).expand(*origins.shape[:-1], 3)
    rgb = torch.where((t_plane < far)[..., None], table.expand(*origins.shape[:-1], 3), sky).clone()
    seg = torch.zeros(origins.shape[:-1], dtype=torch.int64)
    best = t_plane
    for k in range(centres.shape[0]):
        oc = origins - centres[k]
        b = (oc * dirs).sum(-1)
        c = (oc * oc).sum(-1) - radii[k] ** 2
        disc = b * b - c
        t = -b - disc.clamp_min(0).sqrt()
        ok = (disc > 0) & (t > 0) & (t < best)
        normal = F.normalize(origins + t[..., None] * dirs - centres[k], dim=-1)
        shade = colors[k] * (0.35 + 0.65 * (normal @ LIGHT).clamp_min(0))[..., None]
        rgb = torch.where(ok[..., None], shade, rgb)
        seg = torch.where(ok, torch.full_like(seg, k + 1), seg)
        best = torch.where(ok, t, best)
    return rgb.clamp(0, 1), seg


class SyntheticScenes:
    """``num_scenes`` scenes x ``num_views`` views, pre-rendered at ``size x size``; deterministic for ``seed``."""

    def __init__(self, num_scenes: int = 8, num_views: int = 4, size: int = 32, num_objects: int = 2,
                 agent: bool = True, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        g = torch.Generator().manual_seed(seed)
        self.size, self.num_objects, self.agent = size, num_objects, agent
        cams = HemisphereSampler()
        ext, centres, radii, colors, factors = [], [], [], [], []
        for _ in range(num_scenes):
            ext.append(np.stack([c.extrinsics for c in cams.sample(rng, num_views)]))
            r_id = torch.randint(0, len(RADII), (num_objects,), generator=g)
            c_id = torch.randperm(len(PALETTE), generator=g)[:num_objects]
            xy = (torch.rand(num_objects, 2, generator=g) - 0.5) * torch.tensor([0.3, 0.4])
            pos = torch.cat([xy, RADII[r_id, None]], -1)
            cen, rad, col = [pos], [RADII[r_id]], [PALETTE[c_id]]
            if agent:
                ag = torch.cat([(torch.rand(2, generator=g) - 0.5) * 0.3, torch.tensor([0.25])])
                cen.insert(0, ag[None]), rad.insert(0, torch.tensor([0.06])), col.insert(0, torch.tensor([[0.95] * 3]))
            centres.append(torch.cat(cen)), radii.append(torch.cat(rad)), colors.append(torch.cat(col))
            factors.append(torch.stack([torch.zeros_like(r_id), r_id, c_id], -1))
        self.extrinsics = torch.tensor(np.stack(ext), dtype=torch.float32)  # [S,V,4,4]
        k = torch.tensor(intrinsics(cams.fovy, size, size), dtype=torch.float32)
        self.intrinsics = k.expand(num_scenes, num_views, 3, 3).clone()
        self.object_factors = torch.stack(factors)
        self.object_pos = torch.stack([c[int(agent):] for c in centres])
        o, d = image_rays(self.extrinsics, self.intrinsics, size, size)  # [S,V,HW,3]
        pix, seg = [], []
        for s in range(num_scenes):
            rgb, sg = cast(o[s], d[s], centres[s], radii[s], colors[s])
            if not agent:  # objects are 1+k in cast; shift to 2+k (no agent id)
                sg = torch.where(sg > 0, sg + 1, sg)
            pix.append(rgb), seg.append(sg)
        self.pixels = torch.stack(pix).unflatten(2, (size, size))  # [S,V,H,W,3]
        self.segmentation = torch.stack(seg).unflatten(2, (size, size))  # [S,V,H,W]

    def __len__(self) -> int:
        return self.pixels.shape[0]

    def batch(self, scenes: torch.Tensor, num_input_views: int, rays_per_scene: int,
              generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """Loader-format batch for ``scenes [B]``: the first ``num_input_views`` views are inputs; target rays
        are sampled uniformly from all views (input and novel)."""
        v_all, hw = self.pixels.shape[1], self.size * self.size
        if not 1 <= num_input_views <= v_all:
            raise ValueError(f"num_input_views must be in [1, {v_all}], got {num_input_views}")
        b = scenes.shape[0]
        views = torch.randint(0, v_all, (b, rays_per_scene), generator=generator)
        pix = torch.randint(0, hw, (b, rays_per_scene), generator=generator)
        ext, k = self.extrinsics[scenes], self.intrinsics[scenes]
        uv = torch.stack([pix % self.size, pix // self.size], -1).float() + 0.5
        bi = torch.arange(b)[:, None]
        o, d = get_rays(ext[bi, views], k[bi, views], uv[..., None, :])
        flat = self.pixels[scenes].flatten(2, 3)
        return {
            "input_pixels": self.pixels[scenes, :num_input_views],
            "input_extrinsics": ext[:, :num_input_views],
            "input_intrinsics": k[:, :num_input_views],
            "target_origins": o[..., 0, :], "target_dirs": d[..., 0, :],
            "target_rgb": flat[bi, views, pix],
            "target_seg": self.segmentation[scenes].flatten(2, 3)[bi, views, pix],
            "object_factors": self.object_factors[scenes], "object_pos": self.object_pos[scenes],
        }
