"""3D block-slot attention updates (paper Sec. 2.1.3, Eq. 6 and 7).

Slot competition is the slot attention of :mod:`blockrl.encoders.slot_attention`; this module is its update:

- the background slot and each agent slot get their own GRU + MLP (Eq. 7, ``num_special`` groups);
- each object slot is split into M blocks; block m of every object slot is updated by block GRU m and block
  MLP m (Eq. 6): REAL per-block weights, batched as ``einsum`` over a ``[G, ...]`` weight tensor, not a dense GRU
  with masked weights (SysBinder's way, kept in ``benchmarks/masked_block_gru.py`` for the benchmark);
- then every block reads its concept memory of K learned prototypes by dot-product attention
  (``F.scaled_dot_product_attention`` with the M blocks as heads); the readout replaces the block
  (``memory_readout="replace"``, the paper), or is added to it (``"residual"``). Replacing makes every object
  slot a convex mix of the same prototypes. With raw prototypes (``memory_norm=False``) the attention stays near
  uniform, so the object slots come out nearly identical (pairwise distance 0.02 of their norm at init, 0.17
  after 4k steps, against OSRT's 0.83) and cannot tell objects apart; layer-normed prototypes (``memory_norm``,
  the config default) give attention logits of unit scale and slots that differ (0.34 at init).

``mode="all_block"`` (App. B.4 ablation) sends every slot, background and agent included, down the block path.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class GroupLinear(nn.Module):
    """G independent linear maps: ``[..., G, I] -> [..., G, O]`` with weight ``[G, O, I]``."""

    def __init__(self, groups: int, in_dim: int, out_dim: int, bias: bool = True) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)
        self.weight = nn.Parameter(torch.empty(groups, out_dim, in_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(groups, out_dim).uniform_(-bound, bound)) if bias else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.einsum("...gi,goi->...go", x, self.weight)
        return y + self.bias if self.bias is not None else y


class GroupLayerNorm(nn.Module):
    """LayerNorm over each group's own features with per-group affine parameters ``[G, D]``."""

    def __init__(self, groups: int, dim: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(groups, dim))
        self.bias = nn.Parameter(torch.zeros(groups, dim))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.layer_norm(x, x.shape[-1:], eps=self.eps) * self.weight + self.bias


class GroupGRU(nn.Module):
    """G independent GRU cells (PyTorch ``GRUCell`` equations): ``x [..., G, I], h [..., G, H] -> [..., G, H]``."""

    def __init__(self, groups: int, in_dim: int, hidden: int) -> None:
        super().__init__()
        self.hidden = hidden
        self.ih = GroupLinear(groups, in_dim, 3 * hidden)
        self.hh = GroupLinear(groups, hidden, 3 * hidden)
        bound = 1.0 / math.sqrt(hidden)  # GRUCell's init
        for p in self.parameters():
            nn.init.uniform_(p, -bound, bound)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        ir, iz, in_ = self.ih(x).chunk(3, dim=-1)
        hr, hz, hn = self.hh(h).chunk(3, dim=-1)
        r = torch.sigmoid(ir + hr)
        z = torch.sigmoid(iz + hz)
        n = torch.tanh(in_ + r * hn)
        return (1 - z) * n + z * h.to(n.dtype)


class GroupUpdate(nn.Module):
    """Per-group GRU then residual per-group MLP on LN: ``z = GRU_g(z, u); z += MLP_g(LN_g(z))``."""

    def __init__(self, groups: int, dim: int, hidden: int) -> None:
        super().__init__()
        self.gru = GroupGRU(groups, dim, dim)
        self.norm = GroupLayerNorm(groups, dim)
        self.fc1 = GroupLinear(groups, dim, hidden)
        self.fc2 = GroupLinear(groups, hidden, dim)

    def forward(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        z = self.gru(u, z)
        return z + self.fc2(F.relu(self.fc1(self.norm(z))))


class ConceptMemory(nn.Module):
    """Per-block memory of K prototypes ``[M, K, d]``; each block is replaced by its attention readout.

    ``normalize=False`` keeps raw prototypes of norm ~1: the query is layer-normed (norm ~sqrt(d)), so the
    attention logits have std ~d^-0.5 and the readout is close to the prototypes' mean, with norm ~K^-0.5.
    ``normalize=True`` layer-norms the prototypes too (per block, learned affine; SysBinder reads its memory that
    way): logits of std ~1, so blocks pick prototypes from the start, and a readout at the slots' scale.
    """

    def __init__(self, num_blocks: int, num_prototypes: int, block_dim: int, normalize: bool = False) -> None:
        super().__init__()
        scale = 1.0 if normalize else block_dim ** -0.5
        self.prototypes = nn.Parameter(torch.randn(num_blocks, num_prototypes, block_dim) * scale)
        self.norm = GroupLayerNorm(num_blocks, block_dim)
        self.memory_norm = GroupLayerNorm(num_blocks, block_dim) if normalize else None

    def forward(self, blocks: torch.Tensor) -> torch.Tensor:
        """``blocks [B, n, M, d] -> [B, n, M, d]``: block m attends over memory m only (M heads)."""
        q = self.norm(blocks).transpose(1, 2)  # [B, M, n, d]
        mem = self.prototypes
        if self.memory_norm is not None:
            mem = self.memory_norm(mem.transpose(0, 1)).transpose(0, 1)  # [K, M, d]: per-block affine
        mem = mem.to(q.dtype).unsqueeze(0).expand(q.shape[0], -1, -1, -1)  # [B, M, K, d]
        return F.scaled_dot_product_attention(q, mem, mem).transpose(1, 2)


class BlockSlotUpdate(nn.Module):
    """Role-aware slot update: special slots (bg, agents) by Eq. 7, object slots by Eq. 6 + concept memory."""

    MODES = ("mixed", "all_block")
    READOUTS = ("replace", "residual")

    def __init__(self, num_slots: int, slot_dim: int, num_special: int, num_blocks: int, num_prototypes: int,
                 mlp_hidden: int, mode: str = "mixed", memory_readout: str = "replace",
                 memory_norm: bool = False) -> None:
        super().__init__()
        if mode not in self.MODES:
            raise ValueError(f"block-slot mode must be one of {self.MODES}, got {mode!r}")
        if memory_readout not in self.READOUTS:
            raise ValueError(f"memory_readout must be one of {self.READOUTS}, got {memory_readout!r}")
        self.memory_readout = memory_readout
        if num_blocks < 1 or slot_dim % num_blocks:
            raise ValueError(f"slot_dim {slot_dim} must split into num_blocks={num_blocks} equal blocks")
        if num_prototypes < 1:
            raise ValueError(f"num_prototypes must be >= 1, got {num_prototypes}")
        self.num_special = num_special if mode == "mixed" else 0
        if not 0 <= self.num_special < num_slots:
            raise ValueError(f"need fewer special (bg+agent) slots than num_slots={num_slots}, got {num_special}")
        self.mode, self.num_slots, self.slot_dim = mode, num_slots, slot_dim
        self.num_blocks, self.block_dim = num_blocks, slot_dim // num_blocks
        self.special = GroupUpdate(self.num_special, slot_dim, mlp_hidden) if self.num_special else None
        self.blocks = GroupUpdate(num_blocks, self.block_dim, max(1, mlp_hidden // num_blocks))
        self.memory = ConceptMemory(num_blocks, num_prototypes, self.block_dim, normalize=memory_norm)

    def block_step(self, z: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """Eq. 6 on block-slots ``[B, n, D]`` before the prototype readout, as ``[B, n, M, d]``."""
        shape = (*z.shape[:-1], self.num_blocks, self.block_dim)
        return self.blocks(z.reshape(shape), u.reshape(shape))

    def forward(self, slots: torch.Tensor, updates: torch.Tensor) -> torch.Tensor:
        s = self.num_special
        out = []
        if s:
            out.append(self.special(slots[:, :s], updates[:, :s]))
        blocks = self.block_step(slots[:, s:], updates[:, s:])
        blocks = self.memory(blocks) + blocks if self.memory_readout == "residual" else self.memory(blocks)
        out.append(blocks.flatten(-2).to(out[0].dtype if out else blocks.dtype))
        return torch.cat(out, dim=1) if len(out) > 1 else out[0]
