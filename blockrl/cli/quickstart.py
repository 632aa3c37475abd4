"""``blockrl-quickstart``: the whole blockrl chain at ``scale=tiny``, as a user would run it by hand.

Every stage calls the same console entry point a user would (so the quickstart also proves those commands work),
with its output in ``out/<stage>``; no stage writes into another's folder (the image RL stage reads the encoder
checkpoint from ``out/encoder`` and the layout the analysis found from ``out/analysis/layout.json``). Stages whose
``metrics.json`` already exists are skipped, so rerunning after an interruption continues. ``out/metrics.json`` records each stage's wall time and the report's location.
"""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

from omegaconf import DictConfig
from tqdm import tqdm

from blockrl.utils.io import prepare_out, write_metrics


def _script(name: str) -> str:
    """The console script beside this interpreter (the venv's), else the one on PATH."""
    local = Path(sys.executable).parent / name
    return str(local) if local.exists() else name


def stages(cfg: DictConfig, out: Path) -> list[tuple[str, list[str]]]:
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
                         f"encoder.layout={out / 'analysis'}", f"policy={cfg.policy}", "env.num_objects=1", f"frames={cfg.image_frames}",
                         f"out={out / 'rl-image'}", *common, *ov.train_image]),
        ("eval_state", ["blockrl-eval", f"run={out / 'rl-state'}", f"out={out / 'rl-state' / 'eval'}",
                        f"episodes={cfg.eval_episodes}", f"seeds={cfg.eval_seeds}", *common, *ov.eval_state]),
        ("eval_image", ["blockrl-eval", f"run={out / 'rl-image'}", f"out={out / 'rl-image' / 'eval'}",
                        f"episodes={cfg.eval_episodes}", f"seeds={cfg.eval_seeds}", *common, *ov.eval_image]),
    ]


def _stage_out(argv: list[str]) -> Path:
    return Path(next(a.split("=", 1)[1] for a in argv if a.startswith("out=")))


def run_quickstart(cfg: DictConfig) -> dict:
    out = prepare_out(cfg.out)
    timings: dict[str, float | str] = {}
    plan = stages(cfg, out)
    for name, argv in tqdm(plan, desc="quickstart", unit="stage"):
        stage_out = _stage_out(argv)
        if (stage_out / "metrics.json").is_file():
            timings[name] = "done earlier"
            continue
        tqdm.write(f"[quickstart] {name}: {' '.join(argv)}")
        t0 = time.perf_counter()
        res = subprocess.run([_script(argv[0]), *argv[1:]])
        if res.returncode != 0:
            raise SystemExit(f"[quickstart] stage {name!r} failed (exit {res.returncode}); its output is in "
                             f"{stage_out}. Fix it and rerun the same command: finished stages are kept.")
        timings[name] = round(time.perf_counter() - t0, 1)
    runs = [out / "encoder", out / "analysis", out / "rl-state" / "eval", out / "rl-image" / "eval"]
    report = out / "report"
    res = subprocess.run([_script("blockrl-report"), f"runs=[{','.join(map(str, runs))}]", f"out={report}"])
    if res.returncode != 0:
        raise SystemExit(f"[quickstart] the report failed (exit {res.returncode})")
    metrics = {"stage_seconds": timings, "report": str(report / "report.md")}
    write_metrics(out, metrics)
    print(f"[quickstart] done: open {report / 'report.md'}")
    return metrics


def job(cfg: DictConfig) -> None:
    run_quickstart(cfg)


from blockrl.utils.cli import hydra_main  # noqa: E402

main = hydra_main("quickstart", job)

if __name__ == "__main__":
    main()
