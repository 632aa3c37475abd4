"""blockrl-eval: view-setting mapping, the Tables 2/3 grid on a trained (fake-env) state run with mean +- std over
seeds, markdown tables, clear errors; a slow end-to-end image run (real env, random SceneModel, videos)."""
import json
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

import blockrl.cli.eval as eval_mod
from blockrl.cli.eval import load_run, markdown_tables, view_overrides
from blockrl.cli.train import train
from blockrl.rl.run import make_run
from test_train import make_cfg

torch.set_num_threads(1)
CONF = str(Path(eval_mod.__file__).parents[1] / "conf")


def _compose(name, overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose(name, overrides=overrides)


def test_view_settings_map_to_cameras_and_encoder_views():
    cams = ["front", "left", "right"]
    assert view_overrides("id_multi", cams, 0) == ({"cameras": cams}, None)
    assert view_overrides("ood_multi", cams, 0) == ({"cameras": "random:3"}, None)
    assert view_overrides("id_single", cams, 2) == ({"cameras": cams}, [2])
    assert view_overrides("ood_single", cams, 0) == ({"cameras": "random:1"}, None)
    assert view_overrides("ood_multi", "random:2", 0) == ({"cameras": "random:2"}, None)
    with pytest.raises(ValueError, match="allowed values"):
        view_overrides("top_view", cams, 0)
    with pytest.raises(ValueError, match="single_view=5"):
        view_overrides("id_single", cams, 5)


@pytest.fixture(scope="module")
def state_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rl_state")
    from blockrl.utils.logging import RunLogger

    logger = RunLogger(out, "train", use_wandb=False)
    try:
        train(make_run(make_cfg(frames=24), out), progress=False, logger=logger)
    finally:
        logger.close()
    return out


def test_grid_on_a_state_run_reports_mean_std_over_seeds(state_run, tmp_path):
    cfg = _compose("eval", [f"run={state_run}", f"out={tmp_path}", "episodes=3", "seeds=2", "videos=0",
                            "num_envs=2", "progress=false"])
    res = eval_mod._main(cfg)
    assert res["view_settings"] == ["state"]  # no view settings for a state encoder
    summary = json.loads((tmp_path / "eval.json").read_text())["summary"]
    assert set(summary) == {"ID", "CG", "CG (same color)", "OOD"}
    cell = summary["ID"]["state"]
    assert set(cell) == {"success_rate", "success_fraction", "avg_return", "max_obj_dist", "avg_obj_dist"}
    assert cell["success_rate"]["n"] == 2
    per_seed = res["per_seed"]["ID"]["state"]
    vals = [m["avg_obj_dist"] for m in per_seed]
    assert cell["avg_obj_dist"]["mean"] == pytest.approx(sum(vals) / 2)
    assert per_seed[0]["seed"] != per_seed[1]["seed"] and vals[0] != vals[1]  # different goals per seed
    assert -cell["avg_return"]["mean"] > 0 and 0 <= cell["success_rate"]["mean"] <= 1
    md = (tmp_path / "eval.md").read_text()
    assert "| success_rate |" in md and "CG (same color)" in md
    assert (tmp_path / "metrics.json").exists() and (tmp_path / "learning_curve.png").exists()


def test_same_seed_same_numbers(state_run, tmp_path):
    a = eval_mod._main(_compose("eval", [f"run={state_run}", f"out={tmp_path / 'a'}", "episodes=2", "seeds=1",
                                         "videos=0", "num_envs=2", "progress=false", "settings=[ID]"]))
    b = eval_mod._main(_compose("eval", [f"run={state_run}", f"out={tmp_path / 'b'}", "episodes=2", "seeds=1",
                                         "videos=0", "num_envs=2", "progress=false", "settings=[ID]"]))
    assert a["summary"] == b["summary"]


def test_a_run_s_best_checkpoint_evaluates_like_its_folder_when_they_hold_the_same_weights(state_run, tmp_path):
    """The 24-frame run's only evaluation is its best, so best.pt and checkpoint.pt hold one actor; the learning
    curve comes from the file's run folder."""
    args = ["episodes=2", "seeds=1", "videos=0", "num_envs=2", "progress=false", "settings=[ID]"]
    folder = eval_mod._main(_compose("eval", [f"run={state_run}", f"out={tmp_path / 'a'}", *args]))
    best = eval_mod._main(_compose("eval", [f"run={state_run / 'best.pt'}", f"out={tmp_path / 'b'}", *args]))
    assert best["summary"] == folder["summary"]
    assert (tmp_path / "b" / "learning_curve.png").exists()


def test_markdown_tables_layout():
    cell = {m: {"mean": 0.5, "std": 0.1, "n": 3} for m in
            ("success_rate", "success_fraction", "avg_return", "max_obj_dist", "avg_obj_dist")}
    summary = {e: {v: cell for v in ("id_multi", "ood_single")} for e in ("ID", "OOD")}
    md = markdown_tables(summary, ["ID", "OOD"], ["id_multi", "ood_single"])
    assert "### Metrics (ID Multi-View)" in md and "| OOD Single-View | 0.500 ± 0.100 | 0.500 ± 0.100 |" in md


def test_bad_settings_are_clear_errors(state_run, tmp_path):
    with pytest.raises(ValueError, match="allowed values"):
        eval_mod._main(_compose("eval", [f"run={state_run}", f"out={tmp_path}", "settings=[IID]"]))
    with pytest.raises(ValueError, match="allowed values"):
        eval_mod._main(_compose("eval", [f"run={state_run}", f"out={tmp_path}", "view_settings=[top]"]))


def test_bad_run_is_a_clear_error(tmp_path):
    torch.save({"model": {}}, tmp_path / "checkpoint.pt")
    with pytest.raises(ValueError, match="not a blockrl-train checkpoint"):
        load_run(tmp_path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_run(tmp_path / "nowhere")


@pytest.mark.slow
def test_image_run_end_to_end_with_view_settings_and_videos(tmp_path):
    """Real env with rendering + a random (untrained) block-slot SceneModel + EIT: train briefly, evaluate the
    four view settings on two env settings, write videos."""
    from omegaconf import OmegaConf

    import blockrl.cli.train as train_mod
    from blockrl.encoders.scene_model import build_scene_model

    enc = _compose("train", ["encoder=blockslot", "scale=tiny", f"out={tmp_path}"]).encoder
    build_scene_model(OmegaConf.to_container(enc, resolve=True)).save(tmp_path / "enc.pt")
    run = tmp_path / "rl"
    m = train_mod._main(_compose("train", [
        "encoder=blockslot", f"encoder.checkpoint={tmp_path / 'enc.pt'}", "policy=eit", "env.num_objects=1",
        "env.image_size=32", "scale=tiny", "frames=16", "env.horizon=4", "rl.eval_episodes=2", f"out={run}",
        "wandb=false", "progress=false"]))
    assert m["encoder"] == "image" and m["frames"] == 16
    res = eval_mod._main(_compose("eval", [f"run={run}", f"out={tmp_path / 'eval'}", "episodes=2", "seeds=1",
                                           "num_envs=2", "videos=1", "progress=false",
                                           "settings=[ID,OOD]"]))
    assert res["view_settings"] == ["id_multi", "ood_multi", "id_single", "ood_single"]
    assert set(res["summary"]["OOD"]) == set(res["view_settings"])
    assert len(list((tmp_path / "eval" / "videos").glob("*.gif"))) == 8
