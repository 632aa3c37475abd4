"""blockrl-study: the CPU-scale study's stages (which commands, in which order, wired to which folders), that each
RL command composes and validates in the real tool, and the resumable loop with the stages faked."""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from blockrl.cli import stages as pipeline
from blockrl.cli import study
from blockrl.utils.cli import _preflight
from blockrl.utils.errors import ConfigError

CONF = str(Path(study.__file__).resolve().parents[1] / "conf")


def _cfg(out: Path, *overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("study", overrides=[f"out={out}", *overrides])


def _args(argv: list[str]) -> dict[str, str]:
    return dict(a.split("=", 1) for a in argv[1:])


def test_the_study_pretrains_each_encoder_once_and_wires_every_row_to_its_own(tmp_path):
    plan = dict(study.stages(_cfg(tmp_path), tmp_path))
    rows, seeds = ["ours_bt", "ours_eit", "osrt_eit", "state_bt"], [0, 1]
    assert list(plan) == ["generate", "pretrain_blockslot", "analyze_blockslot", "pretrain_osrt", "analyze_osrt",
                          *(f"train_{r}_s{s}" for r in rows for s in seeds), *(f"eval_{r}" for r in rows)]
    assert _args(plan["generate"]) == {"dataset": "franka3d", "out": str(tmp_path / "data"), "seed": "0",
                                       "scale": "cpu", "wandb": "false"}
    assert _args(plan["pretrain_osrt"])["encoder"] == "osrt" and _args(plan["pretrain_osrt"])["steps"] == "6000"
    bt = _args(plan["train_ours_bt_s1"])
    assert bt["experiment"] == "ours_bt" and bt["seed"] == "1" and bt["env.num_objects"] == "1"
    assert bt["encoder.checkpoint"] == str(tmp_path / "encoder-blockslot" / "checkpoint.pt")
    assert bt["encoder.layout"] == str(tmp_path / "analysis-blockslot")
    assert _args(plan["train_osrt_eit_s0"])["encoder.checkpoint"] == str(tmp_path / "encoder-osrt" / "checkpoint.pt")
    assert not any(k.startswith("encoder.") for k in _args(plan["train_state_bt_s0"]))
    assert _args(plan["eval_ours_bt"])["run"] == f"[{tmp_path / 'rl' / 'ours_bt-s0'},{tmp_path / 'rl' / 'ours_bt-s1'}]"
    report = _args(study.report_command(_cfg(tmp_path), tmp_path))
    assert report["runs"].count("encoder-") == 2 and report["runs"].count(str(tmp_path / "eval")) == 4


def test_only_the_encoders_the_rows_need_are_pretrained(tmp_path):
    plan = dict(study.stages(_cfg(tmp_path, "rows=[state_bt]", "seeds=[3]", "num_objects=2"), tmp_path))
    assert list(plan) == ["generate", "train_state_bt_s3", "eval_state_bt"]
    assert _args(plan["train_state_bt_s3"])["env.num_objects"] == "2"
    with pytest.raises(ConfigError, match=r"rows use encoder\(s\) \['setlatent'\] without pretrain_steps"):
        study.stages(_cfg(tmp_path, "rows=[setlatent_mlp]"), tmp_path)
    with pytest.raises(ConfigError, match=r"rows: no experiment preset 'ours_gru'"):
        study.stages(_cfg(tmp_path, "rows=[ours_gru]"), tmp_path)


def test_each_rl_command_passes_blockrl_train_s_own_preflight(tmp_path):
    """The presets, the scale and the overrides compose and validate in the real tool (with the checkpoints the
    earlier stages would have written in place)."""
    plan = study.stages(_cfg(tmp_path), tmp_path)
    for enc in ("blockslot", "osrt"):
        (tmp_path / f"encoder-{enc}").mkdir()
        (tmp_path / f"encoder-{enc}" / "checkpoint.pt").write_bytes(b"ckpt")
        (tmp_path / f"analysis-{enc}").mkdir()
    for name, argv in plan:
        if name.startswith("train_"):
            assert _preflight("train", "train", argv[1:])["out"] == Path(_args(argv)["out"])


def test_a_rerun_skips_finished_stages_and_rebuilds_the_report(tmp_path, monkeypatch, capsys):
    calls: list[list[str]] = []

    def run(cmd, **kwargs):
        calls.append(cmd)
        out = Path(next(a[4:] for a in cmd if a.startswith("out=")))
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text("{}")
        return subprocess.CompletedProcess(cmd, 0)

    monkeypatch.setattr(pipeline.subprocess, "run", run)
    monkeypatch.setattr(pipeline, "_script", lambda name: f"/bin/{name}")
    cfg = _cfg(tmp_path, "rows=[state_bt]", "seeds=[0]")
    study.run_study(cfg)
    assert [Path(c[0]).name for c in calls] == ["blockrl-generate", "blockrl-train", "blockrl-eval", "blockrl-report"]
    calls.clear()
    second = study.run_study(cfg)
    assert [Path(c[0]).name for c in calls] == ["blockrl-report"]
    assert second["stage_seconds"]["train_state_bt_s0"] == "done earlier"
    assert capsys.readouterr().out.splitlines()[-1] == f"[blockrl-study] done: the report is {tmp_path / 'report' / 'report.md'}"
