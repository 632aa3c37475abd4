"""SRT encoder: per-pixel ray encoding + RGB -> strided conv stem -> pre-LN transformer over all views' tokens.

The first convolution is linear in its input ``cat(rgb, ray_code)``, so it is split into an RGB part and a ray
part: ``conv(cat(rgb, r)) == conv_rgb(rgb) + conv_ray(r)`` (both zero-padded, so exactly equal). The ray part does
not depend on the image: for fixed cameras (RL, evaluation) it is computed once and cached, which removes most
of the stem's first-layer cost from every later call. ``stem_mode="fused"`` runs the textbook single convolution
(the naive baseline of the benchmark); both modes share the same parameters.
"""
from __future__ import annotations

import hashlib

import torch
import torch.nn.functional as F
from torch import nn

from blockrl.data.rays import image_rays
from blockrl.encoders.ray_encoding import RayEncoder


class Attention(nn.Module):
    """Multi-head (self or cross) attention with ``F.scaled_dot_product_attention``."""

    def __init__(self, dim: int, heads: int, dim_head: int, kv_dim: int | None = None) -> None:
        super().__init__()
        self.heads, self.dim_head = heads, dim_head
        inner = heads * dim_head
        self.cross = kv_dim is not None
        if self.cross:
            self.to_q = nn.Linear(dim, inner, bias=False)
            self.to_kv = nn.Linear(kv_dim, 2 * inner, bias=False)
        else:
            self.to_qkv = nn.Linear(dim, 3 * inner, bias=False)
        self.to_out = nn.Linear(inner, dim)

    def _split(self, t: torch.Tensor) -> torch.Tensor:
        return t.unflatten(-1, (self.heads, self.dim_head)).transpose(-2, -3)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        if self.cross:
            if context is None:
                raise ValueError("cross-attention needs a context")
            q = self._split(self.to_q(x))
            k, v = map(self._split, self.to_kv(context).chunk(2, dim=-1))
        else:
            q, k, v = map(self._split, self.to_qkv(x).chunk(3, dim=-1))
        if q.device.type == "cpu" and q.dtype == torch.bfloat16:
            # measured here: PyTorch's CPU flash-attention kernel is 2-3x slower in bf16 than in fp32
            with torch.autocast("cpu", enabled=False):
                out = F.scaled_dot_product_attention(q.float(), k.float(), v.float()).to(q.dtype)
        else:
            out = F.scaled_dot_product_attention(q, k, v)
        return self.to_out(out.transpose(-2, -3).flatten(-2))


class TransformerBlock(nn.Module):
    """Pre-LN block: ``x + Attn(LN(x)[, LN(ctx)])``, then ``x + MLP(LN(x))``."""

    def __init__(self, dim: int, heads: int, dim_head: int, mlp_dim: int, kv_dim: int | None = None) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.norm_ctx = nn.LayerNorm(kv_dim) if kv_dim is not None else None
        self.attn = Attention(dim, heads, dim_head, kv_dim)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp_dim), nn.GELU(), nn.Linear(mlp_dim, dim))

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None) -> torch.Tensor:
        ctx = self.norm_ctx(context) if self.norm_ctx is not None else None
        x = x + self.attn(self.norm1(x), ctx)
        return x + self.mlp(self.norm2(x))


class ConvStem(nn.Module):
    """Blocks of (3x3 stride 1, ReLU, 3x3 stride 2, ReLU), then a 1x1 conv to ``out_dim``."""

    def __init__(self, ray_dim: int, blocks: list[list[int]], out_dim: int) -> None:
        super().__init__()
        if not blocks or any(len(b) != 2 for b in blocks):
            raise ValueError(f"conv_blocks must be a non-empty list of [mid, out] channel pairs, got {blocks}")
        mid0, out0 = blocks[0]
        self.rgb_conv = nn.Conv2d(3, mid0, 3, padding=1)
        self.ray_conv = nn.Conv2d(ray_dim, mid0, 3, padding=1, bias=False)
        layers: list[nn.Module] = [nn.Conv2d(mid0, out0, 3, stride=2, padding=1), nn.ReLU(inplace=True)]
        prev = out0
        for mid, out in blocks[1:]:
            layers += [nn.Conv2d(prev, mid, 3, padding=1), nn.ReLU(inplace=True),
                       nn.Conv2d(mid, out, 3, stride=2, padding=1), nn.ReLU(inplace=True)]
            prev = out
        layers.append(nn.Conv2d(prev, out_dim, 1))
        self.rest = nn.Sequential(*layers)
        self.downsample = 2 ** len(blocks)

    def first_fused(self, rgb: torch.Tensor, ray_code: torch.Tensor) -> torch.Tensor:
        """The naive first layer: one convolution over ``cat(rgb, ray_code)`` (same parameters)."""
        w = torch.cat([self.rgb_conv.weight, self.ray_conv.weight], dim=1)
        return F.conv2d(torch.cat([rgb, ray_code], dim=1), w, self.rgb_conv.bias, padding=1)

    def forward(self, rgb: torch.Tensor, ray_part: torch.Tensor) -> torch.Tensor:
        """``ray_part`` is ``ray_conv(ray_code)``, precomputed (and possibly cached) by the caller."""
        return self.rest(F.relu(self.rgb_conv(rgb) + ray_part))


class SRTEncoder(nn.Module):
    """``(pixels [B,V,H,W,3], extrinsics [B,V,4,4], intrinsics [B,V,3,3]) -> scene tokens [B, V*h*w, out_dim]``."""

    def __init__(self, ray_encoding: dict | None = None, conv_blocks=((96, 192), (192, 384), (384, 768)),
                 out_dim: int = 768, depth: int = 5, heads: int = 12, dim_head: int = 64, mlp_dim: int = 1536,
                 channels_last: bool = True, stem_mode: str = "split", cache_rays: bool = True) -> None:
        super().__init__()
        if stem_mode not in ("split", "fused"):
            raise ValueError(f"stem_mode must be 'split' or 'fused', got {stem_mode!r}")
        self.ray_encoder = RayEncoder(**(ray_encoding or {}))
        self.stem = ConvStem(self.ray_encoder.out_dim, [list(b) for b in conv_blocks], out_dim)
        self.blocks = nn.ModuleList(TransformerBlock(out_dim, heads, dim_head, mlp_dim) for _ in range(depth))
        self.norm = nn.LayerNorm(out_dim)
        self.out_dim = out_dim
        self.channels_last = channels_last
        self.stem_mode = stem_mode
        self.cache_rays = cache_rays
        self._cache: dict[str, tuple] = {}
        if channels_last:
            self.stem.to(memory_format=torch.channels_last)

    # ray part ---------------------------------------------------------------------------------------------
    def ray_code(self, extrinsics: torch.Tensor, intrinsics: torch.Tensor, height: int, width: int) -> torch.Tensor:
        """``[B*V, C_ray, H, W]`` ray encoding of every pixel (channels-last strides for free)."""
        origins, dirs = image_rays(extrinsics.flatten(0, -3).float(), intrinsics.flatten(0, -3).float(), height, width)
        code = self.ray_encoder(origins, dirs)  # [BV, H*W, C]
        return code.unflatten(1, (height, width)).permute(0, 3, 1, 2)

    def _tap_masks(self, height: int, width: int, device) -> torch.Tensor:
        """``[9, H, W]``: 1 where 3x3 tap ``(i, j)`` of a padding-1 conv reads inside the image."""
        key = (height, width, str(device))
        if getattr(self, "_masks_key", None) != key:
            ones = torch.ones(1, 1, height, width, device=device)
            eye = torch.eye(9, device=device).view(9, 1, 3, 3)
            self._masks = F.conv2d(ones, eye, padding=1)[0]  # tap t reads pixel (y+i-1, x+j-1)
            self._masks_key = key
        return self._masks

    def compute_ray_part(self, extrinsics, intrinsics, height: int, width: int) -> torch.Tensor:
        """``ray_conv(ray_code)`` computed exactly but cheaply: the origin code is constant over an image, so its
        3x3 conv is a per-image vector per tap times the tap's in-image mask (an einsum instead of a conv over
        ``6 * origin_octaves`` full-resolution channels); only the direction (and table-plane) code is convolved."""
        ext = extrinsics.flatten(0, -3).float()
        origins, dirs = image_rays(ext, intrinsics.flatten(0, -3).float(), height, width)
        no = 6 * self.ray_encoder.origin.num_octaves
        w = self.stem.ray_conv.weight  # [C, no + nd (+ plane), 3, 3]
        pixel_code = self.ray_encoder.pixel_code(origins, dirs).unflatten(1, (height, width)).permute(0, 3, 1, 2)
        part = F.conv2d(pixel_code, w[:, no:], padding=1)
        per_tap = torch.einsum("bc,oct->bot", self.ray_encoder.origin(ext[:, :3, 3]), w[:, :no].flatten(2))
        return part + torch.einsum("bot,thw->bohw", per_tap, self._tap_masks(height, width, ext.device))

    def ray_part(self, extrinsics, intrinsics, height: int, width: int) -> torch.Tensor:
        """``ray_conv(ray_code)``; cached per camera set when no gradient can flow into ``ray_conv``."""
        frozen = not (torch.is_grad_enabled() and self.stem.ray_conv.weight.requires_grad)
        if not (self.cache_rays and frozen):
            return self.compute_ray_part(extrinsics, intrinsics, height, width)
        w = self.stem.ray_conv.weight
        key = self._key("part", extrinsics, intrinsics, height, width)
        autocast = torch.is_autocast_enabled(w.device.type)
        hit = self._cache.get(key)
        # The weight itself is compared, not its version counter: fused Adam(W) on CPU updates parameters in place
        # without bumping ``_version``, so a version stamp served stale ray parts after training steps.
        if hit is not None and hit[0] == autocast and torch.equal(hit[1], w.detach()):
            return hit[2]
        part = self.compute_ray_part(extrinsics, intrinsics, height, width)
        if len(self._cache) >= 8:
            self._cache.pop(next(iter(self._cache)))
        self._cache[key] = (autocast, w.detach().clone(), part)
        return part

    def _key(self, kind: str, extrinsics, intrinsics, height, width) -> str:
        h = hashlib.sha1()
        for t in (extrinsics, intrinsics):
            h.update(t.detach().float().cpu().contiguous().numpy().tobytes())
        return f"{kind}:{height}x{width}:{extrinsics.device}:{h.hexdigest()}"

    def clear_cache(self) -> None:
        self._cache.clear()

    # forward ----------------------------------------------------------------------------------------------
    def forward(self, pixels: torch.Tensor, extrinsics: torch.Tensor, intrinsics: torch.Tensor) -> torch.Tensor:
        b, v, h, w, _ = pixels.shape
        rgb = pixels.flatten(0, 1).permute(0, 3, 1, 2)  # [BV,3,H,W], channels-last strides
        if self.stem_mode == "fused":
            code = self.ray_code(extrinsics, intrinsics, h, w)
            if not self.channels_last:
                rgb, code = rgb.contiguous(), code.contiguous()
            x = self.stem.rest(F.relu(self.stem.first_fused(rgb, code)))
        else:
            part = self.ray_part(extrinsics, intrinsics, h, w)
            if self.channels_last:
                rgb = rgb.contiguous(memory_format=torch.channels_last)
            else:
                rgb, part = rgb.contiguous(), part.contiguous()
            x = self.stem(rgb, part.contiguous(memory_format=torch.channels_last) if self.channels_last else part)
        tokens = x.flatten(2).transpose(1, 2).reshape(b, -1, x.shape[1])  # [B, V*h*w, C]
        for blk in self.blocks:
            tokens = blk(tokens)
        return self.norm(tokens)
