"""Light-field decoders whose per-ray slot weights give segmentation; ``decoder.kind`` picks one.

- ``slot_mixer`` (OSRT; paper Eq. 2, the default): query ray -> sin/cos code -> query MLP -> cross-attention over
  the slots (pre-LN blocks) -> ``x``; ``w = softmax_n(W_q x . W_k z_n / sqrt(a))``; ``zbar = sum_n w_n z_n`` (an
  ``einsum``: the naive ``(w[..., None] * z[:, None]).sum(2)`` materialises ``[B, R, N, D]``);
  ``rgb = sigmoid(MLP([zbar, code]))``. One render per ray: cheap, but a single slot can learn to paint the
  whole scene, since nothing in the decoder makes slots compete for rays.
- ``mixture`` (the spatial-broadcast-style compositional decoder that OSRT compares against, as in Locatello et
  al.'s 2D slot attention): every slot renders every ray on its own, ``(rgb_n, a_n) = MLP([z_n, code])``, and
  ``w = softmax_n(a_n)``, ``rgb = sum_n w_n rgb_n``. N renders per ray; a slot only explains the rays it wins.
"""
from __future__ import annotations

import torch
from torch import nn

from blockrl.encoders.ray_encoding import RayEncoder
from blockrl.encoders.srt import TransformerBlock


def mix_einsum(weights: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
    """``[B,R,N] x [B,N,D] -> [B,R,D]`` as one batched matmul."""
    return torch.einsum("brn,bnd->brd", weights, slots)


def mix_broadcast(weights: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
    """The naive mix (public OSRT): broadcasts to ``[B, R, N, D]`` before summing. Kept for the benchmark."""
    return (weights.unsqueeze(-1) * slots.unsqueeze(1)).sum(2)


class SlotMixerDecoder(nn.Module):
    def __init__(self, slot_dim: int, ray_encoding: dict | None = None, query_mlp: bool = True, depth: int = 2,
                 heads: int = 12, dim_head: int | None = None, mlp_dim: int | None = None, mix_dim: int | None = None,
                 render_hidden: int = 64, render_layers: int = 2, mixer: str = "einsum") -> None:
        super().__init__()
        if mixer not in ("einsum", "broadcast"):
            raise ValueError(f"decoder mixer must be 'einsum' or 'broadcast', got {mixer!r}")
        self.ray_encoder = RayEncoder(**(ray_encoding or {}))
        q = self.ray_encoder.out_dim
        self.query_mlp = nn.Sequential(nn.Linear(q, 2 * q), nn.ReLU(inplace=True), nn.Linear(2 * q, q)) if query_mlp else None
        dim_head = dim_head or max(1, slot_dim // heads)
        mlp_dim = mlp_dim or 2 * slot_dim
        self.blocks = nn.ModuleList(TransformerBlock(q, heads, dim_head, mlp_dim, kv_dim=slot_dim) for _ in range(depth))
        self.norm = nn.LayerNorm(q)
        mix_dim = mix_dim or slot_dim
        self.to_q = nn.Linear(q, mix_dim, bias=False)
        self.to_k = nn.Linear(slot_dim, mix_dim, bias=False)
        self.scale = mix_dim ** -0.5
        layers: list[nn.Module] = []
        prev = slot_dim + q
        for _ in range(render_layers):
            layers += [nn.Linear(prev, render_hidden), nn.ReLU(inplace=True)]
            prev = render_hidden
        layers.append(nn.Linear(prev, 3))
        self.render_mlp = nn.Sequential(*layers)
        self.mixer = mixer

    def forward(self, slots: torch.Tensor, origins: torch.Tensor, dirs: torch.Tensor):
        """``slots [B,N,D], origins/dirs [B,R,3] -> rgb [B,R,3] in [0,1], weights [B,R,N]`` (sum to 1 over N)."""
        code = self.ray_encoder(origins, dirs)
        x = self.query_mlp(code) if self.query_mlp is not None else code
        for blk in self.blocks:
            x = blk(x, slots)
        x = self.norm(x)
        logits = torch.einsum("brd,bnd->brn", self.to_q(x), self.to_k(slots)) * self.scale
        weights = logits.float().softmax(dim=-1)
        mix = mix_einsum if self.mixer == "einsum" else mix_broadcast
        zbar = mix(weights.to(slots.dtype), slots)
        rgb = torch.sigmoid(self.render_mlp(torch.cat([zbar.to(code.dtype), code], dim=-1)).float())
        return rgb, weights


class MixtureDecoder(nn.Module):
    """Per-slot renders composited by softmax over slot alpha logits (``decoder.kind=mixture``).

    The first layer of ``MLP([z_n, code])`` is split into a slot part and a ray part that are added by
    broadcasting (``[B,1,N,H] + [B,R,1,H]``), so no ``[B, R, N, D + Q]`` input is materialised.
    """

    def __init__(self, slot_dim: int, ray_encoding: dict | None = None, render_hidden: int = 64,
                 render_layers: int = 2) -> None:
        super().__init__()
        if render_layers < 1:
            raise ValueError(f"the mixture decoder needs render_layers >= 1, got {render_layers}")
        self.ray_encoder = RayEncoder(**(ray_encoding or {}))
        self.slot_in = nn.Linear(slot_dim, render_hidden)
        self.ray_in = nn.Linear(self.ray_encoder.out_dim, render_hidden, bias=False)
        layers: list[nn.Module] = [nn.ReLU(inplace=True)]
        for _ in range(render_layers - 1):
            layers += [nn.Linear(render_hidden, render_hidden), nn.ReLU(inplace=True)]
        layers.append(nn.Linear(render_hidden, 4))  # rgb logits + alpha logit
        self.render_mlp = nn.Sequential(*layers)

    def forward(self, slots: torch.Tensor, origins: torch.Tensor, dirs: torch.Tensor):
        """``slots [B,N,D], origins/dirs [B,R,3] -> rgb [B,R,3] in [0,1], weights [B,R,N]`` (sum to 1 over N)."""
        code = self.ray_encoder(origins, dirs)
        h = self.slot_in(slots).unsqueeze(1) + self.ray_in(code).unsqueeze(2)  # [B, R, N, H]
        out = self.render_mlp(h).float()
        weights = out[..., 3].softmax(dim=-1)
        rgb = torch.einsum("brn,brnc->brc", weights, torch.sigmoid(out[..., :3]))
        return rgb, weights


DECODERS = {"slot_mixer": SlotMixerDecoder, "mixture": MixtureDecoder}
# SlotMixerDecoder sizes that the mixture decoder has no use for (scale configs carry them for both kinds)
_MIXER_ONLY = ("query_mlp", "depth", "heads", "dim_head", "mlp_dim", "mix_dim", "mixer")


def build_decoder(slot_dim: int, ray_encoding: dict | None = None, kind: str = "slot_mixer", **kwargs) -> nn.Module:
    """The decoder named by ``kind`` (``DECODERS``), from a scale's ``decoder`` section."""
    if kind not in DECODERS:
        raise ValueError(f"unknown decoder kind {kind!r}; allowed values are {sorted(DECODERS)}")
    if kind == "mixture":
        kwargs = {k: v for k, v in kwargs.items() if k not in _MIXER_ONLY}
    return DECODERS[kind](slot_dim, ray_encoding=ray_encoding, **kwargs)
