"""Dataset generation and storage: determinism, resume, config refusal, manifest validation, the entry point."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import blockrl  # noqa: F401  (sets MUJOCO_GL before mujoco)
from blockrl.data import clevr3d as clevr_mod
from blockrl.data.generate import full_config, generate_dataset
from blockrl.data.sampling import sample_positions, scene_rng
from blockrl.data.storage import GENERATOR_VERSION, DatasetError, load_dataset, read_manifest
from blockrl.envs import attributes as A

CLEVR = dict(_target_="blockrl.data.clevr3d.Clevr3DGenerator", num_train=7, num_test=3, height=16, width=16,
             num_views=3)
FRANKA = dict(_target_="blockrl.data.franka3d.Franka3DGenerator", num_train=6, num_test=2, height=32, width=32,
              num_views=4)


def _arrays(root, part):
    td = load_dataset(root, part)
    return {k: td.get(k).clone() for k in td.keys()}


def _assert_identical(a, b):
    for part in ("train", "test"):
        x, y = _arrays(a, part), _arrays(b, part)
        assert sorted(x) == sorted(y)
        for k in x:
            assert x[k].dtype == y[k].dtype and x[k].shape == y[k].shape
            assert torch.equal(x[k], y[k]), f"{part}/{k} differs"


@pytest.fixture(scope="module")
def clevr_ref(tmp_path_factory):
    root = tmp_path_factory.mktemp("clevr_ref")
    generate_dataset(CLEVR, root, seed=3, workers=1, chunk_size=4, progress=False)
    return root


@pytest.fixture(scope="module")
def franka_ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("franka")
    generate_dataset(FRANKA, root, seed=0, workers=1, chunk_size=4, progress=False)
    return root


# --- per-scene randomness -----------------------------------------------------------------------------------
def test_scene_rng_depends_only_on_seed_part_index():
    a = scene_rng(0, "train", 5).random(4)
    assert np.array_equal(a, scene_rng(0, "train", 5).random(4))
    assert not np.array_equal(a, scene_rng(0, "train", 6).random(4))
    assert not np.array_equal(a, scene_rng(0, "test", 5).random(4))
    assert not np.array_equal(a, scene_rng(1, "train", 5).random(4))
    with pytest.raises(ValueError, match="allowed values"):
        scene_rng(0, "val", 0)


def test_sample_positions_do_not_overlap():
    rng = np.random.default_rng(0)
    radii = [0.05, 0.08, 0.03]
    for _ in range(50):
        p = sample_positions(rng, radii, (-0.3, -0.3), (0.3, 0.3), gap=0.01)
        assert np.all(np.abs(p) <= 0.3)
        for i in range(3):
            for j in range(i):
                assert np.linalg.norm(p[i] - p[j]) >= radii[i] + radii[j] + 0.01 - 1e-12
    with pytest.raises(RuntimeError, match="without overlap"):
        sample_positions(rng, [0.5, 0.5], (-0.1, -0.1), (0.1, 0.1), max_tries=20)


# --- generation ---------------------------------------------------------------------------------------------
def test_clevr_dataset_content(clevr_ref):
    td = load_dataset(clevr_ref, "train", verify=True)
    assert td.batch_size == torch.Size([7])
    assert td["pixels"].shape == (7, 3, 16, 16, 3) and td["pixels"].dtype == torch.uint8
    assert td["segmentation"].shape == (7, 3, 16, 16) and td["segmentation"].dtype == torch.uint8
    assert td["object_factors"].shape == (7, 3, 4) and td["object_factors"].dtype == torch.int64
    assert "ee_pos" not in td.keys()
    seg_ids = set(torch.unique(td["segmentation"]).tolist())
    assert seg_ids <= {0, 2, 3, 4} and 0 in seg_ids and len(seg_ids) > 2  # no agent id in clevr3d
    f = td["object_factors"]
    assert set(f[..., 0].unique().tolist()) <= {A.SHAPES.index(s) for s in A.CLEVR_SHAPES}
    assert f[..., 2].max() < len(A.TRAIN_COLORS) and set(f[..., 3].unique().tolist()) <= {0, 1}
    # objects rest on the floor: z is the half extent of their size
    half = torch.tensor([clevr_mod.CLEVR_HALF_EXTENT[s] for s in A.SIZES])
    assert torch.allclose(td["object_pos"][..., 2], half[f[..., 1]], atol=1e-6)
    manifest = read_manifest(clevr_ref)
    assert manifest["status"] == "complete" and manifest["generator_version"] == GENERATOR_VERSION
    assert manifest["counts"] == {"train": 7, "test": 3}
    assert manifest["vocabulary"]["factor_names"] == list(A.CLEVR_FACTOR_NAMES)
    assert manifest["chunk_size"] == 4 and manifest["checksum_algorithm"] == "crc32"
    assert set(manifest["chunk_checksums"]["train"]) == set(td.keys())
    assert [len(v) for v in manifest["chunk_checksums"]["train"].values()] == [2] * len(td.keys())  # 7 scenes / 4
    assert manifest["config"]["dataset"]["radius"] == [0.9, 1.1]  # defaults are recorded too


def test_deterministic_across_worker_counts_and_chunks(clevr_ref, tmp_path):
    generate_dataset(CLEVR, tmp_path / "w2", seed=3, workers=2, chunk_size=3, progress=False)
    _assert_identical(clevr_ref, tmp_path / "w2")
    generate_dataset(CLEVR, tmp_path / "w2c4", seed=3, workers=2, chunk_size=4, progress=False)
    assert read_manifest(clevr_ref)["chunk_checksums"] == read_manifest(tmp_path / "w2c4")["chunk_checksums"]
    generate_dataset(CLEVR, tmp_path / "s4", seed=4, workers=1, progress=False)
    assert not torch.equal(load_dataset(clevr_ref)["pixels"], load_dataset(tmp_path / "s4")["pixels"])


def test_resume_after_time_slices(clevr_ref, tmp_path):
    root = tmp_path / "sliced"
    m = generate_dataset(CLEVR, root, seed=3, chunk_size=2, max_scenes=5, progress=False)
    assert not m["complete"] and m["committed"] == {"train": 5, "test": 0}
    with pytest.raises(DatasetError, match=r"partial dataset.*5/7"):
        load_dataset(root, "train")
    part = load_dataset(root, "train", allow_partial=True)
    assert part.batch_size == torch.Size([5])
    assert torch.equal(part["pixels"], load_dataset(clevr_ref)["pixels"][:5])
    m = generate_dataset(CLEVR, root, seed=3, chunk_size=3, progress=False)
    assert m["complete"] and m["resumed"] and m["generated_this_run"] == 5
    _assert_identical(clevr_ref, root)
    again = generate_dataset(CLEVR, root, seed=3, progress=False)  # complete: nothing to do
    assert again["generated_this_run"] == 0


def test_resume_after_crash_never_exposes_partial_scenes(clevr_ref, tmp_path, monkeypatch):
    root = tmp_path / "crash"
    original = clevr_mod.Clevr3DGenerator.sample
    calls = {"n": 0}

    def flaky(self, rng):
        calls["n"] += 1
        if calls["n"] == 6:
            raise KeyboardInterrupt("simulated interruption")
        return original(self, rng)

    monkeypatch.setattr(clevr_mod.Clevr3DGenerator, "sample", flaky)
    with pytest.raises(KeyboardInterrupt):
        generate_dataset(CLEVR, root, seed=3, chunk_size=2, progress=False)
    progress = json.loads((root / "progress.json").read_text())
    assert (progress["train"], progress["test"]) == (4, 0)  # the chunk in flight (scenes 4, 5) is not committed
    assert [c is not None for c in progress["chunk_checksums"]["train"]["pixels"]] == [True, True, False, False]
    assert load_dataset(root, "train", allow_partial=True).batch_size == torch.Size([4])
    monkeypatch.setattr(clevr_mod.Clevr3DGenerator, "sample", original)
    generate_dataset(CLEVR, root, seed=3, chunk_size=2, progress=False)
    _assert_identical(clevr_ref, root)


def test_refuses_another_config_unless_overwrite(clevr_ref, tmp_path):
    root = tmp_path / "ds"
    generate_dataset(CLEVR, root, seed=3, progress=False)
    other = dict(CLEVR, num_views=2)
    with pytest.raises(DatasetError, match=r"another config.*num_views: 3 -> 2.*overwrite=true"):
        generate_dataset(other, root, seed=3, progress=False)
    with pytest.raises(DatasetError, match="seed"):
        generate_dataset(CLEVR, root, seed=9, progress=False)
    assert load_dataset(root)["pixels"].shape[1] == 3  # nothing was lost
    generate_dataset(other, root, seed=3, overwrite=True, progress=False)
    assert load_dataset(root)["pixels"].shape[1] == 2


def test_bad_dataset_configs_name_the_problem(tmp_path):
    with pytest.raises(ValueError, match=r"unknown dataset config keys \['colour'\].*allowed keys"):
        full_config(dict(CLEVR, colour="red"))
    with pytest.raises(ValueError, match="_target_"):
        generate_dataset({"num_train": 3}, tmp_path / "x", progress=False)
    with pytest.raises(ValueError, match="robot_pose"):
        generate_dataset(dict(FRANKA, robot_pose="dance"), tmp_path / "y", progress=False)
    with pytest.raises(ValueError, match="unknown color"):
        generate_dataset(dict(CLEVR, colors=["red", "mauve"]), tmp_path / "z", progress=False)


# --- manifest validation ---------------------------------------------------------------------------------------
def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def _edit_manifest(root: Path, fn) -> None:
    m = json.loads((root / "manifest.json").read_text())
    fn(m)
    (root / "manifest.json").write_text(json.dumps(m))


def test_manifest_validation_errors(clevr_ref, tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no manifest.json"):
        load_dataset(tmp_path / "empty")
    with pytest.raises(DatasetError, match=r"unknown part 'val'.*\['train', 'test'\]"):
        load_dataset(clevr_ref, "val")

    r = _copy(clevr_ref, tmp_path / "version")
    _edit_manifest(r, lambda m: m.update(generator_version=GENERATOR_VERSION + 1))
    with pytest.raises(DatasetError, match="generator version"):
        load_dataset(r)

    r = _copy(clevr_ref, tmp_path / "shape")
    _edit_manifest(r, lambda m: m["keys"]["pixels"].update(shape=[3, 32, 32, 3]))
    with pytest.raises(DatasetError, match=r"pixels\.memmap has 6,912 bytes.*\[3, 32, 32, 3\].*need 27,648"):
        load_dataset(r, "test")

    r = _copy(clevr_ref, tmp_path / "dtype")
    _edit_manifest(r, lambda m: m["keys"]["segmentation"].update(dtype="int64"))
    with pytest.raises(DatasetError, match=r"segmentation\.memmap has 5,376 bytes.* 8-byte items need 43,008 "
                                           r"\(truncated\)"):
        load_dataset(r)

    r = _copy(clevr_ref, tmp_path / "missing_key")
    _edit_manifest(r, lambda m: m["keys"].pop("object_pos"))
    with pytest.raises(DatasetError, match=r"lacks keys \['object_pos'\]"):
        load_dataset(r)

    r = _copy(clevr_ref, tmp_path / "count")
    _edit_manifest(r, lambda m: m["counts"].update(train=9))
    with pytest.raises(DatasetError, match="7/9|9"):
        load_dataset(r)

    r = _copy(clevr_ref, tmp_path / "corrupt")
    with open(r / "train" / "pixels.memmap", "r+b") as f:
        f.seek(100)
        b = f.read(1)
        f.seek(100)
        f.write(bytes([(b[0] + 1) % 256]))
    load_dataset(r, verify=False)  # the structure is fine...
    with pytest.raises(DatasetError, match=r"pixels\.memmap: scenes 0-3 \(chunk 0\) fails its crc32 checksum"):
        load_dataset(r)  # ...but the bytes changed

    r = _copy(clevr_ref, tmp_path / "no_part")
    import shutil

    shutil.rmtree(r / "test")
    with pytest.raises(DatasetError, match="test/"):
        load_dataset(r, "test")


# --- franka3d -------------------------------------------------------------------------------------------------
def test_franka_dataset_content(franka_ds):
    from blockrl.envs.cameras import project

    td = load_dataset(franka_ds, "train", verify=True)
    assert td["ee_pos"].shape == (6, 3) and td["object_factors"].shape == (6, 3, 3)
    for k in ("fixed_pixels", "fixed_segmentation", "fixed_cam_extrinsics", "fixed_cam_intrinsics"):
        assert td[k].shape[1] == 3
    seg = td["segmentation"]
    # the robot is in view in (nearly) every random view, and the objects are there too
    robot_frac = (seg == 1).flatten(2).any(-1).float().mean()
    assert robot_frac > 0.8
    assert set(torch.unique(seg).tolist()) == {0, 1, 2, 3, 4}
    f = td["object_factors"]
    assert set(f[..., 0].unique().tolist()) <= {A.SHAPES.index(s) for s in A.ENV_SHAPES}
    pairs = {(A.SHAPES[s], A.COLOR_NAMES[c]) for s, c in f[..., [0, 2]].reshape(-1, 2).tolist()}
    assert not pairs & set(A.DEFAULT_HELDOUT_PAIRS)  # split=train keeps the CG pairs out
    pos = td["object_pos"]
    assert (pos[..., 0].abs() <= 0.2 + 1e-6).all() and (pos[..., 1].abs() <= 0.25 + 1e-6).all()
    half = torch.tensor([A.SIZE_HALF_EXTENT[s] for s in A.SIZES])
    assert torch.allclose(pos[..., 2], half[f[..., 1]], atol=1e-4)  # resting on the table top (z = 0)
    ee = td["ee_pos"]
    assert (ee[:, 2] > 0.005).all() and ee[:, 2].max() < 0.5
    assert ee[:, :2].std(0).min() > 0.03  # the arm moves around the workspace
    # the end effector projects onto robot pixels in most views where it is inside the image
    hits = tot = 0
    for s in range(6):
        for v in range(4):
            uv, depth = project(ee[s:s + 1].numpy(), td["cam_extrinsics"][s, v].numpy(), td["cam_intrinsics"][s, v].numpy())
            u, w = int(uv[0, 0]), int(uv[0, 1])
            if depth[0] > 0 and 0 <= u < 32 and 0 <= w < 32:
                tot += 1
                hits += int((seg[s, v, max(0, w - 1):w + 2, max(0, u - 1):u + 2] == 1).any())
    assert tot > 10 and hits / tot > 0.7


def test_franka_without_fixed_views_and_joint_poses(tmp_path):
    cfg = dict(FRANKA, num_train=2, num_test=1, fixed_views=[], robot_pose="joints", height=16, width=16)
    generate_dataset(cfg, tmp_path / "f", progress=False)
    td = load_dataset(tmp_path / "f")
    assert "fixed_pixels" not in td.keys() and (td["segmentation"] == 1).any()


# --- the entry point -----------------------------------------------------------------------------------------
def test_blockrl_generate_entry_point(tmp_path):
    from hydra import compose, initialize_config_dir

    from blockrl.cli.generate import run

    conf = Path(blockrl.__file__).parent / "conf"
    with initialize_config_dir(config_dir=str(conf), version_base="1.3"):
        for name in ("franka3d", "clevr3d"):
            cfg = compose("generate", overrides=[
                f"dataset={name}", "scale=tiny", f"out={tmp_path / name}", "dataset.num_train=3",
                "dataset.num_test=1", "dataset.height=16", "dataset.width=16", "preview_scenes=2"])
            assert cfg.dataset.num_views == 6
            m = run(cfg)
            assert m["complete"] and m["counts"] == {"train": 3, "test": 1} and m["scale"] == "tiny"
            saved = json.loads((tmp_path / name / "metrics.json").read_text())
            assert saved["bytes_per_scene"] > 0 and saved["dataset"] == name
            assert (tmp_path / name / "preview.png").stat().st_size > 1000
            assert (tmp_path / name / "generate.csv").read_text().count("\n") >= 3  # header + a row per chunk
        full = compose("generate", overrides=["scale=paper", "dataset=franka3d", "out=x"])
        assert (full.dataset.num_train, full.dataset.num_test) == (30000, 200)
        full = compose("generate", overrides=["scale=paper", "dataset=clevr3d", "out=x"])
        assert (full.dataset.num_train, full.dataset.num_test) == (20000, 1000)


@pytest.mark.parametrize("cfg", [CLEVR, dict(FRANKA, height=16, width=16)], ids=["clevr3d", "franka3d"])
def test_scene_does_not_depend_on_history(cfg):
    """What makes worker counts irrelevant: a scene is the same whatever the generator rendered before it."""
    from blockrl.data.generate import build_generator, sample_scene

    a, b = build_generator(cfg), build_generator(cfg)
    for i in (5, 0, 1):
        sample_scene(a, 0, "train", i)
    x, y = sample_scene(a, 0, "train", 3), sample_scene(b, 0, "train", 3)
    a.close(), b.close()
    for k in x:
        assert np.array_equal(x[k], y[k]), k


def test_preview_command(clevr_ref, tmp_path):
    from blockrl.data.preview import describe_objects, main

    main([str(clevr_ref), "--part", "test", "--scenes", "2", "--out", str(tmp_path / "p.png")])
    assert (tmp_path / "p.png").stat().st_size > 1000
    td = load_dataset(clevr_ref, "test")
    lines = describe_objects(td["object_factors"][0].numpy(), td["object_pos"][0].numpy())
    f = td["object_factors"][0, 0].tolist()
    assert lines[0].startswith(f"id 2: {A.SIZES[f[1]]} {A.COLOR_NAMES[f[2]]} {A.SHAPES[f[0]]} ({A.MATERIALS[f[3]]})")


def test_one_generator_per_directory(clevr_ref, tmp_path):
    import os
    import socket
    import subprocess
    import sys

    root = tmp_path / "locked"
    root.mkdir()
    lock = root / ".generate.lock"
    lock.write_text(f"{socket.gethostname()} {os.getppid()}")  # a live process holds it
    with pytest.raises(DatasetError, match=r"being generated by process .*delete the lock"):
        generate_dataset(CLEVR, root, seed=3, progress=False)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    lock.write_text(f"{socket.gethostname()} {dead.pid}")  # a killed run left it: taken over
    generate_dataset(CLEVR, root, seed=3, progress=False)
    assert not lock.exists()
    _assert_identical(clevr_ref, root)


@pytest.mark.slow
def test_resume_after_sigkill(tmp_path):
    """A generator process killed mid-run leaves only committed scenes; the rerun completes them identically."""
    import signal
    import subprocess
    import sys
    import time

    cfg = dict(CLEVR, num_train=60, num_test=2)
    root = tmp_path / "killed"
    code = ("import blockrl, json, sys; from blockrl.data.generate import generate_dataset; "
            "generate_dataset(json.loads(sys.argv[1]), sys.argv[2], seed=3, chunk_size=2, progress=False)")
    proc = subprocess.Popen([sys.executable, "-c", code, json.dumps(cfg), str(root)])
    deadline = time.time() + 120
    while time.time() < deadline:
        p = root / "progress.json"
        if p.exists() and json.loads(p.read_text())["train"] >= 6:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    committed = json.loads((root / "progress.json").read_text())["train"]
    assert 6 <= committed < 60 and committed % 2 == 0
    with pytest.raises(DatasetError, match="partial dataset"):
        load_dataset(root)
    generate_dataset(cfg, root, seed=3, chunk_size=5, progress=False)  # takes over the dead run's lock
    generate_dataset(cfg, tmp_path / "ref", seed=3, progress=False)
    _assert_identical(root, tmp_path / "ref")


def test_pixel_shares_match_a_direct_count():
    from blockrl.data.stats import pixel_shares

    g = torch.Generator().manual_seed(0)
    seg = torch.randint(0, 5, (3, 2, 8, 8), generator=g, dtype=torch.uint8)
    seg[0, 1] = 0  # a view without any object
    out = pixel_shares(seg, chunk=2)
    s = seg.numpy()
    assert out["background"] == pytest.approx((s == 0).mean())
    assert out["agent"] == pytest.approx((s == 1).mean())
    assert out["objects"] == pytest.approx((s >= 2).mean())
    sizes = [int((s[i, v] == k).sum()) for i in range(3) for v in range(2) for k in (2, 3, 4) if (s[i, v] == k).any()]
    assert out["median_object_pixels"] == pytest.approx(float(np.median(sizes)), abs=0.5)  # torch: lower median
    assert out["visible_objects_per_view"] == pytest.approx(len(sizes) / 6)
    with pytest.raises(ValueError, match="segmentation"):
        pixel_shares(seg[0])


def test_manifest_records_pixel_shares_and_preview_prints_them(franka_ds, capsys, tmp_path):
    from blockrl.data.preview import main as preview
    from blockrl.data.stats import pixel_shares
    from blockrl.data.storage import load_dataset, read_manifest

    root = franka_ds
    shares = read_manifest(root)["pixel_shares"]
    assert set(shares) == {"train", "test"}
    test = load_dataset(root, "test")
    ref = pixel_shares(test["segmentation"])
    assert shares["test"].pop("image_size") == ref.pop("image_size") == list(test["segmentation"].shape[-2:])
    assert shares["test"] == pytest.approx(ref)
    assert abs(sum(shares["test"][k] for k in ("background", "agent", "objects")) - 1.0) < 1e-6
    preview([str(root), "--part", "test", "--scenes", "1", "--out", str(tmp_path / "p.png")])
    assert "objects" in capsys.readouterr().out
