"""``blockrl-quickstart``: the whole blockrl chain at ``scale=tiny``, as a user would run it by hand.

Every stage calls the same console entry point a user would (so the quickstart also proves those commands work),
with its output in ``out/<stage>``; no stage writes into another's folder (the image RL stage reads the encoder
checkpoint from ``out/encoder`` and the layout the analysis found from ``out/analysis/layout.json``).

Rerunning the same command continues an interrupted quickstart, under each tool's output guard
(:func:`stage_command`): a finished stage (its ``metrics.json``) is skipped; an interrupted one whose folder holds
the tool's checkpoint is continued with ``resume=true``; one that left only start-up files (or a failed start) is
started again with ``overwrite=true``; the dataset resumes by rerunning its own command. The report is rebuilt
every time (``overwrite=true``). ``out/metrics.json`` records each stage's wall time and the report's location.
"""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from omegaconf import DictConfig
from tqdm import tqdm

from blockrl.utils.cli import RESUME_FILE, SELF_GUARDED
from blockrl.utils.io import prepare_out, write_metrics

NAME = "[blockrl-quickstart]"


def _script(name: str) -> str:
    """The console script beside this interpreter (the venv's), else the one on PATH."""
    local = Path(sys.executable).parent / name
    return str(local) if local.exists() else name


def stages(cfg: DictConfig, out: Path) -> list[tuple[str, list[str]]]:
    """Each stage's name and its command line as a user would type it (before :func:`stage_command`)."""
    common = [f"scale={cfg.scale}", f"seed={cfg.seed}", f"wandb={str(cfg.wandb).lower()}"]
    data, enc = out / "data", out / "encoder"
    ov = cfg.stage_overrides
    return [
        ("generate", ["blockrl-generate", f"dataset={cfg.dataset}", f"out={data}", *common, *ov.generate]),
        ("pretrain", ["blockrl-pretrain", f"encoder={cfg.encoder}", f"data={data}", f"steps={cfg.pretrain_steps}",
                      f"out={enc}", *common, *ov.pretrain]),
        ("analyze", ["blockrl-analyze", f"checkpoint={enc / 'checkpoint.pt'}", f"data={data}",
                     f"out={out / 'analysis'}", *common, *ov.analyze]),
        ("train_state", ["blockrl-train", "encoder=state", f"policy={cfg.policy}", "env.num_objects=1",
                         f"frames={cfg.state_frames}", f"out={out / 'rl-state'}", *common, *ov.train_state]),
        ("train_image", ["blockrl-train", f"encoder={cfg.encoder}", f"encoder.checkpoint={enc / 'checkpoint.pt'}",
                         f"encoder.layout={out / 'analysis'}", f"policy={cfg.policy}", "env.num_objects=1",
                         f"frames={cfg.image_frames}", f"out={out / 'rl-image'}", *common, *ov.train_image]),
        ("eval_state", ["blockrl-eval", f"run={out / 'rl-state'}", f"out={out / 'rl-state' / 'eval'}",
                        f"episodes={cfg.eval_episodes}", f"seeds={cfg.eval_seeds}", *common, *ov.eval_state]),
        ("eval_image", ["blockrl-eval", f"run={out / 'rl-image'}", f"out={out / 'rl-image' / 'eval'}",
                        f"episodes={cfg.eval_episodes}", f"seeds={cfg.eval_seeds}", *common, *ov.eval_image]),
    ]


def report_command(out: Path) -> list[str]:
    """The report over the encoder, the analysis and both evaluation grids; rebuilt on every run."""
    runs = [out / "encoder", out / "analysis", out / "rl-state" / "eval", out / "rl-image" / "eval"]
    return ["blockrl-report", f"runs=[{','.join(map(str, runs))}]", f"out={out / 'report'}", "overwrite=true"]


def _stage_out(argv: list[str]) -> Path:
    return Path(next(a.split("=", 1)[1] for a in argv if a.startswith("out=")))


def stage_command(argv: list[str]) -> list[str] | None:
    """The command that continues a stage from what its folder holds, or ``None`` when it is finished.

    - ``metrics.json`` there: finished, ``None``.
    - nothing there (or the tool guards its own folder and resumes by rerunning, as ``blockrl-generate``): ``argv``.
    - the tool's resume file (``checkpoint.pt`` for train and pretrain): interrupted, ``argv + resume=true``.
    - anything else (start-up files, a start that died): ``argv + overwrite=true``, a fresh start.
    A ``resume=`` or ``overwrite=`` already in ``argv`` (from ``stage_overrides``) is the user's choice and kept.
    """
    out = _stage_out(argv)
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


def _run(name: str, argv: list[str], where: Path) -> float:
    """Run one stage's console command (echoed first); its wall seconds. A failure stops the quickstart."""
    tqdm.write(f"{NAME} {name}: {' '.join(argv)}")
    t0 = time.perf_counter()
    res = subprocess.run([_script(argv[0]), *argv[1:]])
    if res.returncode != 0:
        raise SystemExit(f"{NAME} stage {name!r} failed (exit {res.returncode}); its output is in {where}. "
                         "Fix it and rerun the same command: finished stages are kept.")
    return round(time.perf_counter() - t0, 1)


def run_quickstart(cfg: DictConfig) -> dict:
    out = prepare_out(cfg.out)
    timings: dict[str, float | str] = {}
    for name, argv in tqdm(stages(cfg, out), desc="quickstart", unit="stage"):
        command = stage_command(argv)
        if command is None:
            timings[name] = "done earlier"
            continue
        timings[name] = _run(name, command, _stage_out(command))
    report = out / "report"
    timings["report"] = _run("report", report_command(out), report)
    metrics = {"stage_seconds": timings, "report": str(report / "report.md")}
    write_metrics(out, metrics)
    print(f"{NAME} done: the report is {report / 'report.md'}")
    return metrics


def job(cfg: DictConfig) -> None:
    run_quickstart(cfg)


from blockrl.utils.cli import hydra_main  # noqa: E402

main = hydra_main("quickstart", job)

if __name__ == "__main__":
    main()
