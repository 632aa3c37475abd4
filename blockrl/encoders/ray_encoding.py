"""Sin/cos octave encoding of camera rays (SRT/OSRT), sized for a metre-scale tabletop.

A ray is its origin (the camera centre, about 1 m from the table) and unit direction. Octave ``k`` maps a
coordinate ``x`` to ``sin(2^k pi x), cos(2^k pi x)``. For origins, octaves from 2^-2 (wavelength 8 m: a smooth
code of where the camera is) to 2^5 (6 cm) resolve camera poses finely enough; for directions, octaves from 2^0
to 2^7 (wavelength ~0.016 rad, about one pixel at 64 px / 45 degrees) resolve individual pixels. OSRT's defaults
(15 + 15 octaves, 180 channels) are kept for the speed reference config.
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
    """Encodes ``(origins [..., 3], dirs [..., 3]) -> [..., out_dim]`` with ``out_dim = 6 * (n_o + n_d)``."""

    def __init__(self, origin_octaves: int = 8, origin_start: int = -2, dir_octaves: int = 8,
                 dir_start: int = 0) -> None:
        super().__init__()
        self.origin = OctaveEncoding(origin_octaves, origin_start)
        self.dir = OctaveEncoding(dir_octaves, dir_start)
        self.out_dim = 6 * (origin_octaves + dir_octaves)

    def forward(self, origins: torch.Tensor, dirs: torch.Tensor) -> torch.Tensor:
        if origins.shape[-1] != 3 or dirs.shape != origins.shape:
            raise ValueError(f"ray origins and dirs must both be [..., 3]; got {tuple(origins.shape)}, "
                             f"{tuple(dirs.shape)}")
        return torch.cat([self.origin(origins), self.dir(dirs)], dim=-1)
