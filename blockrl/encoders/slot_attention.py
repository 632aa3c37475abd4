"""Slot attention (Locatello et al. 2020) with learned initial slots, as OSRT uses it, or sampled ones.

``init_mode="learned"`` (OSRT): every scene starts from the same N learned vectors. ``init_mode="gaussian"``
(Locatello et al.): in training, slot n starts from ``mu_n + sigma * noise`` with a learned spread ``sigma``
shared by the slots; in eval mode from ``mu_n``, so encoding stays deterministic (RL reads these slots). Sampling
breaks the symmetry between slots that start alike, which learned starts alone may never do.

``competition=False`` turns it into plain iterated cross-attention (softmax over tokens instead of over slots):
the latents then have no reason to bind to separate objects. That is the non-object-centric baseline
(``encoder=setlatent``): the same encoder, decoder and budget, without the inductive bias.

All N slots compete for input tokens in one softmax over slots; each slot's update is the attention-weighted
mean of the values. How slots are updated from that readout is a pluggable ``update`` module: the shared GRU +
MLP of vanilla slot attention (:class:`VanillaUpdate`, OSRT) or the role-aware block update of
:mod:`blockrl.encoders.block_slot`.
"""
from __future__ import annotations

import math

import torch
from torch import nn

INIT_MODES = ("learned", "gaussian")


class VanillaUpdate(nn.Module):
    """One GRU + residual MLP shared by every slot: updates are permutation-equivariant over slots."""

    def __init__(self, slot_dim: int, mlp_hidden: int) -> None:
        super().__init__()
        self.gru = nn.GRUCell(slot_dim, slot_dim)
        self.norm = nn.LayerNorm(slot_dim)
        self.mlp = nn.Sequential(nn.Linear(slot_dim, mlp_hidden), nn.ReLU(inplace=True), nn.Linear(mlp_hidden, slot_dim))

    def forward(self, slots: torch.Tensor, updates: torch.Tensor) -> torch.Tensor:
        b, n, d = slots.shape
        z = self.gru(updates.reshape(b * n, d), slots.reshape(b * n, d)).view(b, n, d)
        return z + self.mlp(self.norm(z))


class SlotAttention(nn.Module):
    """``inputs [B, L, C] -> slots [B, N, D]`` after ``iters`` rounds of competitive attention."""

    def __init__(self, num_slots: int, slot_dim: int, input_dim: int, iters: int = 3, mlp_hidden: int = 128,
                 update: nn.Module | None = None, eps: float = 1e-8, competition: bool = True,
                 init_mode: str = "learned") -> None:
        super().__init__()
        if num_slots < 1 or slot_dim < 1 or iters < 1:
            raise ValueError(f"need num_slots, slot_dim, iters >= 1; got {num_slots}, {slot_dim}, {iters}")
        if init_mode not in INIT_MODES:
            raise ValueError(f"slot init_mode must be one of {INIT_MODES}, got {init_mode!r}")
        self.num_slots, self.slot_dim, self.iters, self.eps = num_slots, slot_dim, iters, eps
        self.init_mode = init_mode
        self.init_slots = nn.Parameter(torch.randn(num_slots, slot_dim) * slot_dim ** -0.5)
        if init_mode == "gaussian":
            self.init_log_sigma = nn.Parameter(torch.full((slot_dim,), math.log(slot_dim ** -0.5)))
        self.norm_input = nn.LayerNorm(input_dim)
        self.to_k = nn.Linear(input_dim, slot_dim, bias=False)
        self.to_v = nn.Linear(input_dim, slot_dim, bias=False)
        self.norm_slots = nn.LayerNorm(slot_dim)
        self.to_q = nn.Linear(slot_dim, slot_dim, bias=False)
        self.update = update if update is not None else VanillaUpdate(slot_dim, mlp_hidden)
        self.scale = slot_dim ** -0.5
        self.competition = competition

    def forward(self, inputs: torch.Tensor, init: torch.Tensor | None = None,
                return_attn: bool = False):
        """``init`` overrides the learned initial slots (``[N, D]`` or ``[B, N, D]``)."""
        b = inputs.shape[0]
        x = self.norm_input(inputs)
        k, v = self.to_k(x), self.to_v(x)
        slots = self.init_slots if init is None else init
        if slots.dim() == 2:
            slots = slots.unsqueeze(0).expand(b, -1, -1)
        if init is None and self.init_mode == "gaussian" and self.training:
            slots = slots + self.init_log_sigma.exp() * torch.randn_like(slots)
        attn = None
        for _ in range(self.iters):
            q = self.to_q(self.norm_slots(slots)) * self.scale
            logits = torch.einsum("bnd,bld->bnl", q, k)
            if self.competition:
                attn = logits.softmax(dim=1) + self.eps  # slots compete for each token
                weights = attn / attn.sum(dim=-1, keepdim=True)  # weighted mean over tokens
            else:  # plain cross-attention (softmax over tokens): a set latent, not object-centric
                attn = weights = logits.softmax(dim=-1)
            updates = torch.einsum("bnl,bld->bnd", weights, v)
            slots = self.update(slots, updates)
        return (slots, attn) if return_attn else slots
