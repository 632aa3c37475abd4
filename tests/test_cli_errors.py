"""Console commands under blockrl.utils.cli.hydra_main: a user error is one stderr line and exit code 2, nothing in
the output folder changes, and a failed start leaves no folder. Run as subprocesses, as a user runs them."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

PY = sys.executable


def _cli(*args, cwd=None, env=None, module="blockrl.cli.report"):
    res = subprocess.run([PY, "-m", module, *args], capture_output=True, text=True, cwd=cwd, timeout=120,
                         env={**os.environ, **(env or {})})
    return res.returncode, res.stdout, res.stderr


def _tool(tool, *args, **kw):
    """Another tool's command line through the wrapper's pre-flight (``python -m blockrl.utils.cli <tool>``)."""
    return _cli(tool, *args, module="blockrl.utils.cli", **kw)


def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def finished(tmp_path):
    """A run to report on and a finished report of it."""
    run = tmp_path / "rl"
    run.mkdir()
    (run / "metrics.json").write_text(json.dumps({"success": 1.0}))
    code, out, err = _cli(f"runs=[{run}]", f"out={tmp_path / 'rep'}")
    assert code == 0, err
    assert out.strip() == f"[blockrl-report] wrote {tmp_path / 'rep' / 'report.md'}" and err == ""
    return run, tmp_path / "rep"


def test_rerun_into_a_finished_run_is_refused_and_changes_nothing(finished):
    run, rep = finished
    before = _snapshot(rep)
    assert {".blockrl-run", "report.md", "metrics.json", ".hydra/config.yaml"} <= set(before)
    code, out, err = _cli(f"runs=[{run}]", f"out={rep}")
    assert code == 2 and out == ""
    assert err == (f"blockrl-report: error: out={rep} holds a finished blockrl-report run; pass overwrite=true to "
                   "replace it, or choose another out=\n")
    assert _snapshot(rep) == before


def test_overwrite_replaces_the_run_and_its_stale_files(finished):
    run, rep = finished
    (rep / "old-figure.png").write_bytes(b"stale")
    (run / "metrics.json").write_text(json.dumps({"success": 0.5}))
    code, _, err = _cli(f"runs=[{run}]", f"out={rep}", "overwrite=true")
    assert code == 0, err
    assert not (rep / "old-figure.png").exists()
    assert json.loads((rep / "metrics.json").read_text()) == {"rl": {"success": 0.5}}


def test_another_tools_run_is_never_overwritten(tmp_path, finished):
    run, rep = finished
    marker = json.dumps({"tool": "train"})
    (run / ".blockrl-run").write_text(marker)
    before = _snapshot(run)
    code, _, err = _cli(f"runs=[{run}]", f"out={run}", "overwrite=true")
    assert code == 2
    assert err == (f"blockrl-report: error: out={run} holds a blockrl-train run; blockrl-report does not write into "
                   "it: choose another out=\n")
    assert _snapshot(run) == before


def test_out_naming_a_file_is_refused(tmp_path, finished):
    run, rep = finished
    target = rep / "report.md"
    before = target.read_bytes()
    code, _, err = _cli(f"runs=[{run}]", f"out={target}")
    assert code == 2
    assert err == (f"blockrl-report: error: out={target} is a file, not a folder: give out= a folder (new or a run "
                   "of this tool)\n")
    assert target.read_bytes() == before


def test_bad_value_unknown_key_missing_out_and_bad_group_are_one_line(tmp_path, finished):
    run, _ = finished
    cases = [
        ((f"runs=[{run}]", f"out={tmp_path / 'a'}", "copy_figures=maybe"),
         "blockrl-report: error: copy_figures=maybe: must be true or false"),
        ((f"runs=[{run}]", f"out={tmp_path / 'a'}", "copy_figurs=true"),
         "blockrl-report: error: copy_figurs=true: unknown key: blockrl-report has no setting copy_figurs "
         "(did you mean copy_figures?)"),
        ((f"runs=[{run}]",),
         "blockrl-report: error: out is required: give out=..., the folder this command writes to, e.g. out=runs/x"),
        ((f"runs=[{run}]", f"out={tmp_path / 'a'}", "hydra/launcher=nope"),
         "blockrl-report: error: hydra/launcher=nope: no such option; allowed values are basic, joblib, local, slurm"),
        ((f"runs=[{tmp_path / 'missing'}]", f"out={tmp_path / 'a'}"),
         f"blockrl-report: error: runs=[{tmp_path / 'missing'}]: must be an existing folder or a non-empty list, "
         "each an existing folder"),
    ]
    for args, line in cases:
        code, out, err = _cli(*args, cwd=tmp_path)
        assert (code, out, err) == (2, "", line + "\n"), args
    assert not (tmp_path / "a").exists()


def test_a_failed_start_leaves_no_folder_and_debug_shows_the_traceback(tmp_path):
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "metrics.json").write_text("{oops")
    code, _, err = _cli(f"runs=[{bad}]", f"out={tmp_path / 'rep'}")
    assert code == 2 and err.startswith(f"blockrl-report: error: {bad / 'metrics.json'} is not valid JSON")
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "rep").exists()
    code, _, err = _cli(f"runs=[{bad}]", f"out={tmp_path / 'rep'}", env={"HYDRA_FULL_ERROR": "1"})
    assert code == 1 and "Traceback" in err and "RunFormatError" in err
    code, _, err = _cli(f"runs=[{bad}]", f"out={tmp_path / 'rep'}", "debug=true")
    assert code == 1 and "RunFormatError" in err and not err.startswith("blockrl-report: error:")
    assert not (tmp_path / "rep").exists()


def test_an_internal_error_keeps_its_traceback(tmp_path):
    code = ("import sys; from blockrl.utils.cli import hydra_main\n"
            "def job(cfg):\n    raise RuntimeError('a bug')\n"
            f"sys.argv = ['blockrl-report', 'runs=[{tmp_path}]', 'out={tmp_path / 'o'}']\n"
            "hydra_main('report', job)()\n")
    res = subprocess.run([PY, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 1
    assert "Traceback" in res.stderr and "RuntimeError: a bug" in res.stderr and "error: a bug" not in res.stderr


def test_stale_temporary_files_are_removed_on_the_next_start(tmp_path, finished):
    """A killed atomic write leaves ``.<name>.<random>.tmp``; the next start into that folder deletes it."""
    run, _ = finished
    out = tmp_path / "interrupted"
    (out / "figures").mkdir(parents=True)
    stale = [out / ".report.md.a1b2c3d4.tmp", out / "figures" / ".curve.png.Zz_9xY0q.tmp"]
    for p in stale:
        p.write_bytes(b"\0" * 1024)
    (out / "notes.tmp").write_text("mine")  # not an atomic writer's name: kept
    code, _, err = _cli(f"runs=[{run}]", f"out={out}")
    assert code == 0, err
    assert not any(p.exists() for p in stale) and (out / "notes.tmp").read_text() == "mine"


def test_train_command_line_errors_before_any_work(tmp_path):
    """Through the pre-flight of blockrl-train's config (the tool's module is not even imported)."""
    out = tmp_path / "rl"
    cases = [
        (("rl.batch_size=-3", f"out={out}"), "blockrl-train: error: rl.batch_size=-3: must be an integer > 0"),
        (("rl.batch_size=abc", f"out={out}"), "blockrl-train: error: rl.batch_size=abc: must be an integer > 0"),
        (("policy=foo", f"out={out}"), "blockrl-train: error: policy=foo: no such option; allowed values are bt, "
                                       "eit, mlp"),
        (("rl.batchsize=3", f"out={out}"), "blockrl-train: error: rl.batchsize=3: unknown key: blockrl-train has no "
                                           "setting rl.batchsize (did you mean rl.batch_size?)"),
        (("resume=true", f"out={out}"), f"blockrl-train: error: resume=true but out={out} does not exist: nothing "
                                        "to resume (drop resume=true to start a run)"),
    ]
    for args, line in cases:
        assert _tool("train", *args) == (2, "", line + "\n"), args
    assert not out.exists()


def test_train_into_a_started_or_finished_run_needs_resume_or_overwrite(tmp_path):
    run = tmp_path / "rl"
    run.mkdir()
    (run / ".blockrl-run").write_text(json.dumps({"tool": "train"}))
    (run / "train.csv").write_text("step\n1\n")
    before = _snapshot(run)
    code, _, err = _tool("train", f"out={run}")
    assert code == 2 and err == (f"blockrl-train: error: out={run} holds a started blockrl-train run; pass "
                                 "resume=true to continue it or overwrite=true to replace it, or choose another out=\n")
    code, _, err = _tool("train", f"out={run}", "resume=true")
    assert code == 2 and err == (f"blockrl-train: error: resume=true but out={run} has no checkpoint.pt: nothing to "
                                 "resume (drop resume=true to start a run)\n")
    (run / "metrics.json").write_text("{}")
    code, _, err = _tool("eval", f"run={run}", f"out={run}", "overwrite=true")
    assert code == 2 and "holds a blockrl-train run; blockrl-eval does not write into it" in err
    before["metrics.json"] = b"{}"
    assert _snapshot(run) == before


def test_help_answers_without_importing_torch():
    code = ("import atexit, sys\n"
            "atexit.register(lambda: print('TORCH', 'torch' in sys.modules))\n"
            "from blockrl.utils.cli import train\nsys.argv = ['blockrl-train', '--help']\ntrain()\n")
    res = subprocess.run([PY, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "== Configuration groups ==" in res.stdout and "policy: bt, eit, mlp" in res.stdout
    assert res.stdout.strip().splitlines()[-1] == "TORCH False"


def test_under_torchrun_only_rank_0_guards_the_output_folder(tmp_path, monkeypatch):
    """Both ranks start at once: rank 1 must not refuse the folder rank 0's marker has just made a started run."""
    from blockrl.utils.cli import _guard
    from blockrl.utils.errors import UserError
    from blockrl.utils.io import write_marker

    cfg = {"out": str(tmp_path)}
    write_marker(tmp_path, "pretrain", argv=["blockrl-pretrain"])
    (tmp_path / "pretrain.log").write_text("")
    monkeypatch.setenv("RANK", "0")
    with pytest.raises(UserError, match="holds a started blockrl-pretrain run"):
        _guard(cfg, "pretrain")
    monkeypatch.setenv("RANK", "1")
    assert _guard(cfg, "pretrain")["out"] == tmp_path
