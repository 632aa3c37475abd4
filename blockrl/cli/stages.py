"""Staged pipelines of console commands (``blockrl-quickstart``, ``blockrl-study``): each stage is the command a user
would type, with its output in its own folder; rerunning the pipeline continues where it stopped.

Rerunning is safe under each tool's output guard (:func:`stage_command`): a finished stage (its ``metrics.json``)
is skipped; an interrupted one whose folder holds the tool's checkpoint is continued with ``resume=true``; one that
left only start-up files (or a failed start) is started again with ``overwrite=true``; a dataset resumes by
rerunning its own command. The report is rebuilt every time.
"""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from tqdm import tqdm

from blockrl.utils.cli import RESUME_FILE, SELF_GUARDED
from blockrl.utils.io import write_metrics


def _script(name: str) -> str:
    """The console script beside this interpreter (the venv's), else the one on PATH."""
    local = Path(sys.executable).parent / name
    return str(local) if local.exists() else name


def stage_out(argv: list[str]) -> Path:
    return Path(next(a.split("=", 1)[1] for a in argv if a.startswith("out=")))


def stage_command(argv: list[str]) -> list[str] | None:
    """The command that continues a stage from what its folder holds, or ``None`` when it is finished.

    - ``metrics.json`` there: finished, ``None``.
    - nothing there (or the tool guards its own folder and resumes by rerunning, as ``blockrl-generate``): ``argv``.
    - the tool's resume file (``checkpoint.pt`` for train and pretrain): interrupted, ``argv + resume=true``.
    - anything else (start-up files, a start that died): ``argv + overwrite=true``, a fresh start.
    A ``resume=`` or ``overwrite=`` already in ``argv`` (from ``stage_overrides``) is the user's choice and kept.
    """
    out = stage_out(argv)
    if (out / "metrics.json").is_file():
        return None
    tool = argv[0].removeprefix("blockrl-")
    if tool in SELF_GUARDED or not out.is_dir() or not any(out.iterdir()):
        return list(argv)
    if any(a.split("=", 1)[0].lstrip("+") in ("resume", "overwrite") for a in argv[1:]):
        return list(argv)
    resume_file = RESUME_FILE.get(tool)
    if resume_file is not None and (out / resume_file).is_file():
        return [*argv, "resume=true"]
    return [*argv, "overwrite=true"]


def _failed(prog: str, name: str, code: int, where: Path) -> SystemExit:
    return SystemExit(f"{prog} stage {name!r} failed (exit {code}); its output is in {where}. "
                      "Fix it and rerun the same command: finished stages are kept.")


def run_stage(prog: str, name: str, argv: list[str], where: Path) -> float:
    """Run one stage's console command (echoed first); its wall seconds. A failure stops the pipeline."""
    tqdm.write(f"{prog} {name}: {' '.join(argv)}")
    t0 = time.perf_counter()
    res = subprocess.run([_script(argv[0]), *argv[1:]])
    if res.returncode != 0:
        raise _failed(prog, name, res.returncode, where)
    return round(time.perf_counter() - t0, 1)


class Background:
    """A stage running beside the others (its own process, on the machine's other core); its console output
    goes to ``log``. :meth:`wait` returns its wall seconds, or stops the pipeline if it failed."""

    def __init__(self, prog: str, name: str, argv: list[str], log: Path) -> None:
        self.prog, self.name, self.where, self.log = prog, name, stage_out(argv), log
        tqdm.write(f"{prog} {name} (beside the next stages; its output: {log}): {' '.join(argv)}")
        self.t0 = time.perf_counter()
        self.file = open(log, "w")
        self.proc = subprocess.Popen([_script(argv[0]), *argv[1:]], stdout=self.file, stderr=subprocess.STDOUT)

    def wait(self) -> float:
        code = self.proc.wait()
        self.file.close()
        if code != 0:
            raise _failed(self.prog, self.name, code, self.where)
        return round(time.perf_counter() - self.t0, 1)


def _run_plan(prog: str, out: Path, plan, beside: dict, timings: dict, running: dict, desc: str) -> None:
    for name, argv in tqdm(plan, desc=desc, unit="stage"):
        for early in [e for e, needed_by in beside.items() if needed_by == name and e in running]:
            timings[early] = running.pop(early).wait()
        command = stage_command(argv)
        if command is None:
            timings[name] = "done earlier"
            continue
        if name in beside:
            running[name] = Background(prog, name, command, out / f"{name}.log")
            continue
        timings[name] = run_stage(prog, name, command, stage_out(command))
    for name in list(running):
        timings[name] = running.pop(name).wait()


def run_stages(prog: str, out: Path, plan: list[tuple[str, list[str]]], report: list[str], desc: str,
               beside: dict[str, str] | None = None) -> dict:
    """Every stage of ``plan`` that is not finished, then the ``report`` command; writes ``out/metrics.json``
    (each stage's wall seconds, or ``"done earlier"``) and prints one closing line.

    ``beside`` maps a stage to the later stage that needs it: that stage starts in its own process and runs beside
    the stages in between (2 cores: e.g. state RL beside the image chain), awaited before the one that needs it.
    A failed or interrupted pipeline stops the stages running beside it."""
    timings: dict[str, float | str] = {}
    running: dict[str, Background] = {}
    try:
        _run_plan(prog, out, plan, beside or {}, timings, running, desc)
    except BaseException:
        for stage in running.values():
            stage.proc.terminate()
        raise
    report_dir = stage_out(report)
    timings["report"] = run_stage(prog, "report", report, report_dir)
    metrics = {"stage_seconds": timings, "report": str(report_dir / "report.md")}
    write_metrics(out, metrics)
    print(f"{prog} done: the report is {report_dir / 'report.md'}")
    return metrics
