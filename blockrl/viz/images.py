"""Image helpers every figure uses: uint8 conversion, grids with text labels, segmentation colours, crops, PNG.

Images are numpy ``[H, W, 3]`` (float in ``[0, 1]`` or uint8; torch tensors are accepted). Everything returns
uint8 ``[H, W, 3]`` so figures can be composed and written without matplotlib.
"""
from __future__ import annotations

import io
import os
from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from blockrl.utils.io import atomic_write_bytes

# Distinct colours for segment / slot ids (id 0 first). Beyond the list, colours come from a seeded generator.
PALETTE: np.ndarray = np.array(
    [
        [255, 255, 255], [90, 90, 90], [230, 25, 75], [60, 180, 75], [0, 130, 200], [255, 225, 25],
        [145, 30, 180], [70, 240, 240], [245, 130, 48], [240, 50, 230], [210, 245, 60], [0, 128, 128],
        [170, 110, 40], [128, 0, 0], [0, 0, 128], [128, 128, 0],
    ],
    dtype=np.uint8,
)


def save_figure(fig, out: str | os.PathLike, dpi: int = 110) -> str:
    """Write a matplotlib figure as PNG atomically (readers never see half a file) and close it."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    plt.close(fig)
    atomic_write_bytes(out, buf.getvalue())
    return str(out)


def to_uint8(img) -> np.ndarray:
    """``[H, W, 3]`` (or ``[H, W]``) float in [0, 1] / uint8 / torch -> uint8 ``[H, W, 3]``."""
    if hasattr(img, "detach"):
        img = img.detach().cpu().numpy()
    img = np.asarray(img)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=-1)
    if img.ndim != 3 or img.shape[-1] not in (1, 3):
        raise ValueError(f"expected an image [H, W, 3] or [H, W]; got shape {img.shape}")
    if img.shape[-1] == 1:
        img = np.repeat(img, 3, axis=-1)
    if img.dtype == np.uint8:
        return img
    return (np.clip(np.nan_to_num(img.astype(np.float64)), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def palette(n: int) -> np.ndarray:
    """``[n, 3]`` uint8 colours for ids ``0..n-1``."""
    if n <= len(PALETTE):
        return PALETTE[:n]
    extra = np.random.default_rng(0).integers(40, 256, size=(n - len(PALETTE), 3)).astype(np.uint8)
    return np.concatenate([PALETTE, extra])


def colorize_segmentation(ids, num_ids: int | None = None) -> np.ndarray:
    """Integer ids ``[H, W]`` (segment or argmax slot) -> uint8 ``[H, W, 3]`` colours (id 0 white)."""
    if hasattr(ids, "detach"):
        ids = ids.detach().cpu().numpy()
    ids = np.asarray(ids).astype(np.int64)
    if ids.ndim != 2 or (ids < 0).any():
        raise ValueError(f"expected non-negative integer ids [H, W]; got shape {ids.shape}")
    n = int(ids.max()) + 1 if num_ids is None else num_ids
    return palette(max(n, int(ids.max()) + 1))[ids]


def composite(rgb, weight, background: float = 1.0) -> np.ndarray:
    """One slot's contribution: ``rgb * w + background * (1 - w)`` for a weight map ``[H, W]`` in [0, 1]."""
    rgb = to_uint8(rgb).astype(np.float64) / 255.0
    w = np.asarray(weight.detach().cpu() if hasattr(weight, "detach") else weight, dtype=np.float64)[..., None]
    return to_uint8(rgb * w + background * (1.0 - w))


def upscale(img, factor: int) -> np.ndarray:
    """Nearest-neighbour enlargement (small renders stay crisp)."""
    img = to_uint8(img)
    return img if factor <= 1 else img.repeat(factor, axis=0).repeat(factor, axis=1)


def resize(img, size: tuple[int, int], nearest: bool = False) -> np.ndarray:
    """Resize to ``(height, width)`` (bilinear, or nearest-neighbour to keep small renders' pixels crisp)."""
    h, w = size
    return np.asarray(Image.fromarray(to_uint8(img)).resize((w, h), Image.NEAREST if nearest else Image.BILINEAR))


def crop_to_mask(img, mask, size: int = 32, margin: int = 2) -> np.ndarray:
    """Square crop around the ``True`` pixels of ``mask [H, W]``, resized to ``size``; an empty mask gives the whole image."""
    img = to_uint8(img)
    mask = np.asarray(mask.detach().cpu() if hasattr(mask, "detach") else mask, dtype=bool)
    if mask.shape != img.shape[:2]:
        raise ValueError(f"mask {mask.shape} does not match image {img.shape[:2]}")
    if not mask.any():
        return resize(img, (size, size), nearest=True)
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    cy, cx = (rows[0] + rows[-1]) / 2, (cols[0] + cols[-1]) / 2
    half = max(rows[-1] - rows[0], cols[-1] - cols[0]) / 2 + margin + 0.5
    y0, y1 = int(max(0, np.floor(cy - half))), int(min(img.shape[0], np.ceil(cy + half + 1)))
    x0, x1 = int(max(0, np.floor(cx - half))), int(min(img.shape[1], np.ceil(cx + half + 1)))
    return resize(img[y0:y1, x0:x1], (size, size), nearest=True)


def _font(size: int = 11):
    """DejaVu Sans from matplotlib's data (always installed with it), else Pillow's default font."""
    try:
        import matplotlib

        return ImageFont.truetype(os.path.join(matplotlib.get_data_path(), "fonts", "ttf", "DejaVuSans.ttf"), size)
    except Exception:  # noqa: BLE001 - any font is better than none
        try:
            return ImageFont.load_default(size=size)
        except TypeError:  # Pillow < 10.1 has no sized default font
            return ImageFont.load_default()


def text_image(text: str, width: int, height: int = 14, color=(0, 0, 0), bg=(255, 255, 255)) -> np.ndarray:
    """A ``[height, width, 3]`` strip with ``text`` centred (clipped if too long)."""
    im = Image.new("RGB", (max(1, width), height), bg)
    draw = ImageDraw.Draw(im)
    font = _font(max(8, height - 4))
    box = draw.textbbox((0, 0), text, font=font)
    tw, th = box[2] - box[0], box[3] - box[1]
    draw.text((max(0, (width - tw) // 2), max(0, (height - th) // 2 - box[1])), text, fill=color, font=font)
    return np.asarray(im)


def label(img, text: str, height: int = 14) -> np.ndarray:
    """``img`` with a text strip above it."""
    img = to_uint8(img)
    return np.concatenate([text_image(text, img.shape[1], height), img], axis=0)


def image_grid(
    rows: Sequence[Sequence],
    row_labels: Sequence[str] | None = None,
    col_labels: Sequence[str] | None = None,
    pad: int = 2,
    label_height: int = 14,
    row_label_width: int = 64,
    bg: int = 255,
) -> np.ndarray:
    """A grid of images (``rows[i][j]``, any sizes: each cell is padded to the largest) with optional labels.

    ``None`` cells are left blank. Returns uint8 ``[H, W, 3]``.
    """
    rows = [list(r) for r in rows]
    if not rows or not any(rows):
        raise ValueError("image_grid needs at least one image")
    ncol = max(len(r) for r in rows)
    cells = [[None if c is None else to_uint8(c) for c in r] + [None] * (ncol - len(r)) for r in rows]
    ch = max(c.shape[0] for r in cells for c in r if c is not None)
    cw = max(c.shape[1] for r in cells for c in r if c is not None)
    if row_labels is not None and len(row_labels) != len(rows):
        raise ValueError(f"{len(row_labels)} row labels for {len(rows)} rows")
    if col_labels is not None and len(col_labels) != ncol:
        raise ValueError(f"{len(col_labels)} column labels for {ncol} columns")
    lw = row_label_width if row_labels is not None else 0
    lh = label_height if col_labels is not None else 0
    h = lh + len(rows) * (ch + pad) + pad
    w = lw + ncol * (cw + pad) + pad
    out = np.full((h, w, 3), bg, dtype=np.uint8)
    if col_labels is not None:
        for j, t in enumerate(col_labels):
            x = lw + pad + j * (cw + pad)
            out[:lh, x : x + cw] = text_image(str(t), cw, lh)
    for i, r in enumerate(cells):
        y = lh + pad + i * (ch + pad)
        if row_labels is not None:
            strip = text_image(str(row_labels[i]), lw, min(label_height, ch))
            yo = y + (ch - strip.shape[0]) // 2
            out[yo : yo + strip.shape[0], :lw] = strip
        for j, c in enumerate(r):
            if c is None:
                continue
            x = lw + pad + j * (cw + pad)
            out[y : y + c.shape[0], x : x + c.shape[1]] = c
    return out


def stack_vertical(images: Sequence, pad: int = 4, bg: int = 255) -> np.ndarray:
    """Stack images (e.g. labelled grids) top to bottom, left aligned."""
    ims = [to_uint8(i) for i in images]
    w = max(i.shape[1] for i in ims)
    parts = []
    for i in ims:
        row = np.full((i.shape[0] + pad, w, 3), bg, dtype=np.uint8)
        row[: i.shape[0], : i.shape[1]] = i
        parts.append(row)
    return np.concatenate(parts, axis=0)


def save_png(path: str | os.PathLike, img) -> str:
    """Write ``img`` as PNG atomically; returns the path."""
    buf = io.BytesIO()
    Image.fromarray(to_uint8(img)).save(buf, format="PNG")
    atomic_write_bytes(path, buf.getvalue())
    return str(path)
