"""Tests of blockrl-analyze on a synthetic ray-traced dataset.

The dataset holds spheres on a table seen from random hemisphere cameras (no renderer needed). An *oracle*
scene model knows each scene's spheres and ray-traces them the same way, with its object slots permuted and
laid out in known blocks (color, shape, size, x, y), so the analysis must recover exact numbers: FG-ARI 1,
PSNR 40 dB (the oracle is off by 0.01 everywhere), position blocks {3, 4}. A real tiny SceneModel checks the
checkpoint path end to end.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from PIL import Image
from torch import nn

from blockrl.data.rays import image_rays
from blockrl.data.storage import DatasetWriter
from blockrl.encoders.layout import SlotLayout, read_layout_file
from blockrl.envs.cameras import HemisphereSampler, intrinsics
from blockrl.cli import analyze
from blockrl.utils.io import load_checkpoint, save_checkpoint

torch.set_num_threads(1)
CONF = str(Path(analyze.__file__).resolve().parent.parent / "conf")
H = W = 32
V, K = 5, 3
COLORS = np.array([[0.9, 0.1, 0.1], [0.1, 0.8, 0.2], [0.1, 0.3, 0.9], [0.9, 0.8, 0.1]])
RADII = np.array([0.05, 0.08])


def trace(origins, dirs, centers, radii):
    """Nearest sphere hit per ray: index ``[R]`` (-1 for none). origins/dirs ``[R,3]``, centers ``[K,3]``."""
    oc = origins[:, None, :] - centers[None]  # [R,K,3]
    b = (dirs[:, None, :] * oc).sum(-1)
    c = (oc * oc).sum(-1) - radii[None] ** 2
    disc = b * b - c
    t = -b - torch.sqrt(disc.clamp_min(0))
    t = torch.where((disc > 0) & (t > 0), t, torch.full_like(t, float("inf")))
    best, idx = t.min(dim=1)
    return torch.where(torch.isfinite(best), idx, torch.full_like(idx, -1))


def make_scene(rng):
    cams = HemisphereSampler(elevation=(30.0, 60.0), radius=(0.7, 0.8)).sample(rng, V)
    ext = np.stack([c.extrinsics for c in cams]).astype(np.float32)
    kmat = np.stack([intrinsics(c.fovy, H, W) for c in cams]).astype(np.float32)
    shape = rng.integers(0, 3, K)
    size = rng.integers(0, 2, K)
    color = rng.permutation(len(COLORS))[:K]
    xy = rng.uniform(-0.12, 0.12, (K, 2))
    while np.min([np.linalg.norm(xy[i] - xy[j]) for i in range(K) for j in range(i)]) < 0.17:
        xy = rng.uniform(-0.15, 0.15, (K, 2))
    pos = np.concatenate([xy, RADII[size][:, None]], 1).astype(np.float32)
    o, d = image_rays(torch.from_numpy(ext), torch.from_numpy(kmat), H, W)  # [V,HW,3]
    hit = trace(o.reshape(-1, 3), d.reshape(-1, 3), torch.from_numpy(pos).double().float(), torch.tensor(RADII[size]).float())
    hit = hit.numpy().reshape(V, H, W)
    rgb = np.where(hit[..., None] >= 0, COLORS[color][np.maximum(hit, 0)], 1.0)
    return {
        "pixels": (rgb * 255 + 0.5).astype(np.uint8),
        "cam_extrinsics": ext,
        "cam_intrinsics": kmat,
        "segmentation": np.where(hit >= 0, hit + 2, 0).astype(np.uint8),
        "object_factors": np.stack([shape, size, color], 1).astype(np.int64),
        "object_pos": pos,
    }


def write_dataset(root, num_test=6, seed=0):
    rng = np.random.default_rng(seed)
    keys = {
        "pixels": ((V, H, W, 3), torch.uint8), "cam_extrinsics": ((V, 4, 4), torch.float32),
        "cam_intrinsics": ((V, 3, 3), torch.float32), "segmentation": ((V, H, W), torch.uint8),
        "object_factors": ((K, 3), torch.int64), "object_pos": ((K, 3), torch.float32),
    }
    scenes = {p: [make_scene(rng) for _ in range(n)] for p, n in (("train", 1), ("test", num_test))}
    w = DatasetWriter(root, {"dataset": "spheres", "config": {"seed": seed}, "vocabulary": {}},
                      {"train": 1, "test": num_test}, keys)
    for part, sc in scenes.items():
        w.write(part, 0, sc)
    w.finalize()
    return scenes["test"]


class OracleModel(nn.Module):
    """Knows the test scenes (found by their first input view) and ray-traces them from its slots.

    Object slot layout (5 blocks of 4): b0 color rgb, b1 shape, b2 radius, b3 x, b4 y; object k sits in slot
    ``2 + perm[k]`` with a different permutation per scene.
    """

    def __init__(self, scenes, bd=4):
        super().__init__()
        self.bd = bd
        self._layout = SlotLayout(num_slots=5, slot_dim=5 * bd, background=(0,), agent=(1,), objects=(2, 3, 4),
                                  num_blocks=5)
        self.config = {"lambda_bg": 1.0}
        self.lookup = {}
        rng = np.random.default_rng(123)
        for s in scenes:
            key = s["pixels"][0].tobytes()
            perm = rng.permutation(K)
            z = torch.zeros(5, 5 * bd)
            f, p = s["object_factors"], s["object_pos"]
            for k in range(K):
                slot = 2 + perm[k]
                z[slot, 0:3] = torch.tensor(COLORS[f[k, 2]])
                z[slot, bd:2 * bd] = float(f[k, 0])
                z[slot, 2 * bd:3 * bd] = float(p[k, 2])
                z[slot, 3 * bd:4 * bd] = float(p[k, 0])
                z[slot, 4 * bd:5 * bd] = float(p[k, 1])
            self.lookup[key] = z

    @property
    def layout(self):
        return self._layout

    def encode(self, pixels, cam_extrinsics, cam_intrinsics):
        u8 = (pixels[:, 0].cpu().numpy() * 255 + 0.5).astype(np.uint8)
        return torch.stack([self.lookup.get(x.tobytes(), torch.zeros(5, 5 * self.bd)) for x in u8])

    def render(self, slots, ray_origins, ray_dirs):
        bd = self.bd
        rgbs, ws = [], []
        for z, o, d in zip(slots, ray_origins, ray_dirs):
            obj = z[2:]
            centers = torch.stack([obj[:, 3 * bd], obj[:, 4 * bd], obj[:, 2 * bd]], -1)
            hit = trace(o, d, centers, obj[:, 2 * bd].clamp_min(1e-6))
            col = torch.where(hit[:, None] >= 0, obj[hit.clamp_min(0), 0:3], torch.ones(1, 3))
            rgbs.append((col * 255 + 0.5).floor() / 255 - 0.01)  # the dataset's uint8 colours, minus 0.01
            ws.append(nn.functional.one_hot(torch.where(hit >= 0, hit + 2, 0), 5).float())
        return torch.stack(rgbs), torch.stack(ws)


def _cfg(tmp_path, ckpt, data, *extra):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("analyze", overrides=[f"checkpoint={ckpt}", f"data={data}", f"out={tmp_path / 'out'}",
                                             "wandb=false", "dci.n_estimators=10", *extra])


def _fake_checkpoint(path, layout):
    state = {"config": {"slot_dim": layout.slot_dim}, "model": {"w": torch.arange(3.0)}, "layout": layout.to_dict(),
             "step": 7, "extra": "kept"}
    save_checkpoint(path, state)
    return state


@pytest.fixture(scope="module")
def spheres(tmp_path_factory):
    root = tmp_path_factory.mktemp("spheres")
    return root, write_dataset(root, num_test=12)


def test_oracle_analysis_exact_numbers_and_checkpoint(tmp_path, spheres):
    root, scenes = spheres
    oracle = OracleModel(scenes)
    ckpt = tmp_path / "ckpt.pt"
    _fake_checkpoint(ckpt, oracle.layout)
    raw = ckpt.read_bytes()
    cfg = _cfg(tmp_path, ckpt, root, "num_input_views=2", "kmeans.k=3", "num_scenes=null",
               "dci.num_bins=4")
    m = analyze.run_analysis(cfg, model=oracle)
    assert m["novel_views"] == [2, 3, 4] and m["multi_view"]["num_scenes"] == 12
    assert m["psnr"] == pytest.approx(40.0, abs=1e-3)
    assert m["fg_ari"] == pytest.approx(1.0) and m["multi_view"]["fg_ari_objects"] == pytest.approx(1.0)
    assert m["multi_view"]["mean_match_iou"] == pytest.approx(1.0) and m["multi_view"]["match_overlap_frac"] == 1.0
    assert m["table7"]["single_view"]["fg_ari"] == pytest.approx(1.0)
    assert m["fg_ari_objects"] == m["multi_view"]["fg_ari_objects"] == m["table7"]["multi_view"]["fg_ari_objects"]
    assert m["D"] > 0.75 and m["C"] > 0.75 and m["I"] > 0.6
    assert m["position_blocks"] == [3, 4] and not m["position_blocks_fallback"]
    assert m["position_r2"]["blocks"] == [3, 4] and m["position_r2"]["r2_blocks"] > 0.5  # the oracle's x, y blocks
    imp = np.array(m["multi_view"]["dci"]["importance"])  # blocks x factors (shape, size, color, x, y)
    assert imp.argmax(0).tolist() == [1, 2, 0, 3, 4]
    # the checkpoint is only read; the layout goes to the analysis' own layout.json
    assert ckpt.read_bytes() == raw
    out = Path(cfg.out)
    layout, summary = read_layout_file(out)
    assert layout == oracle.layout.with_position_blocks([3, 4]) and m["layout"] == layout.to_dict()
    assert summary["position_blocks"] == [3, 4] and summary["checkpoint"] == str(ckpt)
    assert summary["dci"] == {k: m[k] for k in ("D", "C", "I")} and summary["factor_names"][3:] == ["x", "y"]
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["position_blocks"] == [3, 4]
    for f in ["novel_views.png", "decomposition.png", "block_swaps.png", "importance.png", "importance_single_view.png",
              "kmeans/block_0.png"]:
        assert f in saved["files"], f
        assert Image.open(out / f).size[0] > 50
    assert saved["kmeans"]["block_0"]["best_factor"] == "color"
    swap = saved["block_swaps"][0]
    assert swap["columns"][0] == "original" and len(swap["columns"]) == 7


def test_block_swap_moves_objects(spheres):
    root, scenes = spheres
    oracle = OracleModel(scenes[:1])
    s = scenes[0]
    px = torch.from_numpy(s["pixels"][None]).float() / 255
    slots = oracle.encode(px, None, None)[0]
    o, d = image_rays(torch.from_numpy(s["cam_extrinsics"][2:3]), torch.from_numpy(s["cam_intrinsics"][2:3]), H, W)
    fig = {"visible": [True] * K, "match_iou": [1.0, 0.9, 0.8], "slots": slots,
           "match": [2 + int(np.argmax([float(slots[j, 12]) == float(s["object_pos"][k, 0]) for j in range(2, 5)]))
                     for k in range(K)],
           "targets": np.zeros((1, H, W, 3)), "origins": o[0], "dirs": d[0], "scene": 0}
    imp = np.zeros((5, 5))
    imp[[1, 2, 0, 3, 4], range(5)] = 1
    img, info = analyze.block_swaps(oracle, fig, imp, ["shape", "size", "color", "x", "y"], 5, 1, H, W,
                                    torch.device("cpu"))
    assert info["objects"] == [0, 1] and info["columns"][3] == "color: b0"
    assert img.ndim == 3
    # swapping both x and y blocks of two objects is the same scene up to their colours/sizes: check via render
    z = slots.clone()
    sa, sb = info["slots"]
    z[[sa, sb], 12:20] = slots[[sb, sa], 12:20]
    _, w0 = oracle.render(slots[None], o, d)
    _, w1 = oracle.render(z[None], o, d)
    assert not torch.equal(w0, w1)


def test_osrt_layout_keeps_checkpoint_and_errors(tmp_path, spheres):
    root, scenes = spheres
    oracle = OracleModel(scenes)
    oracle._layout = SlotLayout(num_slots=5, slot_dim=20, background=(0,), agent=(1,), objects=(2, 3, 4))
    oracle.config = {}
    ckpt = tmp_path / "osrt.pt"
    _fake_checkpoint(ckpt, oracle.layout)
    raw = ckpt.read_bytes()
    m = analyze.run_analysis(_cfg(tmp_path, ckpt, root, "num_input_views=2", "kmeans.k=3", "dci.num_blocks=5",
                                  "figures.scenes=1"), model=oracle)
    assert m["candidate_slots"] == [0, 1, 2, 3, 4] and not m["has_blocks"]
    assert ckpt.read_bytes() == raw
    layout, summary = read_layout_file(Path(tmp_path / "out" / "layout.json"))
    assert layout == oracle.layout and "no blocks" in summary["note"]  # OSRT: its own layout, no position blocks
    assert m["fg_ari"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="num_input_views=5"):
        analyze.run_analysis(_cfg(tmp_path, ckpt, root, "num_input_views=5", "dci.num_blocks=5"), model=oracle)
    with pytest.raises(ValueError, match="single_view=3"):
        analyze.run_analysis(_cfg(tmp_path, ckpt, root, "num_input_views=2", "single_view=3", "dci.num_blocks=5"),
                              model=oracle)
    with pytest.raises(ValueError, match="does not divide"):
        analyze.run_analysis(_cfg(tmp_path, ckpt, root, "dci.num_blocks=3"), model=oracle)
    with pytest.raises(ValueError, match="match_slots"):
        analyze.candidate_slots(oracle, "some")


def test_real_scene_model_end_to_end(tmp_path, spheres):
    from omegaconf import OmegaConf

    from blockrl.encoders.scene_model import build_scene_model

    root, _ = spheres
    torch.manual_seed(0)
    # encoder=blockslot at scale=tiny, as blockrl-pretrain builds it
    cfg = OmegaConf.create({"scale": OmegaConf.load(Path(CONF) / "scale" / "tiny.yaml"),
                            "encoder": OmegaConf.load(Path(CONF) / "encoder" / "blockslot.yaml")})
    cfg_enc = OmegaConf.to_container(cfg, resolve=True)["encoder"]
    model = build_scene_model(cfg_enc)
    ckpt = tmp_path / "checkpoint.pt"
    model.save(ckpt, step=3)
    raw = ckpt.read_bytes()
    cfg = _cfg(tmp_path, ckpt, root, "num_input_views=3", "kmeans.k=2", "figures.scenes=1")
    m = analyze.run_analysis(cfg)
    assert 0 < m["psnr"] < 60 and -1 <= m["fg_ari"] <= 1
    assert m["candidate_slots"] == [2, 3, 4] and m["position_blocks"]
    assert ckpt.read_bytes() == raw  # byte-identical: analysis never writes into the pretraining checkpoint
    # the layout round-trips into the encoder built for RL (encoder.checkpoint=... encoder.layout=<analysis dir>)
    from blockrl.encoders import build_encoder, load_encoder

    assert load_encoder(ckpt).layout.position_blocks == ()
    enc_cfg = {**cfg_enc, "checkpoint": str(ckpt), "layout": str(cfg.out)}
    enc = build_encoder(enc_cfg)
    assert enc.layout.position_blocks == tuple(m["position_blocks"]) and enc.layout == model.layout.with_position_blocks(
        m["position_blocks"])


@pytest.mark.slow
def test_console_chain_generate_pretrain_analyze(tmp_path):
    """The user's commands: blockrl-generate -> blockrl-pretrain -> blockrl-analyze at scale=tiny (about a minute)."""
    import subprocess
    import sys

    bindir = Path(sys.executable).parent
    data, enc, out = tmp_path / "d", tmp_path / "enc", tmp_path / "analysis"
    common = ["scale=tiny", "wandb=false"]
    for argv in (
        ["blockrl-generate", "dataset=franka3d", f"out={data}"],
        ["blockrl-pretrain", "encoder=blockslot", f"data={data}", "steps=5", f"out={enc}"],
        ["blockrl-analyze", f"checkpoint={enc / 'checkpoint.pt'}", f"data={data}", "threads=1", f"out={out}"],
    ):
        res = subprocess.run([str(bindir / argv[0]), *argv[1:], *common], cwd=tmp_path, capture_output=True, text=True)
        assert res.returncode == 0, f"{argv[0]} failed:\n{res.stderr[-3000:]}"
    m = json.loads((out / "metrics.json").read_text())
    assert m["novel_views"] and np.isfinite(m["psnr"]) and set(m["table7"]) == {"multi_view", "single_view"}
    assert (out / "novel_views.png").is_file() and (out / "importance.png").is_file()
    layout, _ = read_layout_file(out)
    assert list(layout.position_blocks) == m["position_blocks"]
    assert load_checkpoint(enc / "checkpoint.pt")["layout"]["position_blocks"] == []  # the checkpoint is unchanged


def test_display_ids_share_colours_with_ground_truth():
    lay = SlotLayout(num_slots=6, slot_dim=8, background=(0,), agent=(1,), objects=(2, 3, 4, 5), num_blocks=2)
    assert analyze.display_ids(lay, [4, 2], with_roles=True).tolist() == [0, 1, 3, 4, 2, 5]
    # without roles (OSRT) the nominal background/agent slots are just unmatched slots
    assert analyze.display_ids(lay, [0, 5], with_roles=False).tolist() == [2, 4, 5, 6, 7, 3]


def test_object_crop_uses_slot_mask_else_object_mask():
    views = torch.ones(2, 16, 16, 3)
    views[1, 4:8, 4:8] = torch.tensor([1.0, 0.0, 0.0])  # a red object in view 1
    obj = torch.zeros(2, 16, 16, dtype=torch.bool)
    obj[1, 4:8, 4:8] = True
    weight = torch.zeros(2, 16, 16)
    crop = analyze._object_crop(views, weight, torch.zeros_like(obj), obj, 8)  # slot owns nothing: object crop
    assert crop.shape == (8, 8, 3) and tuple(crop[4, 4]) == (255, 0, 0)
    weight[1, 4:8, 4:8] = 1.0
    crop = analyze._object_crop(views, weight, obj, obj, 8)
    assert tuple(crop[4, 4]) == (255, 0, 0)


def test_quickstart_trains_the_image_policy_on_the_analysed_layout(tmp_path):
    """The quickstart's image RL stage reads the checkpoint of the pretrain stage and the layout of the analysis
    stage, each from that stage's own folder."""
    from blockrl.cli.quickstart import stages

    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("quickstart", overrides=[f"out={tmp_path}"])
    plan = dict(stages(cfg, tmp_path))
    analysis_out = next(a for a in plan["analyze"] if a.startswith("out="))[4:]
    ckpt = next(a for a in plan["analyze"] if a.startswith("checkpoint="))[len("checkpoint="):]
    assert f"encoder.layout={analysis_out}" in plan["train_image"]
    assert f"encoder.checkpoint={ckpt}" in plan["train_image"]


def test_the_closing_line_puts_the_probes_accuracy_beside_d():
    from blockrl.cli.analyze import probe_note

    assert probe_note({"probe_train_accuracy": 0.9, "probe_test_accuracy": 0.8}) == \
        "  (probe accuracy train 0.90 / test 0.80)"
    assert probe_note({"probe_train_accuracy": 1.0, "probe_test_accuracy": 0.2}).endswith(
        "test 0.20; the probes overfit: raise num_scenes)")
    assert probe_note({"D": None}) == ""
    from blockrl.cli.analyze import position_note

    assert position_note({"position_r2": {"r2_blocks": 0.812, "r2_all_units": 0.93}}) == \
        " (x, y R^2 0.81 from them, 0.93 from the whole slot)"
    assert position_note({}) == ""
