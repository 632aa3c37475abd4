"""The frozen encoder of an RL run (``blockrl-train`` / ``blockrl-eval``), from its ``encoder`` config."""
from __future__ import annotations

from collections.abc import Mapping

import torch

from blockrl.encoders.checkpoint import apply_layout, instantiate_encoder, load_encoder, plain
from blockrl.encoders.layout import read_layout_file


def check_encoder(model) -> str:
    """``"state"`` or ``"image"``; a TypeError naming the class for anything that is not an encoder."""
    has_layout = hasattr(model, "layout")
    if has_layout and hasattr(model, "encode_state") and hasattr(model, "encode_goal"):
        return "state"
    if has_layout and hasattr(model, "encode"):
        return "image"
    raise TypeError(f"{type(model).__module__}.{type(model).__qualname__} is not an encoder: it needs a .layout "
                    "(SlotLayout) and encode(pixels, cam_extrinsics, cam_intrinsics) -> slots, or "
                    "encode_state(...) and encode_goal(...)")


def build_encoder(enc_cfg: Mapping) -> torch.nn.Module:
    """The frozen encoder (eval mode, no gradients) that an encoder config describes.

    - ``checkpoint: PATH`` set: the encoder of that ``blockrl-pretrain`` checkpoint, rebuilt through its stored
      ``_target_`` (the config's other constructor keys are not used);
    - otherwise ``hydra.utils.instantiate`` of the config (``encoder=state``). An image encoder (``encode`` but
      no ``encode_state``) built this way would be untrained: ValueError.
    - ``layout: PATH`` set (a ``blockrl-analyze`` output folder or its ``layout.json``): that layout (e.g. the
      position blocks the analysis found) replaces the encoder's; it must have the encoder's slot count and size.

    A module without ``.layout`` and ``encode`` or ``encode_state``/``encode_goal`` raises TypeError.
    """
    cfg = plain(enc_cfg)
    ckpt, layout = cfg.get("checkpoint"), cfg.get("layout")
    model = load_encoder(ckpt) if ckpt else instantiate_encoder(cfg)
    kind = check_encoder(model)
    if kind == "image" and not ckpt:
        name = cfg.get("name") or cfg.get("_target_")
        raise ValueError(f"encoder={name} is an image encoder: pass encoder.checkpoint=PATH of a blockrl-pretrain "
                         "run, or use encoder=state")
    if layout:
        found, _ = read_layout_file(layout)
        apply_layout(model, found, f"encoder.layout={layout}")
    if isinstance(model, torch.nn.Module):
        model.eval()
        model.requires_grad_(False)
    return model
