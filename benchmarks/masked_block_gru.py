"""SysBinder's way of a per-block GRU, the naive reference for ``encoder_throughput.py``'s ``block_gru`` timing and
for the equivalence test of :class:`~blockrl.encoders.block_slot.GroupGRU` (not used by the models).

:class:`MaskedDenseBlockGRU` is one dense ``D x D`` GRU whose weights are multiplied by a block-diagonal mask on
every call (M times the FLOPs and a mask multiply per step); :meth:`MaskedDenseBlockGRU.from_group` copies a
``GroupGRU`` into it, so a test can check that both compute the same function. The naive Slot Mixer mix is
:func:`blockrl.encoders.decoder.mix_broadcast`.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from blockrl.encoders.block_slot import GroupGRU

__all__ = ["MaskedDenseBlockGRU"]


class MaskedDenseBlockGRU(nn.Module):
    """``x, h [..., M*d] -> [..., M*d]``: dense GRU with block-diagonal masked weights (blocks don't interact)."""

    def __init__(self, num_blocks: int, block_dim: int) -> None:
        super().__init__()
        self.num_blocks, self.block_dim = num_blocks, block_dim
        dim = num_blocks * block_dim
        self.gru = nn.GRUCell(dim, dim)
        blk = torch.block_diag(*[torch.ones(block_dim, block_dim)] * num_blocks)
        self.register_buffer("mask", blk.repeat(3, 1), persistent=False)  # [3D, D], gates r, z, n

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        g = self.gru
        gi = F.linear(x, g.weight_ih * self.mask, g.bias_ih)
        gh = F.linear(h, g.weight_hh * self.mask, g.bias_hh)
        ir, iz, in_ = gi.chunk(3, -1)
        hr, hz, hn = gh.chunk(3, -1)
        r, z = torch.sigmoid(ir + hr), torch.sigmoid(iz + hz)
        n = torch.tanh(in_ + r * hn)
        return (1 - z) * n + z * h

    @classmethod
    def from_group(cls, group: GroupGRU) -> "MaskedDenseBlockGRU":
        m, three_d, d = group.ih.weight.shape
        out = cls(m, d)
        dim = m * d
        with torch.no_grad():
            for name, lin in (("ih", group.ih), ("hh", group.hh)):
                w = torch.zeros(3 * dim, dim)
                b = torch.zeros(3 * dim)
                for gate in range(3):
                    for blk in range(m):
                        rows = slice(gate * dim + blk * d, gate * dim + (blk + 1) * d)
                        w[rows, blk * d:(blk + 1) * d] = lin.weight[blk, gate * d:(gate + 1) * d]
                        b[rows] = lin.bias[blk, gate * d:(gate + 1) * d]
                getattr(out.gru, f"weight_{name}").copy_(w)
                getattr(out.gru, f"bias_{name}").copy_(b)
        return out
