"""Pretraining loader (keys, shapes, option semantics, ray/pixel consistency) and the DCI factor table."""
from __future__ import annotations

import numpy as np
import pytest
import torch

import blockrl  # noqa: F401
from blockrl.data.factors import factor_table, is_categorical
from blockrl.data.generate import generate_dataset
from blockrl.data.loader import BATCH_KEYS, MultiViewDataset, make_loader
from blockrl.data.rays import image_rays
from blockrl.data.storage import load_dataset
from blockrl.envs import attributes as A
from blockrl.envs.cameras import project

H = W = 24
V = 5


@pytest.fixture(scope="module")
def clevr(tmp_path_factory):
    root = tmp_path_factory.mktemp("clevr_loader")
    generate_dataset(dict(_target_="blockrl.data.clevr3d.Clevr3DGenerator", num_train=10, num_test=4, height=H,
                          width=W, num_views=V), root, seed=1, progress=False)
    return root


@pytest.fixture(scope="module")
def franka(tmp_path_factory):
    root = tmp_path_factory.mktemp("franka_loader")
    generate_dataset(dict(_target_="blockrl.data.franka3d.Franka3DGenerator", num_train=6, num_test=2, height=32,
                          width=32, num_views=4), root, seed=1, progress=False)
    return root


def _view_of_rays(batch, td):
    """Recover which stored view each target ray came from (its origin is that camera's centre)."""
    cams = td["cam_extrinsics"][batch["scene_index"]][:, :, :3, 3]  # [B,V,3]
    d = (batch["target_origins"][:, :, None, :] - cams[:, None]).norm(dim=-1)  # [B,R,V]
    assert (d.min(-1).values < 1e-5).all()
    return d.argmin(-1)


def test_batch_keys_shapes_dtypes(clevr):
    loader = make_loader(clevr, "train", batch_size=4, num_input_views=2, num_rays=100, seed=0)
    batch = next(iter(loader))
    assert set(batch.keys()) == set(BATCH_KEYS)
    B, R = 4, 100
    expect = {
        "input_pixels": ((B, 2, H, W, 3), torch.float32), "input_extrinsics": ((B, 2, 4, 4), torch.float32),
        "input_intrinsics": ((B, 2, 3, 3), torch.float32), "target_origins": ((B, R, 3), torch.float32),
        "target_dirs": ((B, R, 3), torch.float32), "target_rgb": ((B, R, 3), torch.float32),
        "target_seg": ((B, R), torch.int64), "object_factors": ((B, 3, 4), torch.int64),
        "object_pos": ((B, 3, 3), torch.float32), "scene_index": ((B,), torch.int64),
        "input_views": ((B, 2), torch.int64),
    }
    for k, (shape, dtype) in expect.items():
        assert tuple(batch[k].shape) == shape and batch[k].dtype == dtype, k
    assert batch.batch_size == torch.Size([B])
    assert 0.0 <= batch["input_pixels"].min() and batch["input_pixels"].max() <= 1.0
    assert torch.allclose(batch["target_dirs"].norm(dim=-1), torch.ones(B, R), atol=1e-5)
    assert set(batch["target_seg"].unique().tolist()) <= {0, 2, 3, 4}


def test_inputs_and_targets_match_the_stored_scene(clevr):
    td = load_dataset(clevr, "train")
    ds = MultiViewDataset(clevr, "train", num_input_views=3, num_rays=300)
    batch = ds.__getitems__([7, 2, 5])
    idx = batch["scene_index"]
    assert idx.tolist() == [7, 2, 5]
    rows = torch.arange(3)[:, None]
    views = batch["input_views"]
    assert all(len(set(v)) == 3 for v in views.tolist())  # distinct views per scene
    assert torch.equal(batch["input_pixels"], td["pixels"][idx][rows, views].float() / 255)
    assert torch.equal(batch["input_extrinsics"], td["cam_extrinsics"][idx][rows, views])
    assert torch.equal(batch["object_factors"], td["object_factors"][idx])
    _assert_rays_carry_their_pixels(batch, td, range(0, 300, 7))


def _assert_rays_carry_their_pixels(batch, td, rays):
    """Every target ray passes through the centre of the pixel whose colour and id it carries."""
    idx = batch["scene_index"]
    view = _view_of_rays(batch, td)
    for b in range(len(idx)):
        s = int(idx[b])
        for r in rays:
            v = int(view[b, r])
            point = (batch["target_origins"][b, r] + 0.8 * batch["target_dirs"][b, r]).numpy()
            uv, depth = project(point[None], td["cam_extrinsics"][s, v].numpy(), td["cam_intrinsics"][s, v].numpy())
            u, w = uv[0]
            assert depth[0] > 0 and abs(u - np.floor(u) - 0.5) < 1e-3 and abs(w - np.floor(w) - 0.5) < 1e-3
            i, j = int(w), int(u)
            assert torch.equal(batch["target_rgb"][b, r], td["pixels"][s, v, i, j].float() / 255)
            assert int(batch["target_seg"][b, r]) == int(td["segmentation"][s, v, i, j])


def test_target_view_options(clevr):
    td = load_dataset(clevr, "train")
    ds = MultiViewDataset(clevr, "train", num_input_views=2, targets_include_inputs=False, num_rays=400)
    batch = ds.__getitems__(list(range(6)))
    view = _view_of_rays(batch, td)
    for b in range(6):
        assert not set(view[b].tolist()) & set(batch["input_views"][b].tolist())
        assert len(set(view[b].tolist())) == V - 2  # all remaining views are used
    ds = MultiViewDataset(clevr, "train", input_views=[0, 1], target_views=[3], num_rays=50)
    batch = ds.__getitems__([0, 1])
    assert (batch["input_views"] == torch.tensor([0, 1])).all()
    assert (_view_of_rays(batch, td) == 3).all()
    ds = MultiViewDataset(clevr, "train", num_input_views=2, targets_include_inputs=True, num_rays=2000)
    batch = ds.__getitems__([0])
    assert set(batch["input_views"][0].tolist()) <= set(_view_of_rays(batch, td)[0].tolist())


def test_random_input_view_counts_and_single_view(clevr):
    ds = MultiViewDataset(clevr, "train", num_input_views=(1, 3), num_rays=8)
    counts = {ds.__getitems__([0, 1])["input_pixels"].shape[1] for _ in range(40)}
    assert counts == {1, 2, 3}
    single = MultiViewDataset(clevr, "train", num_input_views=1, num_rays=8).__getitems__([0, 1, 2])
    assert single["input_pixels"].shape[1] == 1
    ds1 = MultiViewDataset(clevr, "train", num_input_views=1, num_rays=8)
    assert len({int(ds1.__getitems__([0])["input_views"][0, 0]) for _ in range(30)}) > 1  # a random view each time
    allv = MultiViewDataset(clevr, "train", num_input_views="all", num_rays=8).__getitems__([0])
    assert sorted(allv["input_views"][0].tolist()) == list(range(V))


def test_full_view_mode(clevr):
    td = load_dataset(clevr, "test")
    ds = MultiViewDataset(clevr, "test", input_views=[0, 2], targets_include_inputs=False, full_view=True)
    batch = ds.__getitems__([1, 3])
    T = V - 2
    assert batch["target_views"].tolist() == [[1, 3, 4]] * 2
    assert batch["target_rgb"].shape == (2, T * H * W, 3) and batch["target_seg"].shape == (2, T * H * W)
    idx = batch["scene_index"]
    rows = torch.arange(2)[:, None]
    imgs = batch["target_rgb"].view(2, T, H, W, 3)
    assert torch.equal(imgs, td["pixels"][idx][rows, batch["target_views"]].float() / 255)
    assert torch.equal(batch["target_seg"].view(2, T, H, W), td["segmentation"][idx][rows, batch["target_views"]].long())
    o, d = image_rays(td["cam_extrinsics"][idx][rows, batch["target_views"]],
                      td["cam_intrinsics"][idx][rows, batch["target_views"]], H, W)
    assert torch.allclose(batch["target_dirs"], d.reshape(2, -1, 3)) and torch.allclose(batch["target_origins"], o.reshape(2, -1, 3))
    # random inputs with excluded targets give different target counts only if the list varies: still constant here
    ds = MultiViewDataset(clevr, "test", num_input_views=2, targets_include_inputs=False, full_view=True)
    assert ds.__getitems__([0, 1])["target_views"].shape == (2, T)
    ds = MultiViewDataset(clevr, "test", num_input_views=2, target_views=[0, 1], targets_include_inputs=False,
                          full_view=True, fixed_seed=0)
    with pytest.raises(ValueError, match="same number of target views"):
        for i in range(10):
            ds.__getitems__([0, 1, 2, 3])
            ds.fixed_seed = i + 1


def test_object_ray_fraction_draws_object_pixels_of_target_views(franka):
    td = load_dataset(franka, "train")
    kw = dict(num_input_views=2, targets_include_inputs=False, num_rays=400, fixed_seed=3)
    plain = MultiViewDataset(franka, "train", **kw).__getitems__([0, 1, 2])
    same = MultiViewDataset(franka, "train", object_ray_fraction=0.0, **kw).__getitems__([0, 1, 2])
    assert all(torch.equal(plain[k], same[k]) for k in plain.keys())  # 0 leaves the sampling untouched
    batch = MultiViewDataset(franka, "train", object_ray_fraction=0.25, **kw).__getitems__([0, 1, 2])
    assert torch.equal(batch["input_views"], plain["input_views"])
    seg = batch["target_seg"]
    assert (seg[:, :100] >= 2).all()  # the first quarter lands on objects
    assert (plain["target_seg"] >= 2).float().mean() < 0.2  # uniform rays rarely do
    view = _view_of_rays(batch, td)
    assert not (view[:, :, None] == batch["input_views"][:, None, :]).any()  # never an input view
    _assert_rays_carry_their_pixels(batch, td, range(0, 400, 9))
    with pytest.raises(ValueError, match="object_ray_fraction"):
        MultiViewDataset(franka, "train", object_ray_fraction=1.5)


def test_fixed_seed_is_deterministic(clevr):
    a = MultiViewDataset(clevr, "train", num_input_views=(1, 3), num_rays=64, fixed_seed=5)
    b = MultiViewDataset(clevr, "train", num_input_views=(1, 3), num_rays=64, fixed_seed=5)
    x, y = a.__getitems__([3, 4]), b.__getitems__([3, 4])
    assert all(torch.equal(x[k], y[k]) for k in x.keys())
    c = MultiViewDataset(clevr, "train", num_input_views=(1, 3), num_rays=64)
    assert not torch.equal(c.__getitems__([3, 4])["target_dirs"], c.__getitems__([3, 4])["target_dirs"])


def test_loader_epochs_shuffling_and_workers(clevr):
    loader = make_loader(clevr, "train", batch_size=4, shuffle=True, num_rays=16, seed=3)
    seen = torch.cat([b["scene_index"] for b in loader])
    assert len(seen) == 8 and len(set(seen.tolist())) == 8  # drop_last with 10 scenes
    again = torch.cat([b["scene_index"] for b in make_loader(clevr, "train", batch_size=4, num_rays=16, seed=3)])
    assert torch.equal(seen, again)
    ordered = make_loader(clevr, "test", batch_size=3, shuffle=False, num_rays=16)
    assert torch.cat([b["scene_index"] for b in ordered]).tolist() == [0, 1, 2, 3]
    with_workers = make_loader(clevr, "test", batch_size=2, shuffle=False, num_rays=16, num_workers=1)
    batches = list(with_workers)
    assert [b["scene_index"].tolist() for b in batches] == [[0, 1], [2, 3]]
    assert batches[0]["target_rgb"].shape == (2, 16, 3)


def test_loader_option_errors(clevr, franka):
    with pytest.raises(ValueError, match=r"must lie in 1\.\.5"):
        MultiViewDataset(clevr, num_input_views=6)
    with pytest.raises(ValueError, match="no view left for targets"):
        MultiViewDataset(clevr, num_input_views="all", targets_include_inputs=False)
    with pytest.raises(ValueError, match="distinct view indices"):
        MultiViewDataset(clevr, input_views=[0, 9])
    with pytest.raises(ValueError, match=r"camera_set.*allowed values"):
        MultiViewDataset(clevr, camera_set="top")
    with pytest.raises(ValueError, match="fixed_pixels"):
        MultiViewDataset(clevr, camera_set="fixed")
    with pytest.raises(IndexError, match="scene indices"):
        MultiViewDataset(clevr).__getitems__([0, 99])
    with pytest.raises(ValueError, match="num_rays"):
        MultiViewDataset(clevr, num_rays=0)


def test_franka_fixed_views_and_agent_rays(franka):
    ds = MultiViewDataset(franka, "train", camera_set="fixed", input_views=[0], target_views=[1, 2], num_rays=512)
    batch = ds.__getitems__([0, 1, 2])
    td = load_dataset(franka, "train")
    assert torch.equal(batch["input_pixels"][:, 0], td["fixed_pixels"][:3, 0].float() / 255)
    assert batch["input_pixels"].shape == (3, 1, 32, 32, 3)
    seg = MultiViewDataset(franka, "train", num_input_views=2, num_rays=4096).__getitems__([0, 1])["target_seg"]
    assert {0, 1} <= set(seg.unique().tolist())  # background and agent rays


# --- factor table -------------------------------------------------------------------------------------------
def test_factor_table_alignment(clevr, franka):
    for root, names in ((clevr, A.CLEVR_FACTOR_NAMES), (franka, A.FACTOR_NAMES)):
        td = load_dataset(root, "train")
        values, got = factor_table(td)
        assert got == names + ("x", "y")
        S, K = td["object_factors"].shape[:2]
        assert values.shape == (S, K, len(names) + 2) and values.dtype == torch.float32
        assert torch.equal(values[..., :len(names)].long(), td["object_factors"])
        assert torch.equal(values[..., -2:], td["object_pos"][..., :2])
        assert [is_categorical(n) for n in got] == [True] * len(names) + [False, False]
    # the row of object k describes the object whose segmentation id is 2 + k: its pixels have its color
    pal = torch.tensor([A.COLORS[c] for c in A.TRAIN_COLORS])
    for root, min_acc in ((clevr, 0.8), (franka, 0.5)):  # chance: about 0.11
        td = load_dataset(root, "train")
        values, names = factor_table(td)
        color = values[..., names.index("color")].long()
        ok = tot = 0
        for s in range(td.batch_size[0]):
            px = td["pixels"][s].reshape(-1, 3).float() / 255
            seg = td["segmentation"][s].reshape(-1)
            for k in range(values.shape[1]):
                mask = seg == 2 + k
                if mask.sum() < 3:
                    continue
                median = px[mask].median(0).values
                ok += int((pal - median).norm(dim=1).argmin() == color[s, k])
                tot += 1
        assert tot > 10 and ok / tot >= min_acc, (root, ok, tot)
    batch = MultiViewDataset(clevr, num_rays=4).__getitems__([2, 0])
    v, _ = factor_table(batch)
    assert torch.equal(v, factor_table(load_dataset(clevr))[0][[2, 0]])
    with pytest.raises(KeyError, match="object_pos"):
        factor_table(batch.exclude("object_pos"))
