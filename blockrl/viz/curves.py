"""Learning curves (paper Fig. 11, 13) from the CSV logs that :class:`blockrl.utils.logging.RunLogger` writes.

One subplot per metric column, one line per run; several CSVs under one label (seeds) are drawn as their
mean with a +-std band on the union of their x values (each seed linearly interpolated, inside its own range).
"""
from __future__ import annotations

import csv
import os
import warnings
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from blockrl.viz.images import save_figure


def read_csv(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Columns of a CSV log as float arrays (blank or non-numeric cells are ``nan``)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"log {path} does not exist")
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        fields = list(reader.fieldnames or [])
    out = {}
    for k in fields:
        vals = []
        for r in rows:
            try:
                vals.append(float(r.get(k) or "nan"))
            except ValueError:
                vals.append(float("nan"))
        out[k] = np.asarray(vals, dtype=np.float64)
    return out


def smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average over the defined values (window 1 or less: unchanged)."""
    if window <= 1:
        return y
    out = np.full_like(y, np.nan)
    ok = ~np.isnan(y)
    vals = y[ok]
    c = np.cumsum(np.insert(vals, 0, 0.0))
    idx = np.arange(1, vals.size + 1)
    lo = np.maximum(0, idx - window)
    out[ok] = (c[idx] - c[lo]) / (idx - lo)
    return out


def _series(cols: dict[str, np.ndarray], x: str, y: str, path) -> tuple[np.ndarray, np.ndarray]:
    if x not in cols or y not in cols:
        raise KeyError(f"{path} has no column {x if x not in cols else y!r}; columns are {sorted(cols)}")
    xs, ys = cols[x], cols[y]
    ok = ~(np.isnan(xs) | np.isnan(ys))
    order = np.argsort(xs[ok], kind="stable")
    return xs[ok][order], ys[ok][order]


def mean_std_curve(series: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean and std over runs on the union of their x values (a run counts only inside its own x range)."""
    grid = np.unique(np.concatenate([s[0] for s in series])) if series else np.zeros(0)
    stack = np.full((len(series), grid.size), np.nan)
    for i, (xs, ys) in enumerate(series):
        if xs.size == 0:
            continue
        inside = (grid >= xs[0]) & (grid <= xs[-1])
        stack[i, inside] = np.interp(grid[inside], xs, ys)
    with warnings.catch_warnings():  # columns no run covers are nan, by design
        warnings.simplefilter("ignore", RuntimeWarning)
        return grid, np.nanmean(stack, axis=0), np.nanstd(stack, axis=0)


def plot_curves(
    runs: Mapping[str, str | os.PathLike | Sequence[str | os.PathLike]] | str | os.PathLike,
    out: str | os.PathLike,
    y: Sequence[str] | None = None,
    x: str = "step",
    window: int = 1,
    title: str | None = None,
) -> str:
    """Plot learning curves to ``out`` (PNG).

    Args:
        runs: ``{label: csv path or [csv paths of seeds]}``, or one CSV path.
        y: metric columns (default: every column but ``x`` of the first CSV); columns no CSV has are skipped
            (all missing: ``KeyError``).
        window: moving-average window applied to each run before averaging seeds.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not isinstance(runs, Mapping):
        runs = {Path(runs).stem: runs}
    groups = {k: [v] if isinstance(v, (str, os.PathLike)) else list(v) for k, v in runs.items()}
    if not groups or any(not v for v in groups.values()):
        raise ValueError(f"plot_curves needs at least one CSV per run; got {dict(runs)}")
    data = {k: [(p, read_csv(p)) for p in v] for k, v in groups.items()}
    if y is None:
        first = next(iter(data.values()))[0][1]
        y = [c for c in first if c != x and not np.all(np.isnan(first[c]))]
    if not y:
        raise ValueError("no metric column to plot")
    present = {c for runs_ in data.values() for _, cols in runs_ for c in cols}
    if x not in present:
        raise KeyError(f"no log has the x column {x!r}; columns are {sorted(present)}")
    absent = [c for c in y if c not in present]
    if len(absent) == len(y):
        raise KeyError(f"no log has a column among {list(y)}; columns are {sorted(present)}")
    y = [c for c in y if c in present]  # columns some runs lack (e.g. eval metrics not logged yet) are skipped
    n = len(y)
    ncols = min(n, 3)
    nrows = (n + ncols - 1) // ncols
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.0 * nrows), squeeze=False)
    for ax, col in zip(axes.flat, y):
        for name, runs_ in data.items():
            series = []
            for p, cols in runs_:
                if col not in cols or x not in cols:
                    continue
                xs, ys = _series(cols, x, col, p)
                series.append((xs, smooth(ys, window)))
            if not series:
                continue
            if len(series) == 1:
                xs_, ys_ = series[0]
                ax.plot(xs_, ys_, label=name, lw=1.4, marker="o" if xs_.size < 30 else None, ms=3)
            else:
                g, m, s = mean_std_curve(series)
                (line,) = ax.plot(g, m, label=f"{name} (n={len(series)})", lw=1.4, marker="o" if g.size < 30 else None,
                                  ms=3)
                ax.fill_between(g, m - s, m + s, color=line.get_color(), alpha=0.2, lw=0)
        ax.set_title(col, fontsize=10)
        ax.set_xlabel(x)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, out, dpi=100)
