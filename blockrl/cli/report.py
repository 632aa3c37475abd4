"""``blockrl-report``: one markdown report over finished runs.

Reads, for each run folder, ``metrics.json`` (required), the composed Hydra config (``.hydra/config.yaml``,
optional), any markdown tables the run wrote (``*.md``) and its figures (``*.png``, ``*.gif``, ``*.mp4``), and writes
``out/report.md`` and ``out/metrics.json`` (every run's metrics keyed by run name). Figures are copied under
``out/figures/<run>/`` so the report stays valid when the runs move.
"""
from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, ListConfig, OmegaConf

from blockrl.utils.cli import hydra_main
from blockrl.utils.errors import UserError
from blockrl.utils.io import atomic_write_bytes, prepare_out, write_metrics

FIGURE_SUFFIXES = (".png", ".gif", ".mp4")
_SKIP_DIRS = {".hydra", "wandb", "__pycache__"}


class MissingRunError(UserError, FileNotFoundError):
    """A run folder (or its metrics.json) that does not exist."""


class RunFormatError(UserError, ValueError):
    """A run folder whose metrics.json or config cannot be read."""


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    """Nested dict -> {"a.b": scalar}; lists of scalars are shown as they are."""
    if isinstance(d, dict):
        out: dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}." if prefix or k else ""))
        return out
    return {prefix.rstrip("."): d}


def _format(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _headline(metrics: dict, has_tables: bool, max_rows: int = 40) -> dict[str, Any]:
    """The rows worth a table: scalars and short flat lists; when the run wrote its own markdown tables (which
    present the nested results better), only its top-level scalars. Everything stays in metrics.json."""
    flat = _flatten({k: v for k, v in metrics.items() if not (has_tables and isinstance(v, dict))})
    rows = {k: v for k, v in flat.items()
            if not isinstance(v, (list, dict)) or (len(v) <= 8 and not any(isinstance(x, (list, dict)) for x in v))}
    return dict(list(rows.items())[:max_rows])


def _run_files(run: Path, suffixes: tuple[str, ...]) -> list[Path]:
    found = []
    for p in sorted(run.rglob("*")):
        if p.suffix.lower() in suffixes and p.is_file() and not (_SKIP_DIRS & set(p.relative_to(run).parts)):
            found.append(p)
    return found


def load_run(run: str | Path) -> dict[str, Any]:
    """A run's metrics, config and files; a folder without metrics.json is an error naming it."""
    run = Path(run)
    if not run.is_dir():
        raise MissingRunError(f"run folder {run} does not exist")
    metrics_path = run / "metrics.json"
    if not metrics_path.is_file():
        raise MissingRunError(f"run folder {run} has no metrics.json (did the run finish?)")
    try:
        metrics = json.loads(metrics_path.read_text())
    except json.JSONDecodeError as e:
        raise RunFormatError(f"{metrics_path} is not valid JSON: {e}") from e
    if not isinstance(metrics, dict):
        raise RunFormatError(f"{metrics_path} holds a {type(metrics).__name__}, not a JSON object of metrics")
    cfg_path = run / ".hydra" / "config.yaml"
    try:
        config = OmegaConf.to_container(OmegaConf.load(cfg_path)) if cfg_path.is_file() else None
    except Exception as e:  # noqa: BLE001 - yaml and OmegaConf errors alike: the file is not a readable config
        raise RunFormatError(f"{cfg_path} is not a readable config ({type(e).__name__})") from e
    tables = [p for p in _run_files(run, (".md",))]
    return {"path": run, "metrics": metrics, "config": config, "tables": tables,
            "figures": _run_files(run, FIGURE_SUFFIXES)}


def _run_names(runs: list[Path]) -> list[str]:
    """Each run's path relative to the runs' common parent (``rl-state/eval``), unique and readable."""
    resolved = [r.resolve() for r in runs]
    if len(resolved) == 1:
        return [resolved[0].name or "run"]
    parent = Path(os.path.commonpath(resolved))
    names: list[str] = []
    for r in resolved:
        base = r.relative_to(parent).as_posix() if r != parent else r.name
        name, i = base or "run", 1
        while name in names:
            i += 1
            name = f"{base}-{i}"
        names.append(name)
    return names


def build_report(runs: list[str | Path], out: str | Path, copy_figures: bool = True) -> dict[str, Any]:
    out = prepare_out(out)
    loaded = [load_run(r) for r in runs]
    names = _run_names([r["path"] for r in loaded])
    lines = ["# blockrl report", ""]
    combined: dict[str, Any] = {}
    for name, run in zip(names, loaded):
        combined[name] = run["metrics"]
        lines += [f"## {name}", "", f"Run folder: `{run['path']}`", ""]
        cfg = run["config"] or {}
        picks = {k: cfg.get(k) for k in ("encoder", "policy", "env", "dataset", "scale") if k in cfg}
        if picks:
            summary = ", ".join(f"{k}={v.get('name', v.get('_target_', '…')) if isinstance(v, dict) else v}"
                                for k, v in picks.items())
            lines += [f"Config: {summary}", ""]
        flat = _headline(run["metrics"], has_tables=bool(run["tables"]))
        if flat:
            lines += ["| metric | value |", "| --- | --- |"]
            lines += [f"| {k} | {_format(v)} |" for k, v in flat.items()]
            lines.append("")
        for table in run["tables"]:
            lines += [f"### {table.relative_to(run['path'])}", "", table.read_text().strip(), ""]
        for fig in run["figures"]:
            rel = fig.relative_to(run["path"])
            if copy_figures:
                dest = out / "figures" / name / rel
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(fig, dest)
                link = dest.relative_to(out)
            else:
                link = fig
            lines.append(f"![{rel}]({link.as_posix()})" if fig.suffix.lower() != ".mp4" else f"[{rel}]({link.as_posix()})")
        lines.append("")
    atomic_write_bytes(out / "report.md", "\n".join(lines).encode())
    write_metrics(out, combined)
    return combined


def run(cfg: DictConfig) -> dict[str, Any]:
    """The ``blockrl-report`` job: ``cfg.runs`` (one folder or a list) into ``cfg.out``."""
    runs = cfg.runs
    if isinstance(runs, str):
        runs = [runs]
    if not isinstance(runs, (list, ListConfig)) or not runs:
        raise RunFormatError(f"runs must be a non-empty list of run folders, got {runs!r}")
    combined = build_report(list(runs), cfg.out, copy_figures=cfg.copy_figures)
    print(f"[blockrl-report] wrote {Path(cfg.out) / 'report.md'}")
    return combined


main = hydra_main("report", run)


if __name__ == "__main__":
    main()
