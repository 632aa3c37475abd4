"""``blockrl-study``: the CPU-scale study (Table 2's rows from pixels at ``scale=cpu``) as one resumable command.

Stages, each the command a user would type, with its output in ``out/<stage>`` (:mod:`blockrl.cli.stages` skips
finished stages and resumes interrupted ones on a rerun): the dataset; per encoder the rows need, pretraining
(``out/encoder-<name>``) and analysis (``out/analysis-<name>``: metrics and the layout BT reads); per row and seed
an RL run (``out/rl/<row>-s<seed>``) on the frozen encoder's slots; per row the evaluation grid over its seeds
(``out/eval/<row>``); the report over all of them.
"""
from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from blockrl.cli.stages import run_stages
from blockrl.utils.errors import ConfigError
from blockrl.utils.io import prepare_out

NAME = "[blockrl-study]"
CONF = Path(__file__).resolve().parents[1] / "conf"
STATE = "state"


def row_encoder(row: str) -> str:
    """The encoder a ``conf/experiment`` preset selects (``override /encoder: NAME``; none: ``state``)."""
    path = CONF / "experiment" / f"{row}.yaml"
    if not path.is_file():
        raise ConfigError(f"rows: no experiment preset {row!r}; allowed values are "
                          f"{sorted(p.stem for p in (CONF / 'experiment').glob('*.yaml'))}")
    for entry in OmegaConf.load(path).get("defaults") or []:
        if isinstance(entry, (dict, DictConfig)) and "override /encoder" in entry:
            return str(entry["override /encoder"])
    return STATE


def _encoders(cfg: DictConfig) -> list[str]:
    """The encoders the rows need, in first-use order; each needs ``pretrain_steps``."""
    names = list(dict.fromkeys(row_encoder(r) for r in cfg.rows if row_encoder(r) != STATE))
    missing = [n for n in names if n not in cfg.pretrain_steps]
    if missing:
        raise ConfigError(f"rows use encoder(s) {missing} without pretrain_steps; add pretrain_steps.<name>=N")
    return names


def stages(cfg: DictConfig, out: Path) -> list[tuple[str, list[str]]]:
    """Each stage's name and its command line as a user would type it."""
    common = [f"scale={cfg.scale}", f"wandb={str(cfg.wandb).lower()}"]
    ov = cfg.stage_overrides
    data = out / "data"
    plan = [("generate", ["blockrl-generate", f"dataset={cfg.dataset}", f"out={data}", f"seed={cfg.seed}", *common,
                          *ov.generate])]
    for enc in _encoders(cfg):
        ckpt = out / f"encoder-{enc}" / "checkpoint.pt"
        plan.append((f"pretrain_{enc}", ["blockrl-pretrain", f"encoder={enc}", f"data={data}",
                                         f"steps={cfg.pretrain_steps[enc]}", f"out={ckpt.parent}", f"seed={cfg.seed}",
                                         *common, *ov.pretrain]))
        plan.append((f"analyze_{enc}", ["blockrl-analyze", f"checkpoint={ckpt}", f"data={data}",
                                        f"out={out / f'analysis-{enc}'}", f"seed={cfg.seed}", *common, *ov.analyze]))
    for row in cfg.rows:
        enc = row_encoder(row)
        encoder = [] if enc == STATE else [f"encoder.checkpoint={out / f'encoder-{enc}' / 'checkpoint.pt'}",
                                                f"encoder.layout={out / f'analysis-{enc}'}"]
        for seed in cfg.seeds:
            plan.append((f"train_{row}_s{seed}", ["blockrl-train", f"experiment={row}", *encoder,
                                                  f"env.num_objects={cfg.num_objects}", f"frames={cfg.frames}",
                                                  f"seed={seed}", f"out={out / 'rl' / f'{row}-s{seed}'}", *common,
                                                  *ov.train]))
    for row in cfg.rows:
        runs = ",".join(str(out / "rl" / f"{row}-s{seed}") for seed in cfg.seeds)
        plan.append((f"eval_{row}", ["blockrl-eval", f"run=[{runs}]", f"out={out / 'eval' / row}",
                                     f"episodes={cfg.eval_episodes}", f"seeds={cfg.eval_seeds}", *common, *ov.eval]))
    return plan


def report_command(cfg: DictConfig, out: Path) -> list[str]:
    """The report over the encoders, their analyses and every row's evaluation grid; rebuilt on every run."""
    runs = [out / f"{kind}-{enc}" for enc in _encoders(cfg) for kind in ("encoder", "analysis")]
    runs += [out / "eval" / row for row in cfg.rows]
    return ["blockrl-report", f"runs=[{','.join(map(str, runs))}]", f"out={out / 'report'}", "overwrite=true"]


def run_study(cfg: DictConfig) -> dict:
    if not cfg.rows or not cfg.seeds:
        raise ConfigError("rows and seeds must each name at least one (e.g. seeds='[0]')")
    out = prepare_out(cfg.out)
    return run_stages(NAME, out, stages(cfg, out), report_command(cfg, out), desc="study")


def job(cfg: DictConfig) -> None:
    run_study(cfg)


from blockrl.utils.cli import hydra_main  # noqa: E402

main = hydra_main("study", job)

if __name__ == "__main__":
    main()
