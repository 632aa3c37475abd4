"""benchmarks/learning_state_push.py's bookkeeping: the per-10k curve, the first hit, what follows it
(``after_target``), and the resume command ``--hold-frames`` launches after a run stopped at its target."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
from hydra.core.override_parser.overrides_parser import OverridesParser

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "learning_state_push.py"
_spec = importlib.util.spec_from_file_location("learning_state_push", _PATH)
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def _evals(pairs):
    return [{"frames": f, "minutes": f / 1000, "success_rate": s, "avg_obj_dist": 0.05} for f, s in pairs]


def test_summary_finds_the_first_hit_and_what_comes_after_it():
    evals = _evals([(10_000, 0.2), (20_000, 0.92), (25_000, 0.8), (30_000, 0.96)])
    s = bench.summarize(evals, 0.9)
    assert s["frames_to_target"] == 20_000 and s["minutes_to_target"] == 20.0
    assert s["success_per_10k"] == {"10000": 0.2, "20000": 0.92, "30000": 0.96}
    assert s["final_success"] == 0.96 and s["best_success"] == 0.96
    assert s["after_target"] == {"evals": 2, "min_success": 0.8, "mean_success": 0.88}
    missed = bench.summarize(evals, 0.99)
    assert missed["frames_to_target"] is None and missed["after_target"] is None


def test_hold_command_resumes_only_a_run_that_stopped_at_its_target(tmp_path):
    cmd = ["python", "-m", "blockrl.cli.train", "policy=mlp", "frames=100000", "rl.stop_success=0.9",
           "resume=false", "threads=1"]
    (tmp_path / "metrics.json").write_text(json.dumps({"status": "reached eval success 0.922 >= 0.9",
                                                       "frames": 60_000}))
    hold = bench.hold_command(tmp_path, cmd, 30_000)
    assert hold == ["python", "-m", "blockrl.cli.train", "policy=mlp", "threads=1", "frames=90000",
                    "rl.stop_success=null", "resume=true"]
    assert bench.hold_command(tmp_path, cmd, 0) is None
    (tmp_path / "metrics.json").write_text(json.dumps({"status": "time limit (80.0 min)", "frames": 60_000}))
    assert bench.hold_command(tmp_path, cmd, 30_000) is None


def test_bad_task_spec_names_the_item():
    with pytest.raises(SystemExit, match="'sac:1'"):
        bench.parse_tasks("mlp:1,sac:1")


def test_task_options_become_that_runs_policy_overrides():
    tasks = bench.parse_tasks("mlp:1, eit:2:critic_form=per_object:actor_objects=1")
    assert tasks == [bench.Task("mlp", 1), bench.Task("eit", 2, ("critic_form=per_object", "actor_objects=1"))]
    assert [t.name for t in tasks] == ["mlp-k1", "eit-k2-critic_form-per_object-actor_objects-1"]
    odd = bench.parse_tasks("bt:2:matcher=scipy:slot_tokens=[all]")[0]
    for t in (*tasks, odd):  # each name must survive Hydra's out= override (a '=' or '[' in it would not parse)
        parsed = OverridesParser.create().parse_overrides([f"out=/runs/{t.name}"])
        assert parsed[0].value() == f"/runs/{t.name}"
    for bad in ("eit", "eit:two", "eit:2:per_object", "eit:2:=x"):
        with pytest.raises(SystemExit, match=repr(bad)):
            bench.parse_tasks(bad)
