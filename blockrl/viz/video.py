"""Rollout videos (paper Fig. 12): frames ``[T, H, W, 3]`` to MP4 (imageio-ffmpeg) or GIF, written atomically."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from blockrl.utils.io import atomic_write_bytes
from blockrl.viz.images import image_grid, to_uint8

FORMATS = (".mp4", ".gif")


def save_video(path: str | os.PathLike, frames: Sequence | np.ndarray, fps: int = 10) -> str:
    """Write frames (each ``[H, W, 3]`` float in [0, 1] or uint8) to ``path`` (``.mp4`` or ``.gif``).

    MP4 frames are padded to even sizes (H.264 needs them).
    """
    import imageio.v3 as iio

    path = Path(path)
    if path.suffix not in FORMATS:
        raise ValueError(f"video path {path} must end in one of {FORMATS}")
    frames = [to_uint8(f) for f in frames]
    if not frames:
        raise ValueError("save_video needs at least one frame")
    if any(f.shape != frames[0].shape for f in frames):
        raise ValueError("all video frames must have the same size")
    arr = np.stack(frames)
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp) / f"video{path.suffix}"
        if path.suffix == ".mp4":
            h, w = arr.shape[1:3]
            arr = np.pad(arr, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge")
            iio.imwrite(tmp_path, arr, fps=fps, codec="libx264", macro_block_size=1)
        else:
            iio.imwrite(tmp_path, arr, duration=1000.0 / fps, loop=0)
        atomic_write_bytes(path, tmp_path.read_bytes())
    return str(path)


def tile_views(views: Sequence, labels: Sequence[str] | None = None) -> np.ndarray:
    """One frame from several camera views side by side (e.g. front/left/right, then the goal)."""
    return image_grid([list(views)], col_labels=labels)
