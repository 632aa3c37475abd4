"""``blockrl-quickstart``: the whole blockrl chain at ``scale=tiny``, as a user would run it by hand.

Every stage calls the same console entry point a user would (so the quickstart also proves those commands work),
with its output in ``out/<stage>``; the state RL stage runs beside the image chain, on the second core; no stage writes into another's folder (the image RL stage reads the encoder
checkpoint from ``out/encoder`` and the layout the analysis found from ``out/analysis/layout.json``).

Rerunning the same command continues an interrupted quickstart (:mod:`blockrl.cli.stages`: finished stages are
skipped, interrupted ones resume). The report is rebuilt every time (``overwrite=true``). ``out/metrics.json``
records each stage's wall time and the report's location.
"""
from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig

from blockrl.cli.stages import run_stages, stage_command  # noqa: F401  (stage_command: the quickstart's rule)
from blockrl.utils.io import prepare_out

NAME = "[blockrl-quickstart]"


def stages(cfg: DictConfig, out: Path) -> list[tuple[str, list[str]]]:
    """Each stage's name and its command line as a user would type it (before :func:`stage_command`)."""
    common = [f"scale={cfg.scale}", f"seed={cfg.seed}", f"wandb={str(cfg.wandb).lower()}"]
    data, enc = out / "data", out / "encoder"
    ov = cfg.stage_overrides
    state_common = [f"scale={cfg.state_scale}", *common[1:]]
    return [
        ("train_state", ["blockrl-train", "encoder=state", f"policy={cfg.state_policy}", "env.num_objects=1",
                         f"frames={cfg.state_frames}", f"rl.eval_every={cfg.state_eval_every}",
                         f"out={out / 'rl-state'}", "progress=false", *state_common, *ov.train_state]),
        ("generate", ["blockrl-generate", f"dataset={cfg.dataset}", f"out={data}", *common, *ov.generate]),
        ("pretrain", ["blockrl-pretrain", f"encoder={cfg.encoder}", f"data={data}", f"steps={cfg.pretrain_steps}",
                      f"out={enc}", *common, *ov.pretrain]),
        ("analyze", ["blockrl-analyze", f"checkpoint={enc / 'checkpoint.pt'}", f"data={data}",
                     f"out={out / 'analysis'}", *common, *ov.analyze]),
        ("train_image", ["blockrl-train", f"encoder={cfg.encoder}", f"encoder.checkpoint={enc / 'checkpoint.pt'}",
                         f"encoder.layout={out / 'analysis'}", f"policy={cfg.policy}", "env.num_objects=1",
                         f"frames={cfg.image_frames}", f"out={out / 'rl-image'}", *common, *ov.train_image]),
        ("eval_state", ["blockrl-eval", f"run={out / 'rl-state'}", f"out={out / 'rl-state' / 'eval'}",
                        f"episodes={cfg.state_eval_episodes}", f"seeds={cfg.eval_seeds}", *common, *ov.eval_state]),
        ("eval_image", ["blockrl-eval", f"run={out / 'rl-image'}", f"out={out / 'rl-image' / 'eval'}",
                        f"episodes={cfg.eval_episodes}", f"seeds={cfg.eval_seeds}", *common, *ov.eval_image]),
    ]


def report_command(out: Path) -> list[str]:
    """The report over the encoder, the analysis and both evaluation grids; rebuilt on every run."""
    runs = [out / "encoder", out / "analysis", out / "rl-state" / "eval", out / "rl-image" / "eval"]
    return ["blockrl-report", f"runs=[{','.join(map(str, runs))}]", f"out={out / 'report'}", "overwrite=true"]


def run_quickstart(cfg: DictConfig) -> dict:
    out = prepare_out(cfg.out)
    return run_stages(NAME, out, stages(cfg, out), report_command(out), desc="quickstart",
                      beside={"train_state": "eval_state"})


def job(cfg: DictConfig) -> None:
    run_quickstart(cfg)


from blockrl.utils.cli import hydra_main  # noqa: E402

main = hydra_main("quickstart", job)

if __name__ == "__main__":
    main()
