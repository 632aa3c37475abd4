"""Sin/cos octave encoding of camera rays (SRT/OSRT), sized for a metre-scale tabletop.

A ray is its origin (the camera centre, about 1 m from the table) and unit direction. Octave ``k`` maps a
coordinate ``x`` to ``sin(2^k pi x), cos(2^k pi x)``. For origins, octaves from 2^-2 (wavelength 8 m: a smooth
code of where the camera is) to 2^5 (6 cm) resolve camera poses finely enough; for directions, octaves from 2^0
to 2^7 (wavelength ~0.016 rad, about one pixel at 64 px / 45 degrees) resolve individual pixels. OSRT's defaults
(15 + 15 octaves, 180 channels) are kept for the speed reference config.

``plane_octaves > 0`` adds the octave code of where the ray meets the table plane ``z = plane_height`` (its world
``x, y``; rays that do not reach the plane in front of the camera are taken ``plane_far`` metres along). That is
a world-frame position shared by every view: pixels of one object get nearly the same code from any camera, as
a 2D slot-attention model's position embedding gives pixels of one object nearby codes. Off by default (the
paper's encoding); a lever for object discovery on tabletop scenes.
"""
from __future__ import annotations

import math

import torch
from torch import nn


class OctaveEncoding(nn.Module):
    """``[..., C] -> [..., C * 2 * num_octaves]``: ``sin`` block then ``cos`` block."""

    def __init__(self, num_octaves: int, start_octave: int) -> None:
        super().__init__()
        if num_octaves < 1:
            raise ValueError(f"num_octaves must be >= 1, got {num_octaves}")
        self.num_octaves = int(num_octaves)
        self.start_octave = int(start_octave)
        mult = (2.0 ** torch.arange(start_octave, start_octave + num_octaves, dtype=torch.float64)) * math.pi
        self.register_buffer("multipliers", mult.float(), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scaled = (x.float()[..., :, None] * self.multipliers).flatten(-2)
        return torch.cat([torch.sin(scaled), torch.cos(scaled)], dim=-1)


class RayEncoder(nn.Module):
    """Encodes ``(origins [..., 3], dirs [..., 3]) -> [..., out_dim]``, ``out_dim = 6 * (n_o + n_d) + 4 * n_p``:
    the origin code, then :meth:`pixel_code` (direction, and table-plane hit when ``plane_octaves > 0``)."""

    def __init__(self, origin_octaves: int = 8, origin_start: int = -2, dir_octaves: int = 8,
                 dir_start: int = 0, plane_octaves: int = 0, plane_start: int = -1, plane_height: float = 0.0,
                 plane_far: float = 3.0) -> None:
        super().__init__()
        if plane_octaves < 0:
            raise ValueError(f"plane_octaves must be >= 0, got {plane_octaves}")
        self.origin = OctaveEncoding(origin_octaves, origin_start)
        self.dir = OctaveEncoding(dir_octaves, dir_start)
        self.plane = OctaveEncoding(plane_octaves, plane_start) if plane_octaves else None
        self.plane_height, self.plane_far = float(plane_height), float(plane_far)
        self.out_dim = 6 * (origin_octaves + dir_octaves) + 4 * plane_octaves

    def plane_hit(self, origins: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
        """``[..., 2]``: world ``x, y`` where each ray meets ``z = plane_height`` (``plane_far`` m along if never)."""
        o, d = origins.float(), dirs.float()
        dz = d[..., 2]
        t = (self.plane_height - o[..., 2]) / torch.where(dz.abs() > 1e-6, dz, torch.full_like(dz, -1e-6))
        t = torch.where(t > 0, t, torch.full_like(t, self.plane_far)).clamp(max=self.plane_far)
        return (o + t.unsqueeze(-1) * d)[..., :2]

    def forward(self, origins: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
        if origins.shape[-1] != 3 or dirs.shape != origins.shape:
            raise ValueError(f"ray origins and dirs must both be [..., 3]; got {tuple(origins.shape)}, "
                             f"{tuple(dirs.shape)}")
        return torch.cat([self.origin(origins), self.pixel_code(origins, dirs)], dim=-1)

    def pixel_code(self, origins: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
        """The part of the code that varies across one camera's pixels: direction (+ table-plane hit)."""
        code = self.dir(dirs)
        if self.plane is None:
            return code
        return torch.cat([code, self.plane(self.plane_hit(origins, dirs))], dim=-1)
