"""2D slot-attention yardstick: how hard is a dataset's object discovery for a plain image model? Prints JSON.

    .venv/bin/python benchmarks/slot_attention_2d.py --data data/clevr3d-small --minutes 30 --num-slots 4
    .venv/bin/python benchmarks/slot_attention_2d.py --data data/franka3d-small --minutes 30 --num-slots 5

A slot-attention autoencoder after Locatello et al. (2020) on single views of a blockrl dataset: a conv encoder
with a soft position embedding, slot attention with randomly sampled initial slots (learned mean and spread;
``SlotAttention`` of blockrl with its ``init`` override), a spatial-broadcast decoder per slot (broadcast at a
quarter of the resolution, two transposed-conv upsamplings, as their CLEVR decoder) giving RGB and an alpha logit,
alpha-softmax compositing, MSE loss, Adam with warm-up and exponential decay. Sized for one CPU core:
``--image-size`` (default 32, the views are area-downsampled) and 3x3 kernels of ``--channels`` width.

Every ``--eval-every`` steps it reports, on ``--eval-images`` test views, the reconstruction PSNR, FG-ARI
(ground-truth background left out) and object-only FG-ARI (background and robot left out) of the decoder's
alpha masks against the (nearest-downsampled) segmentation. If this model finds the objects of a dataset within
a budget and the 3D encoders do not, the gap is in the 3D models or their recipe; if it does not either, it is in
the data. ``--out`` also writes the JSON there.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from blockrl.data.storage import load_dataset  # noqa: E402
from blockrl.encoders.slot_attention import SlotAttention  # noqa: E402
from blockrl.envs.attributes import AGENT_ID, BACKGROUND_ID  # noqa: E402
from blockrl.metrics.ari import fg_ari, mean_ignoring_nan  # noqa: E402
from blockrl.metrics.psnr import mse_to_psnr  # noqa: E402
from blockrl.utils.machine import machine_info  # noqa: E402


def position_grid(size: int) -> torch.Tensor:
    """``[size, size, 4]``: (y, x, 1 - y, 1 - x) in [0, 1], Locatello et al.'s soft position embedding input."""
    r = torch.linspace(0.0, 1.0, size)
    y, x = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([y, x, 1 - y, 1 - x], dim=-1)


def conv_stack(c_in: int, width: int, c_out: int, layers: int) -> nn.Sequential:
    mods: list[nn.Module] = []
    for i in range(layers):
        last = i == layers - 1
        mods.append(nn.Conv2d(c_in if i == 0 else width, c_out if last else width, 3, padding=1))
        if not last:
            mods.append(nn.ReLU(inplace=True))
    return nn.Sequential(*mods)


class SlotAutoencoder2D(nn.Module):
    def __init__(self, image_size: int, num_slots: int, slot_dim: int = 64, channels: int = 32, iters: int = 3):
        super().__init__()
        self.size, self.num_slots, self.slot_dim = image_size, num_slots, slot_dim
        self.register_buffer("grid", position_grid(image_size), persistent=False)
        self.encoder = nn.Sequential(conv_stack(3, channels, channels, 4), nn.ReLU(inplace=True))
        self.enc_pos = nn.Linear(4, channels)
        self.enc_mlp = nn.Sequential(nn.LayerNorm(channels), nn.Linear(channels, slot_dim), nn.ReLU(inplace=True),
                                     nn.Linear(slot_dim, slot_dim))
        self.slot_attention = SlotAttention(num_slots, slot_dim, slot_dim, iters=iters, mlp_hidden=2 * slot_dim)
        self.slot_mu = nn.Parameter(torch.zeros(1, 1, slot_dim))
        self.slot_log_sigma = nn.Parameter(torch.full((1, 1, slot_dim), math.log(slot_dim ** -0.5)))
        if image_size % 4:
            raise ValueError(f"--image-size must be a multiple of 4 (the decoder upsamples twice), got {image_size}")
        self.register_buffer("dec_grid", position_grid(image_size // 4), persistent=False)
        self.dec_pos = nn.Linear(4, slot_dim)
        self.decoder = nn.Sequential(  # broadcast at size/4, two stride-2 upsamplings, RGB + alpha logit
            nn.ConvTranspose2d(slot_dim, channels, 4, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.ConvTranspose2d(channels, channels, 4, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.Conv2d(channels, 4, 3, padding=1))

    def forward(self, images: torch.Tensor):
        """``images [B, 3, S, S]`` in [0, 1] -> (reconstruction [B, 3, S, S], masks [B, K, S, S])."""
        b = images.shape[0]
        h = self.encoder(images).permute(0, 2, 3, 1) + self.enc_pos(self.grid)  # [B, S, S, C]
        tokens = self.enc_mlp(h.flatten(1, 2))
        init = self.slot_mu + self.slot_log_sigma.exp() * torch.randn(b, self.num_slots, self.slot_dim)
        slots = self.slot_attention(tokens, init=init)  # [B, K, D]
        x = slots.reshape(-1, self.slot_dim, 1, 1) + self.dec_pos(self.dec_grid).permute(2, 0, 1)  # broadcast
        out = self.decoder(x).view(b, self.num_slots, 4, self.size, self.size)
        rgb, alpha = out[:, :, :3], out[:, :, 3].softmax(dim=1)
        return (rgb * alpha.unsqueeze(2)).sum(1), alpha


def load_views(root: str, part: str, size: int, limit: int | None):
    """Every (scene, view) of a part as ``images [N, 3, s, s]`` float and ``segmentation [N, s, s]`` long."""
    td = load_dataset(root, part)
    n_scenes = td.shape[0] if limit is None else min(td.shape[0], max(1, math.ceil(limit / td["pixels"].shape[1])))
    pix = td["pixels"][:n_scenes].flatten(0, 1).permute(0, 3, 1, 2).float().div_(255.0)
    seg = td["segmentation"][:n_scenes].flatten(0, 1).long()
    if pix.shape[-1] != size:
        pix = F.interpolate(pix, size=(size, size), mode="area")
        seg = F.interpolate(seg[:, None].float(), size=(size, size), mode="nearest")[:, 0].long()
    if limit is not None:
        pix, seg = pix[:limit], seg[:limit]
    return pix, seg


@torch.no_grad()
def evaluate(model: SlotAutoencoder2D, images: torch.Tensor, seg: torch.Tensor, batch: int = 64) -> dict:
    mse, ari, obj_ari = [], [], []
    for i in range(0, images.shape[0], batch):
        x, s = images[i:i + batch], seg[i:i + batch]
        recon, masks = model(x)
        mse.append(((recon - x) ** 2).flatten(1).mean(1))
        w = masks.flatten(2).transpose(1, 2)  # [B, S*S, K]
        ari.append(fg_ari(w, s.flatten(1), ignore_ids=(BACKGROUND_ID,)))
        obj_ari.append(fg_ari(w, s.flatten(1), ignore_ids=(BACKGROUND_ID, AGENT_ID)))
    return {"psnr": float(mse_to_psnr(torch.cat(mse)).mean()), "fg_ari": mean_ignoring_nan(torch.cat(ari)),
            "obj_fg_ari": mean_ignoring_nan(torch.cat(obj_ari))}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="a blockrl-generate dataset folder")
    p.add_argument("--num-slots", type=int, required=True, help="objects + 1 (+ 1 with a robot)")
    p.add_argument("--minutes", type=float, default=30.0, help="training wall-clock budget")
    p.add_argument("--steps", type=int, default=None, help="stop after this many steps (whichever comes first)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--image-size", type=int, default=32)
    p.add_argument("--channels", type=int, default=32)
    p.add_argument("--slot-dim", type=int, default=64)
    p.add_argument("--iters", type=int, default=3)
    p.add_argument("--lr", type=float, default=4e-4)
    p.add_argument("--warmup-steps", type=int, default=1000)
    p.add_argument("--decay-steps", type=int, default=20000, help="lr halves every this many steps")
    p.add_argument("--eval-every", type=int, default=500)
    p.add_argument("--eval-images", type=int, default=256)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="also write the JSON to this file")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    train_x, _ = load_views(a.data, "train", a.image_size, None)
    test_x, test_seg = load_views(a.data, "test", a.image_size, a.eval_images)
    model = SlotAutoencoder2D(a.image_size, a.num_slots, a.slot_dim, a.channels, a.iters)
    opt = torch.optim.Adam(model.parameters(), lr=a.lr)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: min(1.0, (s + 1) / a.warmup_steps) * 0.5 ** (s / a.decay_steps))
    gen = torch.Generator().manual_seed(a.seed)
    curve, step, t0 = [], 0, time.perf_counter()

    def record():
        model.eval()
        row = {"step": step, "minutes": round((time.perf_counter() - t0) / 60, 2), **evaluate(model, test_x, test_seg)}
        model.train()
        curve.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)

    while (time.perf_counter() - t0) / 60 < a.minutes and (a.steps is None or step < a.steps):
        idx = torch.randint(train_x.shape[0], (a.batch_size,), generator=gen)
        x = train_x[idx]
        recon, _ = model(x)
        loss = F.mse_loss(recon, x)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        sched.step()
        step += 1
        if step % a.eval_every == 0:
            record()
    if not curve or curve[-1]["step"] != step:
        record()
    result = {"benchmark": "slot_attention_2d", "machine": machine_info(), "data": a.data,
              "train_views": int(train_x.shape[0]),
              "config": {k: v for k, v in vars(a).items() if k not in ("data", "out")},
              "ms_per_step": round(1000 * (time.perf_counter() - t0) / max(step, 1), 1),
              "final": curve[-1], "best_obj_fg_ari": max(r["obj_fg_ari"] for r in curve), "curve": curve}
    print(json.dumps(result))
    if a.out:
        Path(a.out).write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
