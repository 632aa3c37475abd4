"""A PNG grid of sample scenes: every view, its segmentation, and each object's factors as text."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from blockrl.data.factors import factor_names_for
from blockrl.viz.images import save_figure
from blockrl.envs import attributes as A

# segmentation id -> color: background dark grey, agent white, objects from a qualitative palette
_SEG_COLORS = np.array(
    [[40, 40, 40], [235, 235, 235], [228, 26, 28], [55, 126, 184], [77, 175, 74], [152, 78, 163],
     [255, 127, 0], [255, 255, 51], [166, 86, 40], [247, 129, 191]], dtype=np.uint8)


def colorize_segmentation(seg: np.ndarray) -> np.ndarray:
    """``[...,H,W]`` ids -> ``[...,H,W,3]`` uint8 RGB."""
    seg = np.asarray(seg).astype(np.int64)
    return _SEG_COLORS[np.clip(seg, 0, len(_SEG_COLORS) - 1)]


def describe_objects(factors: np.ndarray, pos: np.ndarray) -> list[str]:
    """One line per object: ``id 2: large red cube (glossy) @ (0.12, -0.05)``."""
    names = factor_names_for(factors.shape[-1])
    lines = []
    for k, (f, p) in enumerate(zip(factors, pos)):
        d = dict(zip(names, f.tolist()))
        text = f"id {k + 2}: {A.SIZES[d['size']]} {A.COLOR_NAMES[d['color']]} {A.SHAPES[d['shape']]}"
        if "material" in d:
            text += f" ({A.MATERIALS[d['material']]})"
        lines.append(text + f" @ ({p[0]:+.2f}, {p[1]:+.2f})")
    return lines


def save_preview(td, path, num_scenes: int = 4, title: str = "") -> Path:
    """Write ``num_scenes`` scenes of a dataset TensorDict as a PNG grid (two rows per scene: RGB, segmentation).

    Fixed views (franka3d ``fixed_pixels``) are appended after the random views, separated by a blank column.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = min(int(num_scenes), td.batch_size[0])
    if n < 1:
        raise ValueError("save_preview needs a dataset with at least one scene")
    has_fixed = "fixed_pixels" in td.keys()
    V = td["pixels"].shape[1] + (td["fixed_pixels"].shape[1] if has_fixed else 0)
    fig, axes = plt.subplots(2 * n, V + 1, figsize=(1.4 * (V + 1) + 2.6, 2.9 * n), squeeze=False,
                             gridspec_kw={"width_ratios": [1] * V + [2.4]})
    for s in range(n):
        rgb = np.asarray(td["pixels"][s])
        seg = np.asarray(td["segmentation"][s])
        labels = [f"view {v}" for v in range(rgb.shape[0])]
        if has_fixed:
            rgb = np.concatenate([rgb, np.asarray(td["fixed_pixels"][s])])
            seg = np.concatenate([seg, np.asarray(td["fixed_segmentation"][s])])
            labels += [f"fixed {v}" for v in range(td["fixed_pixels"].shape[1])]
        for v in range(V):
            axes[2 * s, v].imshow(rgb[v], interpolation="nearest")
            axes[2 * s + 1, v].imshow(colorize_segmentation(seg[v]), interpolation="nearest")
            axes[2 * s, v].set_title(labels[v], fontsize=7)
        lines = [f"scene {s}"] + describe_objects(np.asarray(td["object_factors"][s]), np.asarray(td["object_pos"][s]))
        if "ee_pos" in td.keys():
            e = np.asarray(td["ee_pos"][s])
            lines.append(f"ee ({e[0]:+.2f}, {e[1]:+.2f}, {e[2]:+.2f})")
        axes[2 * s, V].text(0.0, 1.0, "\n".join(lines), va="top", ha="left", fontsize=7, family="monospace",
                            transform=axes[2 * s, V].transAxes)
        axes[2 * s + 1, V].text(0.0, 1.0, "segmentation: 0 bg (grey), 1 agent (white),\n2+i object i (colors)",
                                va="top", ha="left", fontsize=6, transform=axes[2 * s + 1, V].transAxes)
    for ax in axes.ravel():
        ax.set_axis_off()
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    path = Path(path)
    save_figure(fig, path, dpi=110)
    return path


def main(argv=None) -> None:
    """``python -m blockrl.data.preview DIR [--part test] [--scenes 4] [--out DIR/preview.png]``."""
    import argparse

    from blockrl.data.storage import load_dataset, read_manifest

    ap = argparse.ArgumentParser(description="PNG grid of sample scenes of a blockrl dataset")
    ap.add_argument("root")
    ap.add_argument("--part", default="train")
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    td = load_dataset(args.root, args.part, allow_partial=True)
    manifest = read_manifest(args.root)
    name = manifest.get("dataset", "")
    if "segmentation" in td.keys():
        from blockrl.data.stats import format_shares, pixel_shares

        shares = manifest.get("pixel_shares", {}).get(args.part) or pixel_shares(td["segmentation"])
        print(f"{name} {args.part}: {format_shares(shares)}")
    out = args.out or str(Path(args.root) / f"preview_{args.part}.png")
    print(save_preview(td, out, args.scenes, title=f"{name} {args.part}"))


if __name__ == "__main__":
    main()
