"""blockrl-pretrain: runs, overfits, resumes exactly, stops on non-finite losses, DDP ranks stay identical."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

import blockrl
from blockrl.encoders import load_scene_model
from blockrl.encoders.scene_model import SceneModel
from blockrl.data.synthetic import SyntheticScenes
from blockrl.cli import pretrain
from blockrl.utils.io import load_checkpoint

CONF = str(Path(blockrl.__file__).parent / "conf")
FAST = ["data=synthetic", "wandb=false", "progress=false", "threads=1", "amp=none", "synthetic.num_train=4",
        "synthetic.num_test=2", "synthetic.num_views=4", "synthetic.size=16", "batch_size=2", "rays_per_scene=64",
        "eval_scenes=2", "log_every=1"]


def cfg_for(out, *overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("pretrain", overrides=[f"out={out}", *FAST, *overrides])


def test_run_writes_checkpoint_metrics_and_log(tmp_path):
    metrics = pretrain.run(cfg_for(tmp_path, "steps=4", "ckpt_every=2", "eval_every=2", "encoder=osrt"))
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["status"] == "finished" and on_disk["step"] == 4 and on_disk["encoder"] == "osrt"
    for k in ("train_loss", "train_psnr", "eval_psnr", "eval_fg_ari", "eval_obj_fg_ari", "eval_obj_pixels_in_object_slots",
              "steps_per_s"):
        assert k in on_disk and on_disk[k] == on_disk[k]  # present and not nan
    assert metrics["layout"]["num_blocks"] is None
    model = load_scene_model(tmp_path / "checkpoint.pt")
    assert isinstance(model, SceneModel) and model.checkpoint_step == 4
    assert model.trained_views == {"image_size": [16, 16]}  # what the RL env must render for it
    stored = load_checkpoint(tmp_path / "checkpoint.pt")["config"]  # the encoder config with its _target_
    assert stored["_target_"] == "blockrl.encoders.build_scene_model" and stored["slot_update"] == "vanilla"
    assert not {"name", "checkpoint", "layout"} & set(stored) and model.encoder_spec == stored
    rows = (tmp_path / "pretrain.csv").read_text().strip().splitlines()
    assert len(rows) >= 5 and "eval_psnr" in rows[0]


def test_resume_is_exact(tmp_path):
    common = ["steps=6", "ckpt_every=3", "eval_every=0", "encoder=blockslot"]
    pretrain.run(cfg_for(tmp_path / "full", *common))
    pretrain.run(cfg_for(tmp_path / "split", *common, "stop_at=3"))
    assert load_checkpoint(tmp_path / "split" / "checkpoint.pt")["step"] == 3
    pretrain.run(cfg_for(tmp_path / "split", *common, "resume=true"))
    a = load_checkpoint(tmp_path / "full" / "checkpoint.pt")
    b = load_checkpoint(tmp_path / "split" / "checkpoint.pt")
    assert a["step"] == b["step"] == 6
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    assert a["scheduler"]["last_epoch"] == b["scheduler"]["last_epoch"]


def test_stop_at_logs_its_final_evaluation_at_the_step_it_stopped(tmp_path):
    """A time-boxed run (stop_at) labels its last evaluation with the step it reached, and does not evaluate the
    same weights twice when it stops on an evaluation step."""
    import csv

    pretrain.run(cfg_for(tmp_path, "steps=8", "eval_every=2", "stop_at=4", "encoder=osrt"))
    with open(tmp_path / "pretrain.csv", newline="") as f:
        evals = [int(r["step"]) for r in csv.DictReader(f) if r["eval_psnr"]]
    assert evals == [2, 4]
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["status"] == "stopped_at" and on_disk["step"] == 4


def test_mask_losses_join_at_mask_start(tmp_path):
    """mask_start=S: the loss is the reconstruction alone before step S, then adds lambda * mask terms."""
    import csv

    pretrain.run(cfg_for(tmp_path, "steps=4", "eval_every=0", "log_every=1", "mask_start=2", "encoder=blockslot"))
    with open(tmp_path / "pretrain.csv", newline="") as f:
        rows = {int(r["step"]): r for r in csv.DictReader(f) if r["loss"]}
    for step in (1, 2):  # steps 0 and 1 (logged as done = 1, 2): mask losses off
        assert float(rows[step]["loss"]) == pytest.approx(float(rows[step]["recon"]))
        assert float(rows[step]["mask_bg"]) > 0  # still computed and logged
    for step in (3, 4):
        assert float(rows[step]["loss"]) > float(rows[step]["recon"]) + 1e-4
    with pytest.raises(ValueError, match="mask_start"):
        pretrain.run(cfg_for(tmp_path / "bad", "steps=1", "mask_start=-1"))


def test_resume_refuses_another_config(tmp_path):
    pretrain.run(cfg_for(tmp_path, "steps=1", "eval_every=0"))
    with pytest.raises(ValueError, match="another encoder config"):
        pretrain.run(cfg_for(tmp_path, "steps=2", "resume=true", "encoder.slot_iters=1"))


def test_nonfinite_loss_stops_and_keeps_last_good_checkpoint(tmp_path, monkeypatch):
    real = SceneModel.loss
    calls = {"n": 0}

    def flaky(self, batch):
        out = real(self, batch)
        calls["n"] += 1
        if calls["n"] == 5:  # the 5th step (index 4) blows up
            out["loss"] = out["loss"] * float("nan")
        return out

    monkeypatch.setattr(SceneModel, "loss", flaky)
    with pytest.raises(pretrain.NonFiniteLossError, match="non-finite loss.*step 4"):
        pretrain.run(cfg_for(tmp_path, "steps=8", "ckpt_every=2", "eval_every=0"))
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert state["step"] == 4
    assert all(torch.isfinite(v).all() for v in state["model"].values() if v.is_floating_point())
    assert json.loads((tmp_path / "metrics.json").read_text())["status"] == "stopped_nonfinite"


def test_bad_options_raise(tmp_path):
    with pytest.raises(ValueError, match="optim.name"):
        pretrain.run(cfg_for(tmp_path, "steps=1", "optim.name=sgd"))
    with pytest.raises(ValueError, match="amp"):
        pretrain.run(cfg_for(tmp_path, "steps=1", "amp=fp8"))
    with pytest.raises(ValueError, match="slot_update"):
        pretrain.run(cfg_for(tmp_path, "steps=1", "encoder.slot_update=bogus"))


def test_tiny_model_overfits_two_scenes(tmp_path):
    """Within well under a minute on one CPU thread the PSNR on the training scenes rises far above chance
    (predicting each scene's mean colour)."""
    over = ["synthetic.num_train=2", "synthetic.size=24", "steps=250", "optim.lr=3e-3", "optim.warmup_steps=10",
            "eval_every=0", "ckpt_every=0", "rays_per_scene=512"]
    metrics = pretrain.run(cfg_for(tmp_path, *over))
    data = SyntheticScenes(num_scenes=2, num_views=4, size=24, num_objects=2, seed=0)
    px = data.pixels.flatten(1, 3)
    chance_mse = ((px - px.mean(1, keepdim=True)) ** 2).mean()
    chance_psnr = float(-10 * torch.log10(chance_mse))
    assert metrics["train_psnr"] > chance_psnr + 4.0, (metrics["train_psnr"], chance_psnr)


def test_ddp_two_ranks_gloo_keep_identical_weights(tmp_path):
    """torchrun, 2 CPU processes, gloo (about 20-30 s here, most of it process start-up)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           "-m", "blockrl.cli.pretrain", f"out={tmp_path}", *FAST, "steps=4", "eval_every=0", "device=cpu"]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["world_size"] == 2 and len(metrics["weights_digest_per_rank"]) == 2
    assert metrics["ranks_identical"], metrics["weights_digest_per_rank"]
    # the ranks saw different scenes, and training moved the weights away from the (shared) init
    d = pretrain.StepData(cfg_for(tmp_path, "steps=4"), 0, 2), pretrain.StepData(cfg_for(tmp_path, "steps=4"), 1, 2)
    assert not torch.equal(d[0].scene_indices(0), d[1].scene_indices(0))
    torch.manual_seed(0)
    init, _ = pretrain.build_model(cfg_for(tmp_path))
    assert pretrain.weights_digest(init) != metrics["weights_digest_per_rank"][0]


def test_pretrain_on_generated_clevr3d_without_agent_slot(tmp_path):
    """The real loader path (blockrl.data MultiViewDataset) with an agent-less layout (clevr3d)."""
    from blockrl.data.generate import generate_dataset

    data = tmp_path / "clevr"
    generate_dataset(dict(_target_="blockrl.data.clevr3d.Clevr3DGenerator", num_train=4, num_test=2, height=16,
                          width=16, num_views=4), data, seed=0, workers=1, chunk_size=4, progress=False)
    out = tmp_path / "enc"
    over = [f"out={out}", f"data={data}", "wandb=false", "progress=false", "threads=1", "amp=none", "steps=3",
            "batch_size=2", "rays_per_scene=32", "eval_every=0", "eval_scenes=2", "num_input_views=2",
            "encoder.num_agent_slots=0", "encoder.num_slots=4"]
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        metrics = pretrain.run(compose("pretrain", overrides=over))
    assert metrics["status"] == "finished" and not metrics["layout"]["agent"]
    assert metrics["eval_scenes"] == 2 and metrics["eval_psnr"] > 0
    assert load_scene_model(out / "checkpoint.pt").layout.objects == (1, 2, 3)
    assert load_scene_model(out / "checkpoint.pt").trained_views == {"image_size": [16, 16]}
    # the real loader's batches are a pure function of (seed, step, rank): what makes resume exact on datasets
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("pretrain", overrides=over)
    d = pretrain.StepData(cfg, 0, 1)
    a, b, c = d.train_batch(5), d.train_batch(5), d.train_batch(6)
    assert all(torch.equal(a[k], b[k]) for k in a.keys())
    assert not torch.equal(a["target_origins"], c["target_origins"])


class _StubModel(torch.nn.Module):
    """encode/render stand-ins: every ray's slot weights are the one-hot of a given assignment."""

    def __init__(self, assign, num_slots=5):
        super().__init__()
        from blockrl.encoders.layout import SlotLayout

        self.assign, self.n = assign, num_slots
        self.layout = SlotLayout(num_slots=num_slots, slot_dim=4, background=(0,), agent=(1,), objects=(2, 3, 4))

    def encode(self, pixels, extrinsics, intrinsics):
        return torch.zeros(pixels.shape[0], self.n, 4)

    def render(self, slots, origins, dirs, chunk=None):
        w = torch.nn.functional.one_hot(self.assign, self.n).float()
        return torch.zeros(*self.assign.shape, 3), w


class _StubData:
    def __init__(self, seg):
        self.seg = seg

    def eval_batches(self, scenes, batch_size):
        b, r = self.seg.shape
        yield {"input_pixels": torch.zeros(b, 1, 2, 2, 3), "input_extrinsics": torch.zeros(b, 1, 4, 4),
               "input_intrinsics": torch.zeros(b, 1, 3, 3), "target_origins": torch.zeros(b, r, 3),
               "target_dirs": torch.zeros(b, r, 3), "target_rgb": torch.zeros(b, r, 3), "target_seg": self.seg}


def test_evaluation_reports_object_only_ari_and_object_pixels_in_object_slots():
    from omegaconf import OmegaConf
    from sklearn.metrics import adjusted_rand_score

    from blockrl.cli.pretrain import evaluate

    # scene 0: two objects (ids 2, 3) split over slots 2 and 3 except one pixel of id 3 owned by the background
    # slot; scene 1: one object entirely in the agent slot
    seg = torch.tensor([[0, 1, 2, 2, 3, 3, 3, 0], [0, 0, 1, 2, 2, 2, 1, 0]])
    assign = torch.tensor([[0, 1, 2, 2, 3, 3, 0, 0], [0, 0, 1, 1, 1, 1, 1, 0]])
    cfg = OmegaConf.create({"eval_scenes": 2, "batch_size": 2, "render_chunk": 8})
    out = evaluate(_StubModel(assign), _StubData(seg), cfg, torch.device("cpu"), None)
    assert out["eval_obj_pixels_in_object_slots"] == pytest.approx(4 / 8)
    obj = seg[0] >= 2
    expected = adjusted_rand_score(seg[0][obj].numpy(), assign[0][obj].numpy())
    # scene 1 has a single object in a single slot: ARI of one cluster against one cluster
    ref1 = adjusted_rand_score(seg[1][seg[1] >= 2].numpy(), assign[1][seg[1] >= 2].numpy())
    assert out["eval_obj_fg_ari"] == pytest.approx((expected + ref1) / 2)


def _dataset_dir(tmp_path, name):
    d = tmp_path / name
    d.mkdir()
    (d / "manifest.json").write_text(json.dumps({"dataset": name}))
    return d


def test_scale_cpu_applies_franka3d_s_recipe_unless_the_command_line_sets_a_key(tmp_path):
    from blockrl.config import validate
    from blockrl.encoders.recipes import apply_dataset_recipe

    franka = _dataset_dir(tmp_path, "franka3d")
    cfg = cfg_for(tmp_path / "o", "scale=cpu", f"data={franka}")
    validate(cfg, "pretrain")
    applied = apply_dataset_recipe(cfg, explicit=set())
    assert applied == {"loader.object_ray_fraction": 0.25, "encoder.lambda_bg": 0.1, "encoder.lambda_agent": 0.1}
    assert (cfg.loader.object_ray_fraction, cfg.encoder.lambda_bg, cfg.encoder.lambda_agent) == (0.25, 0.1, 0.1)
    assert cfg.dataset_recipe_applied.dataset == "franka3d"

    cfg = cfg_for(tmp_path / "o", "scale=cpu", f"data={franka}", "encoder.lambda_bg=0.3")
    assert "encoder.lambda_bg" not in apply_dataset_recipe(cfg, explicit={"encoder.lambda_bg"})
    assert cfg.encoder.lambda_bg == 0.3 and cfg.encoder.lambda_agent == 0.1

    clevr = _dataset_dir(tmp_path, "clevr3d")
    cfg = cfg_for(tmp_path / "o", "scale=cpu", f"data={clevr}")
    before = cfg.encoder.lambda_bg
    assert apply_dataset_recipe(cfg, explicit=set()) == {} and cfg.encoder.lambda_bg == before
    cfg = cfg_for(tmp_path / "o", "scale=small", f"data={franka}")  # the recipe is scale=cpu's
    assert apply_dataset_recipe(cfg, explicit=set()) == {}


def test_a_recipe_key_the_config_does_not_have_is_a_clear_error(tmp_path):
    from blockrl.encoders.recipes import apply_dataset_recipe
    from blockrl.utils.errors import ConfigError

    franka = _dataset_dir(tmp_path, "franka3d")
    cfg = cfg_for(tmp_path / "o", "scale=cpu", f"data={franka}", "+scale.pretrain.dataset_recipes.franka3d.encoder.lamda_bg=1")
    with pytest.raises(ConfigError, match="encoder.lamda_bg is not a key"):
        apply_dataset_recipe(cfg, explicit=set())
