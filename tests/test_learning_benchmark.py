"""benchmarks/learning_state_push.py's bookkeeping: the per-10k curve, the first hit, what follows it
(``after_target``), the resume command ``--hold-frames`` launches after a run stopped at its target, the flags that
start a task folder under blockrl-train's output guard, and a tiny benchmark run continued with ``--resume``."""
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
    assert s["to_level"] == {"0.5": {"frames": 20_000, "minutes": 20.0}, "0.7": {"frames": 20_000, "minutes": 20.0},
                             "0.8": {"frames": 20_000, "minutes": 20.0}, "0.9": {"frames": 20_000, "minutes": 20.0}}
    assert s["last_three"] == [0.92, 0.8, 0.96]
    assert bench.summarize(_evals([(10_000, 0.6)]), 0.9)["to_level"]["0.7"] is None
    missed = bench.summarize(evals, 0.99)
    assert missed["frames_to_target"] is None and missed["after_target"] is None


def test_hold_command_resumes_only_a_run_that_stopped_at_its_target(tmp_path):
    cmd = ["python", "-m", "blockrl.cli.train", "policy=mlp", "frames=100000", "rl.stop_success=0.9",
           "overwrite=true", "threads=1"]  # a replaced run: its hold resumes it, which overwrite=true would refuse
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


def _a_run(folder: Path, checkpoint: bool = True) -> dict:
    """A folder holding a blockrl-train run (its marker, and ``checkpoint.pt`` + ``metrics.json`` once it has
    them); returns every file's bytes."""
    folder.mkdir(parents=True)
    (folder / ".blockrl-run").write_text(json.dumps({"tool": "train"}))
    (folder / "train.csv").write_text("frames,eval/success_rate\n60,0.5\n")
    if checkpoint:
        (folder / "checkpoint.pt").write_bytes(b"weights")
        (folder / "metrics.json").write_text(json.dumps({"status": "done", "frames": 60}))
    return {p.name: p.read_bytes() for p in folder.iterdir()}


@pytest.mark.parametrize("held, resume, overwrite, flags", [
    (None, False, False, []), (None, True, False, []), (None, False, True, []),
    ("finished", False, False, None), ("finished", True, False, ["resume=true"]),
    ("finished", False, True, ["overwrite=true"]),
    ("started", True, False, ["overwrite=true"]),  # nothing to resume: it starts again
    ("started", False, False, None)])
def test_start_flags_are_what_blockrl_train_s_output_guard_accepts(tmp_path, held, resume, overwrite, flags):
    from blockrl.utils.errors import OutputError
    from blockrl.utils.io import guard_out

    run = tmp_path / "mlp-k1"
    if held:
        _a_run(run, checkpoint=held == "finished")
    assert bench.start_flags(run, resume, overwrite) == flags
    guard = lambda f: guard_out(run, "train", resume="resume=true" in f, overwrite="overwrite=true" in f,
                                resume_file="checkpoint.pt")
    if flags is None:
        with pytest.raises(OutputError, match="pass resume=true to continue it or overwrite=true"):
            guard([])
    else:
        guard(flags)  # blockrl-train starts with them
    if held == "started":
        with pytest.raises(OutputError, match="nothing to resume"):
            guard(["resume=true"])


def test_a_folder_holding_a_run_is_refused_before_anything_starts(tmp_path, capsys):
    before = _a_run(tmp_path / "mlp-k1")
    with pytest.raises(SystemExit, match=r"mlp-k1: already holds a blockrl-train run; pass --resume to continue, "
                                         r"--overwrite to replace"):
        bench.main(["--out", str(tmp_path), "--tasks", "mlp:1,eit:1", "--scale", "tiny"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mlp-k1"]  # no log, no JSON, no eit-k1
    assert {p.name: p.read_bytes() for p in (tmp_path / "mlp-k1").iterdir()} == before
    assert capsys.readouterr().out == ""
    with pytest.raises(SystemExit):
        bench.parse_args(["--resume", "--overwrite"])


@pytest.mark.slow
def test_a_tiny_benchmark_runs_and_resume_continues_its_run(tmp_path, capsys):
    """Two real blockrl-train processes (scale=tiny, one collection round each; about 30 s on a loaded 2-core
    machine): the second continues the first."""
    args = ["--out", str(tmp_path), "--tasks", "mlp:1", "--scale", "tiny", "--jobs", "1", "rl.eval_episodes=2"]
    first = bench.main([*args, "--frames", "60"])["mlp-k1"]
    assert (first["exit_code"], first["status"], first["frames"]) == (0, "done", 60), first
    assert "resume=true" not in first["command"] and [e["frames"] for e in first["evals"]] == [60]
    resumed = bench.main([*args, "--frames", "120", "--resume"])["mlp-k1"]
    assert (resumed["exit_code"], resumed["status"], resumed["frames"]) == (0, "done", 120), resumed
    assert "resume=true" in resumed["command"]
    assert [e["frames"] for e in resumed["evals"]] == [60, 120]  # the same train.csv, continued
    assert "resumed from" in (tmp_path / "mlp-k1.log").read_text()
    written = json.loads((tmp_path / "learning_state_push.json").read_text())
    assert written["mlp-k1"]["frames"] == 120 and json.loads(capsys.readouterr().out.splitlines()[-1]) == written
