"""The public PyTorch OSRT (github.com/stelzner/osrt) at the encoder benchmark's reference config, for timing only.

Nothing of that repository is copied here: its modules are imported from a checkout the user fetches into a
scratch folder, and assembled at our reference sizes through their own constructor arguments::

    git clone https://github.com/stelzner/osrt /tmp/osrt-public && .venv/bin/pip install einops
    .venv/bin/python benchmarks/encoder_throughput.py --only reference --public-osrt /tmp/osrt-public

Its ``OSRTEncoder`` and ``SlotMixerDecoder`` fix the paper's sizes (5 transformer layers, 1536-wide slots), so the
parts they are made of are built directly: ``ImprovedSRTEncoder`` (3 conv blocks, ``depth`` transformer layers),
``SlotAttention``, and the Slot Mixer's ``RayPredictor`` (``input_mlp``), ``MixingBlock`` and ``RenderMLP``, which
is the reference config of ``encoder_throughput.py`` (its decoder's 12 heads of 5 and MLP 128 are
``RayPredictor(z_dim=64)``'s). One training step is theirs: MSE of the rendered target rays, backward, Adam.
"""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

import torch
from torch import nn


def import_osrt(repo: str | Path):
    """``(osrt.encoder, osrt.layers, osrt.decoder)`` from a checkout; a clear error when it is not one."""
    repo = Path(repo).expanduser().resolve()
    if not (repo / "osrt" / "encoder.py").is_file():
        raise SystemExit(f"--public-osrt {repo}: not a checkout of github.com/stelzner/osrt (no osrt/encoder.py); "
                         "fetch it with: git clone https://github.com/stelzner/osrt " + str(repo))
    sys.path.insert(0, str(repo))
    try:
        return tuple(importlib.import_module(f"osrt.{m}") for m in ("encoder", "layers", "decoder"))
    except ImportError as e:
        raise SystemExit(f"--public-osrt {repo}: importing it failed ({e}); it needs einops: "
                         ".venv/bin/pip install einops") from e
    finally:
        sys.path.remove(str(repo))


class PublicOSRT(nn.Module):
    """The public modules wired as their ``OSRT`` model and ``SlotMixerDecoder.forward`` wire them."""

    def __init__(self, repo, ref: dict) -> None:
        enc_mod, layers, dec_mod = import_osrt(repo)
        super().__init__()
        enc, dec = ref["encoder"], ref["decoder"]
        start = int(ref["ray_encoding"]["origin_start"])
        slot_dim, num_slots = int(ref["slot_dim"]), int(ref["num_slots"])
        self.srt = enc_mod.ImprovedSRTEncoder(num_conv_blocks=len(enc["conv_blocks"]), num_att_blocks=enc["depth"],
                                              pos_start_octave=start)
        self.slots = layers.SlotAttention(num_slots, input_dim=enc["out_dim"], slot_dim=slot_dim,
                                          hidden_dim=ref["slot_mlp_hidden"], iters=ref["slot_iters"])
        self.allocation = dec_mod.RayPredictor(num_att_blocks=dec["depth"], pos_start_octave=start, input_mlp=True,
                                               z_dim=slot_dim)
        self.mixing = dec_mod.MixingBlock(input_dim=180, slot_dim=slot_dim, att_dim=dec["mix_dim"])
        self.render = dec_mod.RenderMLP(input_dim=slot_dim + 180, hidden_dim=dec["render_hidden"])

    def loss(self, batch: dict) -> torch.Tensor:
        from blockrl.data.rays import image_rays

        pix = batch["input_pixels"]  # [B, V, H, W, 3]
        b, v, h, w, _ = pix.shape
        ext, K = batch["input_extrinsics"].flatten(0, 1), batch["input_intrinsics"].flatten(0, 1)
        origins, dirs = image_rays(ext, K, h, w)  # [BV, H*W, 3]
        images = pix.permute(0, 1, 4, 2, 3)  # their [B, V, 3, H, W]
        z = self.slots(self.srt(images, ext[:, :3, 3].view(b, v, 3), dirs.view(b, v, h, w, 3)))
        x, query = self.allocation(z, batch["target_origins"], batch["target_dirs"])
        mix, _ = self.mixing(x, z)
        pred = self.render(torch.cat((mix, query), -1))
        return ((pred - batch["target_rgb"]) ** 2).mean()


def public_stepper(repo, ref: dict, batch: dict):
    """One public training step (their loss, backward, Adam as in their trainer) as a callable."""
    model = PublicOSRT(repo, ref)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)

    def step():
        opt.zero_grad(set_to_none=True)
        model.loss(batch).backward()
        opt.step()

    return step
