"""``TinyEncoder``: a small image encoder written against blockrl's encoder contract only.

It pools each view's colours with the view's camera position into one feature, maps it to ``num_slots`` slots
of ``num_blocks`` blocks, and renders a ray by mixing per-slot colours with softmax weights over the slots. It
shares no code with blockrl's SceneModel: what makes it trainable by ``blockrl-pretrain`` and usable by
``blockrl-train`` is ``layout``, ``set_layout``, ``encode``, ``render`` and ``loss``.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from blockrl.encoders.layout import SlotLayout


class TinyEncoder(nn.Module):
    def __init__(self, num_slots: int = 4, slot_dim: int = 8, num_blocks: int = 2, hidden: int = 16) -> None:
        super().__init__()
        self.num_slots, self.slot_dim = num_slots, slot_dim
        self.view = nn.Linear(6, hidden)  # mean colour + camera position of a view
        self.to_slots = nn.Linear(hidden, num_slots * slot_dim)
        self.decode = nn.Sequential(nn.Linear(slot_dim + 6, hidden), nn.ReLU(), nn.Linear(hidden, 4))
        self._layout = SlotLayout(num_slots=num_slots, slot_dim=slot_dim, background=(0,), agent=(1,),
                                  objects=tuple(range(2, num_slots)), num_blocks=num_blocks)

    @property
    def layout(self) -> SlotLayout:
        return self._layout

    def set_layout(self, layout: SlotLayout) -> None:
        if layout.with_position_blocks(()) != self._layout.with_position_blocks(()):
            raise ValueError(f"TinyEncoder's slot roles are {self._layout}, not {layout}")
        self._layout = layout

    def encode(self, pixels: torch.Tensor, cam_extrinsics: torch.Tensor, cam_intrinsics: torch.Tensor) -> torch.Tensor:
        """``pixels [B,V,H,W,3]`` (uint8 or float in [0,1]) -> ``slots [B,N,D]``."""
        if pixels.dtype == torch.uint8:
            pixels = pixels.float() / 255.0
        per_view = torch.cat([pixels.float().mean((2, 3)), cam_extrinsics[..., :3, 3].float()], -1)
        feature = F.relu(self.view(per_view)).mean(1)
        return self.to_slots(feature).view(-1, self.num_slots, self.slot_dim)

    def render(self, slots, ray_origins, ray_dirs, chunk=None):
        """``slots [B,N,D]``, rays ``[B,R,3]`` -> ``(rgb [B,R,3], slot_weights [B,R,N])``."""
        b, r, n = ray_origins.shape[0], ray_origins.shape[1], slots.shape[1]
        rays = torch.cat([ray_origins, ray_dirs], -1).unsqueeze(2).expand(b, r, n, 6)
        out = self.decode(torch.cat([slots.unsqueeze(1).expand(b, r, n, self.slot_dim), rays], -1))
        weights = out[..., 3].softmax(-1)
        rgb = (weights.unsqueeze(-1) * out[..., :3].sigmoid()).sum(2)
        return rgb, weights

    def loss(self, batch) -> dict:
        slots = self.encode(batch["input_pixels"], batch["input_extrinsics"], batch["input_intrinsics"])
        rgb, _ = self.render(slots, batch["target_origins"], batch["target_dirs"])
        recon = F.mse_loss(rgb, batch["target_rgb"].float())
        return {"loss": recon, "recon": recon, "psnr": -10.0 * torch.log10(recon.detach().clamp_min(1e-10))}
