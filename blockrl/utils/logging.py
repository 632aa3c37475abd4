"""Run logging: a local CSV (always) and wandb (offline unless the user sets WANDB_MODE)."""
from __future__ import annotations

import csv
import importlib
import logging
import os
import sys
from pathlib import Path
from typing import Any


class RunLogger:
    """Logs scalar dicts to ``out/<name>.csv`` and to wandb.

    wandb runs offline by default (no account needed); ``wandb=False`` disables it. The CSV is append-only so a
    resumed run continues the same file; its columns are the union of keys seen so far (a new key rewrites it).
    Not TorchRL's ``CSVLogger``/``WandbLogger``: a resume must cut the CSV back to the checkpoint's frame
    (:meth:`truncate`) and rows gain columns as diagnostics appear, which those loggers do not do.
    """

    def __init__(self, out: str | os.PathLike, name: str = "log", config: dict | None = None,
                 use_wandb: bool = True, project: str = "blockrl", resume: bool = False) -> None:
        self.path = Path(out) / f"{name}.csv"
        self._rows: list[dict[str, Any]] = []
        self._fields: list[str] = []
        if resume and self.path.exists():
            with open(self.path, newline="") as f:
                reader = csv.DictReader(f)
                self._fields = list(reader.fieldnames or [])
                self._rows = list(reader)
        elif self.path.exists():
            self.path.unlink()
        self._wandb = None
        if use_wandb:
            os.environ.setdefault("WANDB_MODE", "offline")
            os.environ.setdefault("WANDB_SILENT", "true")
            try:
                import wandb

                self._wandb = wandb.init(project=project, name=Path(out).name, dir=str(out), config=config,
                                         reinit="finish_previous", resume="allow" if resume else None)
            except Exception as e:  # noqa: BLE001 - logging must never kill a run
                print(f"[blockrl] wandb disabled ({type(e).__name__}: {e}); logging to {self.path} only")
                self._wandb = None

    def log(self, metrics: dict[str, Any], step: int) -> None:
        row = {"step": step, **{k: _scalar(v) for k, v in metrics.items()}}
        new = [k for k in row if k not in self._fields]
        self._rows.append(row)
        if new or not self.path.exists():
            self._fields += new
            self._rewrite()
        else:
            with open(self.path, "a", newline="") as f:
                csv.DictWriter(f, fieldnames=self._fields).writerow(row)
        if self._wandb is not None:
            self._wandb.log({k: v for k, v in row.items() if k != "step"}, step=step)

    def truncate(self, step: int) -> None:
        """Drop the rows logged after ``step`` (a resumed run restarts from its checkpoint's step, so rows the
        interrupted run wrote after that checkpoint would otherwise stay in the CSV beside their replacements)."""
        keep = [r for r in self._rows if float(r["step"]) <= step]
        if len(keep) < len(self._rows):
            self._rows = keep
            self._rewrite()

    def _rewrite(self) -> None:
        with open(self.path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self._fields)
            w.writeheader()
            w.writerows(self._rows)

    def close(self) -> None:
        if self._wandb is not None:
            self._wandb.finish()
            self._wandb = None


def _scalar(v: Any) -> Any:
    if hasattr(v, "item"):
        return v.item()
    return v


def library_logs_to_stderr(names: tuple[str, ...] = ("torchrl",)) -> None:
    """Point these libraries' stdout log handlers at stderr (importing them first, which creates the handlers).

    TorchRL logs INFO lines (a replay storage's shape, ...) on stdout; a benchmark must print nothing there but its
    one JSON object, so ``benchmark.py | python -c 'json.load(sys.stdin)'`` works.
    """
    for name in names:
        importlib.import_module(name)
        for handler in logging.getLogger(name).handlers:
            if isinstance(handler, logging.StreamHandler) and handler.stream is sys.stdout:
                handler.setStream(sys.stderr)
