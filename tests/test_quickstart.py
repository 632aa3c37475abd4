"""blockrl-quickstart's stage logic: which command each stage's folder state produces, that the output guard of
the real tool accepts that command, and the loop (skip, rerun, report, one closing line) with the stages faked."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from blockrl.cli import quickstart
from blockrl.cli import stages as pipeline
from blockrl.cli.quickstart import report_command, stage_command, stages
from blockrl.utils.cli import _preflight
from blockrl.utils.errors import UserError
from blockrl.utils.io import MARKER, guard_out, write_marker

CONF = str(Path(quickstart.__file__).resolve().parents[1] / "conf")


def _plan(out: Path, overrides=()) -> dict[str, list[str]]:
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("quickstart", overrides=[f"out={out}", *overrides])
    return dict(stages(cfg, out))


def _started(path: Path, tool: str, *files: str) -> Path:
    """A folder as ``tool`` leaves it when killed: its marker, Hydra's start-up files, and ``files``."""
    (path / ".hydra").mkdir(parents=True)
    (path / ".hydra" / "config.yaml").write_text("out: x\n")
    (path / f"{tool}.log").write_text("")
    write_marker(path, tool, argv=[f"blockrl-{tool}"])
    for f in files:
        (path / f).write_bytes(b"state")
    return path


def test_missing_folder_runs_the_plain_command(tmp_path):
    plan = _plan(tmp_path)
    for name, argv in plan.items():
        assert stage_command(argv) == argv, name


def test_finished_stage_is_skipped(tmp_path):
    plan = _plan(tmp_path)
    _started(tmp_path / "rl-state", "train", "checkpoint.pt", "metrics.json")
    assert stage_command(plan["train_state"]) is None
    assert stage_command(plan["train_image"]) == plan["train_image"]


@pytest.mark.parametrize("name, tool", [("train_state", "train"), ("pretrain", "pretrain")])
def test_interrupted_stage_with_a_checkpoint_resumes(tmp_path, name, tool):
    argv = _plan(tmp_path)[name]
    out = _started(Path(next(a[4:] for a in argv if a.startswith("out="))), tool, "checkpoint.pt")
    assert stage_command(argv) == [*argv, "resume=true"]
    guard_out(out, tool, resume=True, resume_file="checkpoint.pt")  # the tool's guard accepts it ...
    assert (out / "checkpoint.pt").read_bytes() == b"state"  # ... and keeps the run
    with pytest.raises(UserError, match="holds a started blockrl-"):
        guard_out(out, tool, resume_file="checkpoint.pt")  # the plain command is refused


@pytest.mark.parametrize("name, tool, folder", [("train_state", "train", "rl-state"),
                                                ("analyze", "analyze", "analysis"),
                                                ("eval_image", "eval", "rl-image/eval")])
def test_stage_with_only_start_up_files_starts_again_with_overwrite(tmp_path, name, tool, folder):
    argv = _plan(tmp_path)[name]
    out = _started(tmp_path / folder, tool)
    assert stage_command(argv) == [*argv, "overwrite=true"]
    guard_out(out, tool, overwrite=True, keep=(".hydra", f"{tool}.log"))
    assert sorted(p.name for p in out.iterdir()) == [".hydra", f"{tool}.log"]  # the marker went with the run


def test_analysis_folder_never_resumes(tmp_path):
    """Only train and pretrain continue a checkpoint; a stray checkpoint.pt elsewhere is a fresh start."""
    argv = _plan(tmp_path)["analyze"]
    _started(tmp_path / "analysis", "analyze", "checkpoint.pt")
    assert stage_command(argv) == [*argv, "overwrite=true"]


def test_dataset_resumes_by_its_own_command(tmp_path):
    """blockrl-generate guards its folder itself and continues a partial dataset when rerun unchanged."""
    argv = _plan(tmp_path)["generate"]
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "train").mkdir()
    (tmp_path / "data" / ".hydra").mkdir()
    assert stage_command(argv) == argv


def test_a_users_resume_or_overwrite_override_is_kept(tmp_path):
    plan = _plan(tmp_path, ["stage_overrides.train_state=['overwrite=true']"])
    _started(tmp_path / "rl-state", "train", "checkpoint.pt")
    assert stage_command(plan["train_state"]) == plan["train_state"]
    assert plan["train_state"].count("overwrite=true") == 1 and "resume=true" not in plan["train_state"]


def test_the_tools_own_preflight_accepts_each_command(tmp_path):
    """End to end through blockrl-train's pre-flight (compose, validate, guard) for each folder state."""
    argv = _plan(tmp_path)["train_state"]
    out = tmp_path / "rl-state"
    with pytest.raises(UserError, match="nothing to resume"):
        _preflight("train", "train", [*argv[1:], "resume=true"])  # why a fresh folder gets no flag
    assert _preflight("train", "train", stage_command(argv)[1:])["out"] == out
    _started(out, "train")
    assert _preflight("train", "train", stage_command(argv)[1:])["out"] == out
    (out / "checkpoint.pt").write_bytes(b"state")
    cmd = stage_command(argv)
    assert cmd[-1] == "resume=true" and _preflight("train", "train", cmd[1:])["out"] == out


def test_report_is_rebuilt_over_an_earlier_one(tmp_path):
    cmd = report_command(tmp_path)
    assert cmd[0] == "blockrl-report" and cmd[-1] == "overwrite=true"
    assert f"out={tmp_path / 'report'}" in cmd
    runs = next(a for a in cmd if a.startswith("runs="))
    assert runs == "runs=[{}]".format(",".join(str(tmp_path / p) for p in
                                                ("encoder", "analysis", "rl-state/eval", "rl-image/eval")))
    _started(tmp_path / "report", "report", "metrics.json", "report.md")
    with pytest.raises(UserError, match="holds a finished blockrl-report run; pass overwrite=true"):
        guard_out(tmp_path / "report", "report")  # the plain command is refused the second time
    guard_out(tmp_path / "report", "report", overwrite=True, keep=(".hydra", "report.log"))
    assert sorted(p.name for p in (tmp_path / "report").iterdir()) == [".hydra", "report.log"]


def _fake_stages(monkeypatch, calls: list[list[str]], fail: str | None = None):
    """subprocess.run replaced: record the command, write the stage's metrics.json (or fail the one named)."""
    def run(cmd, **kwargs):
        calls.append(cmd)
        out = Path(next(a[4:] for a in cmd if a.startswith("out=")))
        if fail is not None and Path(cmd[0]).name == fail:
            return subprocess.CompletedProcess(cmd, 2)
        out.mkdir(parents=True, exist_ok=True)
        (out / "metrics.json").write_text("{}")
        return subprocess.CompletedProcess(cmd, 0)
    class Popen:  # a stage run beside the others: the same fake, its exit code read at wait()
        def __init__(self, cmd, **kwargs):
            self.code = run(cmd).returncode

        def wait(self):
            return self.code

        def terminate(self):
            pass

    monkeypatch.setattr(pipeline.subprocess, "run", run)
    monkeypatch.setattr(pipeline.subprocess, "Popen", Popen)
    monkeypatch.setattr(pipeline, "_script", lambda name: f"/bin/{name}")


def _cfg(out: Path):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("quickstart", overrides=[f"out={out}"])


def test_rerun_skips_finished_stages_and_rebuilds_the_report(tmp_path, monkeypatch, capsys):
    calls: list[list[str]] = []
    _fake_stages(monkeypatch, calls)
    first = quickstart.run_quickstart(_cfg(tmp_path))
    closing = f"[blockrl-quickstart] done: the report is {tmp_path / 'report' / 'report.md'}"
    lines = capsys.readouterr().out.splitlines()
    assert lines[-1] == closing and lines.count(closing) == 1 and len(lines) == 9  # 8 commands echoed, 1 closing
    assert [Path(c[0]).name for c in calls] == ["blockrl-train", "blockrl-generate", "blockrl-pretrain",
                                               "blockrl-analyze", "blockrl-train", "blockrl-eval", "blockrl-eval",
                                               "blockrl-report"]
    assert [c[1:] for c in calls[:-1]] == [a[1:] for a in _plan(tmp_path).values()]  # no flag on a fresh run
    assert all(isinstance(s, float) for s in first["stage_seconds"].values())
    calls.clear()
    second = quickstart.run_quickstart(_cfg(tmp_path))
    assert calls == [["/bin/blockrl-report", *report_command(tmp_path)[1:]]]
    assert set(second["stage_seconds"]) == {*_plan(tmp_path), "report"}
    assert [s for k, s in second["stage_seconds"].items() if k != "report"] == ["done earlier"] * 7
    assert json.loads((tmp_path / "metrics.json").read_text())["report"] == str(tmp_path / "report" / "report.md")
    assert capsys.readouterr().out.splitlines() == ["[blockrl-quickstart] report: "
                                                    f"{' '.join(report_command(tmp_path))}", closing]


def test_a_failed_stage_stops_the_quickstart_with_where_to_look(tmp_path, monkeypatch):
    calls: list[list[str]] = []
    _fake_stages(monkeypatch, calls, fail="blockrl-analyze")
    with pytest.raises(SystemExit, match=r"stage 'analyze' failed \(exit 2\); its output is in "
                                         + str(tmp_path / "analysis")):
        quickstart.run_quickstart(_cfg(tmp_path))
    assert Path(calls[-1][0]).name == "blockrl-analyze" and not (tmp_path / "metrics.json").exists()


def _sh(script: str, out: Path) -> list[str]:
    return ["sh", "-c", script, f"out={out}"]  # sh's $0 is the out= argument: the stage runner's folder


def test_a_stage_run_beside_the_others_is_awaited_by_the_one_that_needs_it_and_its_failure_stops_there(tmp_path):
    plan = [("early", _sh("sleep 0.2; exit 4", tmp_path / "a")), ("middle", _sh("exit 0", tmp_path / "b")),
            ("needs", _sh("exit 0", tmp_path / "c"))]
    with pytest.raises(SystemExit, match=r"stage 'early' failed \(exit 4\)"):
        pipeline.run_stages("[t]", tmp_path, plan, _sh("exit 0", tmp_path / "r"), "t", beside={"early": "needs"})
    assert (tmp_path / "early.log").is_file() and not (tmp_path / "metrics.json").exists()


def test_a_failing_stage_stops_the_stage_running_beside_it(tmp_path, monkeypatch):
    started = []
    real = pipeline.Background.__init__

    def spy(self, *args, **kwargs):
        real(self, *args, **kwargs)
        started.append(self.proc)

    monkeypatch.setattr(pipeline.Background, "__init__", spy)
    plan = [("early", _sh("sleep 30", tmp_path / "a")), ("bad", _sh("exit 3", tmp_path / "b")),
            ("needs", _sh("exit 0", tmp_path / "c"))]
    with pytest.raises(SystemExit, match=r"stage 'bad' failed \(exit 3\)"):
        pipeline.run_stages("[t]", tmp_path, plan, _sh("exit 0", tmp_path / "r"), "t", beside={"early": "needs"})
    assert started[0].wait(timeout=5) != 0  # terminated, not left running for 30 s
