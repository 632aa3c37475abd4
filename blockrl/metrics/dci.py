"""DCI disentanglement, completeness and informativeness (Eastwood & Williams 2018, as computed by SysBinder).

Recipe (paper Sec. 4.1, App. B.1 Fig. 10):
1. One ``sklearn`` GradientBoostingClassifier per ground-truth factor predicts that factor from the code
   units of the matched object slots; 75% of the objects train it, 25% test it.
2. Its ``feature_importances_`` form the importance matrix ``[units, factors]``; units are averaged per block
   (M blocks of ``D // M`` contiguous units) into ``[M, factors]``.
3. Disentanglement D: each block's ``1 - entropy`` (base F) of its importances over factors, weighted by the
   block's share of the total importance. Completeness C: each factor's ``1 - entropy`` (base M) over blocks,
   averaged over factors. Informativeness I: the classifiers' test accuracy, averaged over factors.

Continuous factors (object x, y positions) are made classes by quantile binning (``num_bins`` equal-count bins
with edges from the training split), so every factor uses the same classifier and I stays an accuracy, as in
SysBinder. Constant factors (one class in the data) cannot be predicted and are dropped (listed in
``DCIResult.skipped``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from sklearn.ensemble import GradientBoostingClassifier


@dataclass
class DCIResult:
    disentanglement: float
    completeness: float
    informativeness: float
    importance: np.ndarray  # [M, F] block x factor importances (rows: blocks; columns: kept factors)
    unit_importance: np.ndarray  # [D, F] per code unit
    factor_names: list[str]
    per_block_disentanglement: np.ndarray  # [M]
    per_factor_completeness: np.ndarray  # [F]
    train_accuracy: np.ndarray  # [F]
    test_accuracy: np.ndarray  # [F]
    skipped: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {
            "D": self.disentanglement,
            "C": self.completeness,
            "I": self.informativeness,
            "factors": self.factor_names,
            "importance": self.importance.tolist(),
            "per_block_D": self.per_block_disentanglement.tolist(),
            "per_factor_C": dict(zip(self.factor_names, self.per_factor_completeness.tolist())),
            "train_accuracy": dict(zip(self.factor_names, self.train_accuracy.tolist())),
            "test_accuracy": dict(zip(self.factor_names, self.test_accuracy.tolist())),
            "skipped_factors": self.skipped,
        }


def _bin(train: np.ndarray, values: np.ndarray, num_bins: int) -> np.ndarray:
    edges = np.unique(np.quantile(train, np.linspace(0, 1, num_bins + 1)[1:-1]))
    return np.digitize(values, edges)


def _entropy(p: np.ndarray, base: int, axis: int) -> np.ndarray:
    """Entropy (base ``base``) of non-negative weights normalised along ``axis``; a zero row is uniform."""
    if base < 2:
        return np.zeros(np.delete(p.shape, axis))
    p = p + 1e-11
    p = p / p.sum(axis=axis, keepdims=True)
    return -(p * np.log(p)).sum(axis=axis) / np.log(base)


def dci_scores(importance: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
    """D, C, per-block D ``[M]`` and per-factor C ``[F]`` from a ``[M, F]`` importance matrix."""
    importance = np.abs(np.asarray(importance, dtype=np.float64))
    if importance.ndim != 2 or importance.size == 0:
        raise ValueError(f"importance must be a non-empty [blocks, factors] matrix; got shape {importance.shape}")
    m, f = importance.shape
    per_block = 1.0 - _entropy(importance, f, axis=1)
    per_factor = 1.0 - _entropy(importance, m, axis=0)
    total = importance.sum()
    rho = importance.sum(axis=1) / total if total > 0 else np.full(m, 1.0 / m)
    return float((per_block * rho).sum()), float(per_factor.mean()), per_block, per_factor


def group_units(unit_importance: np.ndarray, num_blocks: int) -> np.ndarray:
    """Average ``[D, F]`` unit importances over M contiguous blocks -> ``[M, F]``."""
    d = unit_importance.shape[0]
    if num_blocks < 1 or d % num_blocks:
        raise ValueError(f"code size {d} is not divisible into {num_blocks} blocks")
    return unit_importance.reshape(num_blocks, d // num_blocks, -1).mean(axis=1)


def compute_dci(
    codes: np.ndarray,
    factors: np.ndarray,
    num_blocks: int,
    factor_names: Sequence[str] | None = None,
    continuous: Sequence[bool] | None = None,
    num_bins: int = 10,
    train_frac: float = 0.75,
    n_estimators: int = 100,
    max_depth: int = 3,
    seed: int = 0,
) -> DCIResult:
    """DCI of codes against ground-truth factors.

    Args:
        codes: ``[P, D]`` one row per (matched) object: its slot.
        factors: ``[P, F]`` ground-truth factors of the same objects (ints for discrete; floats for continuous).
        num_blocks: M; code units are grouped into M contiguous blocks (OSRT: pseudo-blocks of its slots).
        factor_names: ``F`` names (default ``f0..``).
        continuous: per factor, whether to bin it (default: float-valued columns with non-integer values).
        n_estimators, max_depth: of each GradientBoostingClassifier (sklearn defaults 100, 3).
    """
    codes = np.asarray(codes, dtype=np.float64)
    factors = np.asarray(factors)
    if codes.ndim != 2 or factors.ndim != 2 or codes.shape[0] != factors.shape[0]:
        raise ValueError(f"compute_dci expects codes [P, D] and factors [P, F]; got {codes.shape} and {factors.shape}")
    p, f = factors.shape
    names = [f"f{i}" for i in range(f)] if factor_names is None else list(factor_names)
    if len(names) != f:
        raise ValueError(f"{len(names)} factor names {names} for {f} factor columns")
    if continuous is None:
        continuous = [bool(np.any(factors[:, j] != np.round(factors[:, j]))) for j in range(f)]
    if len(continuous) != f:
        raise ValueError(f"continuous has {len(continuous)} entries for {f} factors")
    if not 0 < train_frac < 1:
        raise ValueError(f"train_frac must be in (0, 1); got {train_frac}")
    n_train = int(p * train_frac)
    if n_train < 2 or p - n_train < 1:
        raise ValueError(f"DCI needs more objects: {p} gives {n_train} train / {p - n_train} test")
    order = np.random.default_rng(seed).permutation(p)
    tr, te = order[:n_train], order[n_train:]
    unit_imp, train_acc, test_acc, kept, skipped = [], [], [], [], []
    for j in range(f):
        y = factors[:, j].astype(np.float64)
        y = _bin(y[tr], y, num_bins) if continuous[j] else y.astype(np.int64)
        if np.unique(y[tr]).size < 2:
            skipped.append(names[j])
            continue
        model = GradientBoostingClassifier(n_estimators=n_estimators, max_depth=max_depth, random_state=seed)
        model.fit(codes[tr], y[tr])
        unit_imp.append(np.abs(model.feature_importances_))
        train_acc.append(float(np.mean(model.predict(codes[tr]) == y[tr])))
        test_acc.append(float(np.mean(model.predict(codes[te]) == y[te])))
        kept.append(names[j])
    if not kept:
        raise ValueError(f"every factor {names} is constant in the data: DCI is undefined")
    unit_importance = np.stack(unit_imp, axis=1)
    block_importance = group_units(unit_importance, num_blocks)
    d, c, per_block, per_factor = dci_scores(block_importance)
    return DCIResult(
        disentanglement=d,
        completeness=c,
        informativeness=float(np.mean(test_acc)),
        importance=block_importance,
        unit_importance=unit_importance,
        factor_names=kept,
        per_block_disentanglement=per_block,
        per_factor_completeness=per_factor,
        train_accuracy=np.asarray(train_acc),
        test_accuracy=np.asarray(test_acc),
        skipped=skipped,
    )


def find_position_blocks(
    importance: np.ndarray,
    factor_names: Sequence[str],
    position_factors: Sequence[str] = ("x", "y"),
    threshold: float = 0.5,
) -> tuple[list[int], bool]:
    """Blocks whose importance is dominated by the position factors.

    A block is a position block when the position factors hold more than ``threshold`` of its (row-normalised)
    importance. If no block passes, the most important block of each position factor is taken instead (the
    second return value is then ``True``), so the policy always has a position block to leave out of matching.
    At least one block is always left static.
    """
    importance = np.abs(np.asarray(importance, dtype=np.float64))
    names = list(factor_names)
    missing = [n for n in position_factors if n not in names]
    if missing:
        raise ValueError(f"position factors {missing} not among the DCI factors {names}")
    cols = [names.index(n) for n in position_factors]
    rows = importance.sum(axis=1)
    share = np.where(rows > 0, importance[:, cols].sum(axis=1) / np.where(rows > 0, rows, 1.0), 0.0)
    blocks = [int(b) for b in np.flatnonzero(share > threshold)]
    fallback = not blocks
    if fallback:
        blocks = sorted({int(np.argmax(importance[:, c])) for c in cols})
    if len(blocks) >= importance.shape[0]:
        keep = int(np.argmin(share))  # the least position-like block stays static
        blocks = [b for b in blocks if b != keep]
    return blocks, fallback


def position_r2(codes: np.ndarray, positions: np.ndarray, blocks: Sequence[int], num_blocks: int,
                train_frac: float = 0.75, n_estimators: int = 100, max_depth: int = 3, seed: int = 0) -> dict:
    """How well ``blocks`` of the codes hold the objects' position: test R^2 of a gradient-boosted regressor per
    coordinate (``sklearn``), from those blocks' units and, for comparison, from the whole code; the same
    train/test split as :func:`compute_dci` (``seed``, ``train_frac``). ``positions``: ``[P, C]`` (x, y)."""
    from sklearn.ensemble import GradientBoostingRegressor
    from sklearn.metrics import r2_score

    codes, positions = np.asarray(codes, dtype=np.float64), np.asarray(positions, dtype=np.float64)
    p, d = codes.shape
    if d % num_blocks:
        raise ValueError(f"codes of {d} units do not split into {num_blocks} blocks")
    bd = d // num_blocks
    units = [u for b in blocks for u in range(int(b) * bd, (int(b) + 1) * bd)]
    if not units:
        raise ValueError("position_r2 needs at least one block")
    order = np.random.default_rng(seed).permutation(p)
    n_train = int(p * train_frac)
    tr, te = order[:n_train], order[n_train:]

    def r2(x: np.ndarray) -> float:
        scores = []
        for c in range(positions.shape[1]):
            model = GradientBoostingRegressor(n_estimators=n_estimators, max_depth=max_depth, random_state=seed)
            model.fit(x[tr], positions[tr, c])
            scores.append(r2_score(positions[te, c], model.predict(x[te])))
        return float(np.mean(scores))

    return {"blocks": [int(b) for b in blocks], "r2_blocks": r2(codes[:, units]), "r2_all_units": r2(codes),
            "test_objects": int(len(te))}
