"""Tests of blockrl.viz: image grids, labels, segmentation colours, crops, curves and analysis figures."""
import csv
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from blockrl.viz import analysis, curves, images


def test_to_uint8_and_errors():
    x = np.array([[[0.0, 0.5, 1.2]]])
    assert images.to_uint8(x).tolist() == [[[0, 128, 255]]]
    assert images.to_uint8(torch.zeros(2, 3)).shape == (2, 3, 3)
    with pytest.raises(ValueError, match=r"\[H, W, 3\]"):
        images.to_uint8(np.zeros((2, 3, 4)))


def test_colorize_segmentation_distinct():
    ids = np.arange(20).reshape(4, 5)
    rgb = images.colorize_segmentation(ids)
    assert rgb.shape == (4, 5, 3) and rgb.dtype == np.uint8
    assert tuple(rgb[0, 0]) == (255, 255, 255)  # background white
    assert len({tuple(c) for c in rgb.reshape(-1, 3)[:16]}) == 16
    with pytest.raises(ValueError):
        images.colorize_segmentation(np.full((2, 2), -1))


def test_grid_layout_and_labels():
    a = np.zeros((8, 10, 3), np.uint8)
    b = np.full((6, 6, 3), 200, np.uint8)
    g = images.image_grid([[a, b], [b]], pad=2)
    assert g.shape == (2 + 2 * (8 + 2), 2 + 2 * (10 + 2), 3)
    assert (g[2:10, 2:12] == 0).all()  # first cell placed top-left after the pad
    lab = images.image_grid([[a, b]], row_labels=["r"], col_labels=["x", "y"], label_height=12, row_label_width=30)
    assert lab.shape[0] == 12 + 8 + 4 and lab.shape[1] == 30 + 2 * 12 + 2
    assert (lab[:12] != 255).any()  # some text was drawn
    with pytest.raises(ValueError, match="column labels"):
        images.image_grid([[a]], col_labels=["x", "y"])


def test_composite_crop_and_png(tmp_path):
    rgb = np.zeros((10, 10, 3))
    w = np.zeros((10, 10))
    w[2:4, 6:9] = 1.0
    c = images.composite(rgb, w)
    assert (c[2, 6] == 0).all() and (c[0, 0] == 255).all()
    crop = images.crop_to_mask(c, w > 0.5, size=16, margin=0)
    assert crop.shape == (16, 16, 3) and (crop[8, 8] < 30).all()
    with pytest.raises(ValueError, match="mask"):
        images.crop_to_mask(c, np.ones((3, 3), bool))
    path = images.save_png(tmp_path / "x.png", c)
    assert np.array_equal(np.asarray(Image.open(path)), c)


def _write_csv(path, rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def test_curves_from_csv(tmp_path):
    for s in range(2):
        _write_csv(tmp_path / f"s{s}.csv", [{"step": i, "loss": 1.0 / (i + 1) + s, "psnr": "" if i % 2 else i} for i in range(10)])
    cols = curves.read_csv(tmp_path / "s0.csv")
    assert np.isnan(cols["psnr"][1]) and cols["loss"][0] == 1.0
    out = curves.plot_curves({"a": [tmp_path / "s0.csv", tmp_path / "s1.csv"], "b": tmp_path / "s0.csv"},
                             tmp_path / "c.png", y=["loss", "psnr"], window=2)
    assert Image.open(out).size[0] > 100
    g, m, s = curves.mean_std_curve([(np.array([0.0, 2.0]), np.array([0.0, 2.0])), (np.array([1.0, 2.0]), np.array([3.0, 3.0]))])
    assert g.tolist() == [0.0, 1.0, 2.0] and m.tolist() == [0.0, 2.0, 2.5] and s[0] == 0.0
    assert curves.smooth(np.array([1.0, 3.0, 5.0]), 2).tolist() == [1.0, 2.0, 4.0]
    with pytest.raises(KeyError, match="no log has a column"):
        curves.plot_curves(tmp_path / "s0.csv", tmp_path / "d.png", y=["nope"])
    with pytest.raises(KeyError, match="x column"):
        curves.plot_curves(tmp_path / "s0.csv", tmp_path / "d.png", y=["loss"], x="frames")
    # a column only some logs have (eval metrics not logged yet) is skipped, not an error
    assert Path(curves.plot_curves(tmp_path / "s0.csv", tmp_path / "e.png", y=["loss", "later"])).is_file()
    with pytest.raises(FileNotFoundError):
        curves.read_csv(tmp_path / "missing.csv")


def test_analysis_figures(tmp_path):
    rng = np.random.default_rng(0)
    views = [rng.random((16, 16, 3)) for _ in range(2)]
    seg = [rng.integers(0, 4, (16, 16)) for _ in range(2)]
    fig = analysis.novel_view_figure(views[:1], views, views, seg, seg, psnrs=[20.0, 21.0], title="scene 0")
    assert fig.ndim == 3 and fig.shape[1] >= 2 * 96
    w = rng.random((16, 16, 3))
    w /= w.sum(-1, keepdims=True)
    dec = analysis.decomposition_figure(views, [w, w], ["bg", "agent", "obj"], targets=views)
    assert dec.shape[1] > 5 * 96
    with pytest.raises(ValueError, match="slot names"):
        analysis.decomposition_figure(views, [w, w], ["bg"])
    sw = analysis.swap_figure([views, views], ["view 0", "view 1"], ["original", "swap"])
    assert sw.shape[0] > 2 * 96
    km = analysis.kmeans_figure([[views[0]] * 3, [views[1]]], ["c0", "c1"], title="block 0")
    assert km.shape[0] > 32
    out = analysis.importance_heatmap(rng.random((3, 4)), ["shape", "x", "y"], [f"b{i}" for i in range(4)], tmp_path / "imp.png")
    assert Image.open(out).size[0] > 100
    with pytest.raises(ValueError, match="does not match"):
        analysis.importance_heatmap(rng.random((3, 4)), ["a"], ["b"], tmp_path / "bad.png")


def test_save_video_mp4_and_gif(tmp_path):
    import imageio.v3 as iio

    from blockrl.viz.video import save_video, tile_views

    frames = [np.full((15, 20, 3), i * 20, np.uint8) for i in range(6)]
    gif = save_video(tmp_path / "r.gif", frames, fps=5)
    assert iio.imread(gif).shape[0] == 6
    mp4 = save_video(tmp_path / "r.mp4", [f / 255.0 for f in frames], fps=5)
    assert Path(mp4).stat().st_size > 0
    assert iio.imread(mp4).shape[1:3] == (16, 20)  # padded to even height
    with pytest.raises(ValueError, match="must end in"):
        save_video(tmp_path / "r.avi", frames)
    with pytest.raises(ValueError, match="same size"):
        save_video(tmp_path / "r.gif", [frames[0], np.zeros((3, 3, 3), np.uint8)])
    assert tile_views(frames[:3], ["front", "left", "right"]).shape[1] > 3 * 20
