"""A user's own encoder, from a package outside blockrl (tests/extpkg), through the whole chain.

``extpkg.tiny.TinyEncoder`` shares no code with SceneModel; its config ``encoder/myenc.yaml`` lives in
``tests/extpkg/conf`` and is found through ``hydra.searchpath``. blockrl-pretrain's ``run`` trains it on a
generated dataset, the checkpoint stores its ``_target_``, loading rebuilds that class, and the ``blockrl-train``
command (a subprocess with extpkg on ``PYTHONPATH``) runs RL on it.
"""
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
from blockrl.utils.io import load_checkpoint
from blockrl.cli import pretrain

CONF = str(Path(blockrl.__file__).parent / "conf")
EXT = Path(__file__).resolve().parent / "extpkg"
SEARCHPATH = f"hydra.searchpath=[file://{EXT / 'conf'}]"
TARGET = "extpkg.tiny.TinyEncoder"


@pytest.fixture(scope="module")
def user_env():
    """extpkg importable here (sys.path) and in the console commands (PYTHONPATH)."""
    mp = pytest.MonkeyPatch()
    mp.syspath_prepend(str(EXT))
    path = os.pathsep.join(p for p in (str(EXT), os.environ.get("PYTHONPATH")) if p)
    yield {**os.environ, "PYTHONPATH": path, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    mp.undo()


@pytest.fixture(scope="module")
def pretrained(tmp_path_factory, user_env) -> Path:
    """``blockrl-pretrain encoder=myenc`` (its Hydra config and run) for 3 steps on a generated 16x16 dataset."""
    tmp = tmp_path_factory.mktemp("ext")
    data, enc = _dataset(tmp / "data"), tmp / "enc"
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("pretrain", overrides=[
            SEARCHPATH, "encoder=myenc", f"data={data}", f"out={enc}", "scale=tiny", "steps=3", "batch_size=2",
            "rays_per_scene=32", "num_input_views=2", "eval_every=0", "eval_scenes=2", "wandb=false",
            "progress=false", "threads=1", "amp=none"])
    pretrain.run(cfg)
    return enc


def _cli(name: str, args: list[str], env: dict, cwd: Path) -> None:
    res = subprocess.run([str(Path(sys.executable).parent / name), *args], env=env, cwd=cwd, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, f"{name} failed:\n{res.stdout[-2000:]}\n{res.stderr[-4000:]}"


def _dataset(root: Path) -> Path:
    from blockrl.data.generate import generate_dataset

    generate_dataset(dict(_target_="blockrl.data.clevr3d.Clevr3DGenerator", num_train=4, num_test=2, height=16,
                          width=16, num_views=4), root, seed=0, workers=1, chunk_size=4, progress=False)
    return root


def test_user_encoder_config_composes_through_the_searchpath():
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("train", overrides=[SEARCHPATH, "encoder=myenc", "out=/tmp/unused"])
    assert cfg.encoder._target_ == TARGET and cfg.encoder.num_blocks == 2


def test_user_encoder_pretrains_and_round_trips(pretrained):
    from blockrl.encoders import build_encoder, load_encoder
    from blockrl.utils.io import load_checkpoint
    from extpkg.tiny import TinyEncoder

    ckpt = pretrained / "checkpoint.pt"
    state = load_checkpoint(ckpt)
    assert state["config"] == {"_target_": TARGET, "num_slots": 4, "slot_dim": 8, "num_blocks": 2, "hidden": 16}
    assert state["step"] == 3 and json.loads((pretrained / "metrics.json").read_text())["encoder"] == "myenc"
    model = load_encoder(ckpt)
    assert type(model) is TinyEncoder and model.layout == TinyEncoder().layout
    assert all(torch.equal(model.state_dict()[k], v) for k, v in state["model"].items())
    assert not torch.equal(state["model"]["view.weight"], _fresh_weights()["view.weight"])  # it trained
    frozen = build_encoder({"_target_": TARGET, "checkpoint": str(ckpt)})
    assert type(frozen) is TinyEncoder and not frozen.training


def _fresh_weights() -> dict:
    from extpkg.tiny import TinyEncoder

    torch.manual_seed(0)  # the pretraining seed
    return TinyEncoder().state_dict()


def test_blockrl_train_runs_rl_on_the_user_encoder(pretrained, user_env, tmp_path):
    """The console command, with extpkg on PYTHONPATH and its config on the searchpath (about 10 s of CPU)."""
    run = tmp_path / "rl"
    _cli("blockrl-train", [SEARCHPATH, "encoder=myenc", f"encoder.checkpoint={pretrained / 'checkpoint.pt'}",
                           "policy=mlp", "env.num_objects=1", "env.image_size=16", "scale=tiny", "frames=200",
                           "env.horizon=20", "rl.eval_episodes=2", "rl.eval_every=0", f"out={run}", "wandb=false",
                           "progress=false"], user_env, tmp_path)
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["status"] == "done" and metrics["frames"] == 200 and metrics["encoder"] == "image"
    from blockrl.encoders.layout import SlotLayout
    from extpkg.tiny import TinyEncoder

    layout = load_checkpoint(run / "checkpoint.pt")["layout"]  # the policy was built on its slots
    assert SlotLayout.from_dict(layout) == TinyEncoder().layout
