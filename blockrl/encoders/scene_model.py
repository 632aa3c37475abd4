"""SceneModel: SRT encoder + (block-)slot attention + Slot Mixer decoder, its losses and its checkpoints.

One class covers ``encoder=osrt`` (``slot_update="vanilla"``, no mask losses), ``encoder=blockslot``
(``slot_update="blockslot"``: Eq. 6/7 updates, mask losses Eq. 4/5) and the App. B.4 ablations
(``slot_update="vanilla"`` with mask losses; ``slot_update="all_blockslot"``; ``num_blocks``, ``num_prototypes``,
``lambda_bg``/``lambda_agent``) and a non-object-centric baseline (``encoder=setlatent``: ``slot_competition=False``,
a set of latents by plain cross-attention, no slot competition). The constructor's keyword arguments are the
whole model config: they are what a checkpoint stores (with ``_target_``) and what :func:`build_scene_model`
accepts.
"""
from __future__ import annotations

import inspect
import os
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from blockrl.encoders.block_slot import BlockSlotUpdate
from blockrl.encoders.checkpoint import SCENE_MODEL_TARGET, apply_layout, encoder_state, load_encoder
from blockrl.encoders.checkpoint import plain as _plain
from blockrl.encoders.decoder import build_decoder
from blockrl.encoders.layout import SlotLayout, read_layout_file
from blockrl.encoders.slot_attention import SlotAttention, VanillaUpdate
from blockrl.encoders.srt import SRTEncoder
from blockrl.utils.io import save_checkpoint

SLOT_UPDATES = ("vanilla", "blockslot", "all_blockslot")
MASK_LOSSES = ("paper", "bce", "balanced")
BATCH_KEYS = ("input_pixels", "input_extrinsics", "input_intrinsics", "target_origins", "target_dirs", "target_rgb")


class SceneModel(nn.Module):
    def __init__(self, num_slots: int = 5, slot_dim: int = 64, num_agent_slots: int = 1,
                 slot_update: str = "vanilla", num_blocks: int | None = None, num_prototypes: int = 16,
                 slot_iters: int = 3, slot_mlp_hidden: int = 128, ray_encoding: dict | None = None,
                 encoder: dict | None = None, decoder: dict | None = None, lambda_bg: float = 0.0,
                 lambda_agent: float = 0.0, render_chunk: int = 8192, slot_competition: bool = True,
                 slot_init: str = "learned", memory_readout: str = "replace",
                 memory_norm: bool = False, mask_loss: str = "paper") -> None:
        super().__init__()
        self._config = _plain({k: v for k, v in locals().items() if k in _ARGS})
        if mask_loss not in MASK_LOSSES:
            raise ValueError(f"mask_loss must be one of {MASK_LOSSES}, got {mask_loss!r}")
        self.mask_loss = mask_loss
        if slot_update not in SLOT_UPDATES:
            raise ValueError(f"slot_update must be one of {SLOT_UPDATES}, got {slot_update!r}")
        if num_agent_slots < 0 or num_slots < 2 + num_agent_slots:
            raise ValueError(f"num_slots={num_slots} must hold 1 background + {num_agent_slots} agent slot(s) "
                             f"+ at least 1 object slot")
        if slot_update != "vanilla" and (num_blocks is None or num_blocks < 1 or slot_dim % num_blocks):
            raise ValueError(f"slot_update={slot_update!r} needs num_blocks dividing slot_dim={slot_dim}, "
                             f"got num_blocks={num_blocks}")
        ray_encoding = dict(ray_encoding or {})
        self.encoder = SRTEncoder(ray_encoding=ray_encoding, **dict(encoder or {}))
        num_special = 1 + num_agent_slots
        if slot_update == "vanilla":
            update = VanillaUpdate(slot_dim, slot_mlp_hidden)
        else:
            update = BlockSlotUpdate(num_slots, slot_dim, num_special, num_blocks, num_prototypes, slot_mlp_hidden,
                                     mode="mixed" if slot_update == "blockslot" else "all_block",
                                     memory_readout=memory_readout, memory_norm=bool(memory_norm))
        self.slot_attention = SlotAttention(num_slots, slot_dim, self.encoder.out_dim, slot_iters,
                                            slot_mlp_hidden, update=update, competition=bool(slot_competition),
                                            init_mode=slot_init)
        self.decoder = build_decoder(slot_dim, ray_encoding=ray_encoding, **dict(decoder or {}))
        self.lambda_bg, self.lambda_agent = float(lambda_bg), float(lambda_agent)
        self.render_chunk = int(render_chunk)
        self._layout = SlotLayout(num_slots=num_slots, slot_dim=slot_dim, background=(0,),
                                  agent=tuple(range(1, num_special)), objects=tuple(range(num_special, num_slots)),
                                  num_blocks=None if slot_update == "vanilla" else num_blocks)

    # contract ---------------------------------------------------------------------------------------------
    @property
    def config(self) -> dict:
        """Plain-dict constructor arguments (what checkpoints store)."""
        return dict(self._config)

    @property
    def layout(self) -> SlotLayout:
        return self._layout

    def set_layout(self, layout: SlotLayout) -> None:
        """Adopt an analysed layout (e.g. with ``position_blocks``); its slot roles must match this model's."""
        mine = self._layout.to_dict()
        theirs = layout.to_dict()
        diff = [k for k in mine if k != "position_blocks" and mine[k] != theirs[k]]
        if diff:
            raise ValueError(f"layout does not match the model on {diff}: model {mine}, given {theirs}")
        self._layout = layout

    def encode(self, pixels: torch.Tensor, cam_extrinsics: torch.Tensor, cam_intrinsics: torch.Tensor) -> torch.Tensor:
        """``pixels [B,V,H,W,3]`` (float in [0,1] or uint8), cameras ``[B,V,4,4]``, ``[B,V,3,3]`` -> ``slots [B,N,D]``."""
        if pixels.dim() != 5 or pixels.shape[-1] != 3:
            raise ValueError(f"encode expects pixels [B,V,H,W,3], got {tuple(pixels.shape)}")
        b, v = pixels.shape[:2]
        if cam_extrinsics.shape != (b, v, 4, 4) or cam_intrinsics.shape != (b, v, 3, 3):
            raise ValueError(f"encode expects cam_extrinsics [{b},{v},4,4] and cam_intrinsics [{b},{v},3,3], got "
                             f"{tuple(cam_extrinsics.shape)} and {tuple(cam_intrinsics.shape)}")
        if pixels.dtype == torch.uint8:
            pixels = pixels.float() / 255.0
        elif not pixels.is_floating_point():
            raise ValueError(f"pixels must be uint8 or float in [0,1], got {pixels.dtype}")
        tokens = self.encoder(pixels.float(), cam_extrinsics, cam_intrinsics)
        return self.slot_attention(tokens).float()

    def render(self, slots: torch.Tensor, ray_origins: torch.Tensor, ray_dirs: torch.Tensor,
               chunk: int | None = None):
        """``slots [B,N,D], rays [B,R,3] -> (rgb [B,R,3], slot_weights [B,R,N])``, ``chunk`` rays at a time."""
        if slots.dim() != 3 or ray_origins.dim() != 3 or ray_origins.shape != ray_dirs.shape or ray_origins.shape[-1] != 3:
            raise ValueError(f"render expects slots [B,N,D] and rays [B,R,3]; got {tuple(slots.shape)}, "
                             f"{tuple(ray_origins.shape)}, {tuple(ray_dirs.shape)}")
        chunk = chunk or self.render_chunk
        r = ray_origins.shape[1]
        if r <= chunk:
            return self.decoder(slots, ray_origins, ray_dirs)
        parts = [self.decoder(slots, ray_origins[:, i:i + chunk], ray_dirs[:, i:i + chunk]) for i in range(0, r, chunk)]
        return torch.cat([p[0] for p in parts], 1), torch.cat([p[1] for p in parts], 1)

    def forward(self, pixels, cam_extrinsics, cam_intrinsics, ray_origins, ray_dirs):
        return self.render(self.encode(pixels, cam_extrinsics, cam_intrinsics), ray_origins, ray_dirs)

    def loss(self, batch) -> dict[str, torch.Tensor]:
        """Eq. 5 on a loader batch: ``recon`` (Eq. 3, mean over rays and channels) + lambda * mask losses, averaged
        over sampled rays instead of summed, so lambdas are relative to ``recon``.

        ``mask_loss="paper"`` is Eq. 4, ``|w_role * rgb - m_gt * target|^2``. Its gradient on a slot-weight logit
        carries a factor ``w (1 - w)``: once the background slot owns a pixel (``w_bg -> 1``), an object pixel no
        longer pushes it away. ``"bce"`` is the binary cross-entropy of ``w_role`` against ``m_gt``, whose logit
        gradient ``w - m`` does not vanish there. ``"balanced"`` is Eq. 4's term averaged over the role's pixels
        and over the other pixels separately, then the two means averaged: the background is ~90% of the rays, so
        under a plain mean the quickest descent is to raise the background slot's weight on every ray, objects
        included (measured: from a model with formed object slots, its weight on object pixels went from 0.24 to
        0.93 within 25 steps, and the object slots lost every object pixel); balanced, a weight raised everywhere
        gains on one half what it loses on the other.
        """
        missing = [k for k in BATCH_KEYS if k not in batch.keys()]
        if missing:
            raise KeyError(f"batch lacks {missing}; a SceneModel batch needs {list(BATCH_KEYS)} (+ target_seg)")
        slots = self.encode(batch["input_pixels"], batch["input_extrinsics"], batch["input_intrinsics"])
        rgb, w = self.decoder(slots, batch["target_origins"], batch["target_dirs"])
        target = batch["target_rgb"].float()
        recon = F.mse_loss(rgb, target)
        zero = recon.new_zeros(())
        out = {"recon": recon, "mask_bg": zero, "mask_agent": zero}
        total = recon
        if "target_seg" in batch.keys():
            seg = batch["target_seg"]
            terms = [("mask_bg", self._layout.background, seg == 0, self.lambda_bg)]
            if self._layout.agent:
                terms.append(("mask_agent", self._layout.agent, seg == 1, self.lambda_agent))
            for name, idx, gt, lam in terms:
                w_role = w[..., list(idx)].sum(-1)
                if self.mask_loss == "bce":
                    m = F.binary_cross_entropy(w_role.float().clamp(1e-6, 1 - 1e-6), gt.float())
                else:
                    err = ((w_role.unsqueeze(-1) * rgb - gt.unsqueeze(-1).float() * target) ** 2).sum(-1)
                    m = err.mean() if self.mask_loss == "paper" else _balanced_mean(err, gt)
                out[name] = m
                if lam:
                    total = total + lam * m
        elif self.lambda_bg or self.lambda_agent:
            raise KeyError("mask losses are enabled (lambda_bg/lambda_agent > 0) but the batch has no target_seg")
        out["loss"] = total
        out["psnr"] = -10.0 * torch.log10(recon.detach().clamp_min(1e-10))
        return out

    # checkpoints ------------------------------------------------------------------------------------------
    def checkpoint_state(self, step: int = 0, analysis: dict | None = None) -> dict:
        """``{config: {_target_: SceneModel, **config}, model, layout, step, [analysis]}`` (see :mod:`.checkpoint`)."""
        extra = {} if analysis is None else {"analysis": analysis}
        return encoder_state(self, {"_target_": SCENE_MODEL_TARGET, **self.config}, step, **extra)

    def save(self, path: str | os.PathLike, step: int = 0, analysis: dict | None = None, **extra) -> None:
        save_checkpoint(path, {**self.checkpoint_state(step, analysis), **extra})


_ARGS = [p for p in inspect.signature(SceneModel.__init__).parameters if p != "self"]


def _balanced_mean(err: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Mean of ``err`` over the ``gt`` rays and over the others, averaged (a class that is absent counts 0)."""
    gt = gt.to(err.dtype)
    inside = (err * gt).sum() / gt.sum().clamp_min(1)
    outside = (err * (1 - gt)).sum() / (1 - gt).sum().clamp_min(1)
    return 0.5 * (inside + outside)


def build_scene_model(cfg: Any = None, **overrides) -> SceneModel:
    """A SceneModel from a config (dict / DictConfig / Hydra node) and keyword overrides: the ``_target_`` of
    ``conf/encoder/*.yaml``, so ``hydra.utils.instantiate`` of those configs lands here.

    ``name`` is ignored; ``checkpoint: PATH`` loads that checkpoint's encoder instead (:func:`load_encoder`);
    ``layout: PATH`` (an analysis folder or its ``layout.json``) is then adopted. Unknown keys raise, naming the
    allowed ones.
    """
    c = {**(_plain(cfg) or {}), **_plain(overrides)}
    for k in ("_target_", "_recursive_", "_convert_", "name"):
        c.pop(k, None)
    ckpt, layout = c.pop("checkpoint", None), c.pop("layout", None)
    unknown = sorted(set(c) - set(_ARGS))
    if unknown and not ckpt:
        raise ValueError(f"unknown scene-model config keys {unknown}; allowed: {_ARGS} (+ checkpoint, layout, name)")
    model = load_encoder(ckpt) if ckpt else SceneModel(**c)
    if layout:
        apply_layout(model, read_layout_file(layout)[0], f"layout={layout}")
    return model


def load_scene_model(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> torch.nn.Module:
    """The encoder of a checkpoint written by :meth:`SceneModel.save` or ``blockrl-pretrain``: the class its
    config's ``_target_`` names (a SceneModel for blockrl's encoders and for checkpoints without ``_target_``)."""
    return load_encoder(path, map_location=map_location)
