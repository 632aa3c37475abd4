"""Running mean/std normalisation of slot features (ECRL and OpenAI's HER normalise their inputs this way).

Why: slot features mix very different scales. The oracle state slots hold positions (about +-1) beside one-hot
factor blocks and constant or zero-padded entries, and learned slots have no fixed scale at all. An MLP of
default initialisation then hardly sees the positions it must act on. Normalising each feature to zero mean and
unit variance (clipped to ``+-clip``), with statistics shared by all slots so that permuting slots still
commutes with it, puts every feature on the same footing; constant features map to zero.

An RL run (:func:`blockrl.rl.run.make_run`) owns one :class:`SlotNormalizer`, updates it with every collected
batch (current and goal slots, :mod:`blockrl.rl.collect`), normalises replay batches with the current statistics
before the TD3 loss, and wraps the actor for acting (:class:`NormalizedActor`); its state is checkpointed so that ``blockrl-eval`` acts exactly as training did.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn


class SlotNormalizer(nn.Module):
    """Per-feature running statistics over ``[..., N, D]`` slots (shared by the N slots).

    Counts are per feature, so that :meth:`forget` can restart some features' statistics (``init_from``: the
    features a source run never saw vary) while the others keep theirs."""

    def __init__(self, dim: int, clip: float = 5.0, eps: float = 1e-2) -> None:
        super().__init__()
        if dim < 1:
            raise ValueError(f"SlotNormalizer dim must be >= 1, got {dim}")
        self.dim, self.clip, self.eps = int(dim), float(clip), float(eps)
        self.register_buffer("count", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("total", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("total_sq", torch.zeros(dim, dtype=torch.float64))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        count = state_dict.get(prefix + "count")
        if count is not None and count.dim() == 0:  # checkpoints from before per-feature counts
            state_dict[prefix + "count"] = count.expand(self.dim).clone()
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @torch.no_grad()
    def update(self, slots: torch.Tensor) -> None:
        if slots.shape[-1] != self.dim:
            raise ValueError(f"slots have feature size {slots.shape[-1]}, the normaliser {self.dim}")
        x = slots.detach().reshape(-1, self.dim).to(self.total.device, torch.float64)
        self.count += x.shape[0]
        self.total += x.sum(0)
        self.total_sq += x.square().sum(0)

    def stats(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mean, std)`` in float32; identity (0, 1) for a feature before its first update."""
        seen = self.count > 0
        n = self.count.clamp_min(1.0)
        mean = torch.where(seen, self.total / n, 0.0)
        var = torch.where(seen, (self.total_sq / n - mean.square()).clamp_min(self.eps ** 2), 1.0)
        return mean.float(), var.sqrt().float()

    def constant_features(self) -> torch.Tensor:
        """``[D]`` bool: features whose variance is at the floor (never varied), unseen ones included."""
        n = self.count.clamp_min(1.0)
        var = self.total_sq / n - (self.total / n).square()
        return (self.count == 0) | (var <= self.eps ** 2)

    @torch.no_grad()
    def forget(self, features: torch.Tensor) -> None:
        """Restart the statistics of ``features`` (``[D]`` bool); the others keep theirs."""
        for buf in (self.count, self.total, self.total_sq):
            buf[features.to(buf.device)] = 0.0

    def forward(self, slots: torch.Tensor) -> torch.Tensor:
        mean, std = self.stats()
        return ((slots - mean.to(slots)) / std.to(slots)).clamp(-self.clip, self.clip)

    def normalize(self, td: TensorDictBase, keys: Sequence) -> TensorDictBase:
        """A shallow copy of ``td`` whose ``keys`` (those present) are normalised; ``td`` itself is untouched."""
        out = td.clone(False)
        for key in keys:
            x = out.get(key, None)
            if x is not None:
                out.set(key, self(x))
        return out


class NormalizedActor(TensorDictModuleBase):
    """Runs ``actor`` on normalised copies of its slot inputs and writes only its outputs back."""

    def __init__(self, actor, normalizer: SlotNormalizer) -> None:
        super().__init__()
        self.actor, self.normalizer = actor, normalizer
        self.in_keys = list(actor.in_keys)
        self.out_keys = list(actor.out_keys)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        out = self.actor(self.normalizer.normalize(td.select(*self.in_keys), self.in_keys))
        for key in self.out_keys:
            td.set(key, out.get(key))
        return td
