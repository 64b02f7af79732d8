"""How far off can a prediction be? Split-conformal intervals from the out-of-fold residuals.

The grouped cross-validation already holds, for every row, a prediction by a model that never saw
its configuration (the out-of-fold predictions; with repeated CV, their mean over the repeats).
Their absolute residuals are conformity scores (Vovk et al. 2005; Lei et al. 2018): for a new
configuration drawn like the measured ones, ``|y - f(theta)| <= q`` with probability at least
``level``, where ``q`` is the ``ceil((n + 1) level)``-th smallest of ``n`` scores. The interval is
then ``prediction +- q``. Applied to the full-data surrogate, which saw more rows than a fold
model, the interval is conservative to that extent.

- **Mondrian** (per cell): returns are on different scales in different tasks, so one ``q`` for
  all would be too wide for InvertedPendulum and too narrow for HalfCheetah; each cell of the
  scope's categorical features (task x direction in an algorithm's scope) gets its own ``q`` from
  its own configurations, and with it coverage in every cell, not only on average.
- **unit**: ``config`` covers the mean of a configuration's seeds (what ``shaprl validate``
  measures, with as many seeds as the study: scores = |seed mean - mean prediction| per
  configuration); ``row`` covers one new seed (scores per row, the rank from the number of
  configurations, since rows of one configuration are not exchangeable with each other).

:func:`held_out_coverage` checks the promise where it can be checked without new training: it
calibrates on some configurations' scores and counts how often the others' fall inside.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from sklearn.model_selection import GroupKFold

UNITS = ("config", "row")


def conformal_quantile(scores: np.ndarray, level: float, n: int | None = None) -> float:
    """The ``ceil((n + 1) level)``-th smallest score (inf when that exceeds the scores).

    :param n: the number of exchangeable units behind ``scores`` (default: ``len(scores)``); for
        row scores of ``n`` configurations, the rank is taken at the same share of the rows.
    """
    scores = np.sort(np.asarray(scores, dtype=float))
    n = len(scores) if n is None else n
    if n == 0:
        return math.inf
    k = math.ceil((n + 1) * level)
    if k > n:
        return math.inf
    return float(scores[math.ceil(k / n * len(scores)) - 1])


def conformity_scores(y: np.ndarray, oof: np.ndarray, groups: np.ndarray, cells: np.ndarray, unit: str) -> pd.DataFrame:
    """Absolute out-of-fold residuals per configuration (``unit="config"``) or per row, with their
    ``group`` and ``cell``. ``oof`` may hold one row of predictions per CV repeat (averaged)."""
    oof = np.asarray(oof, dtype=float)
    pred = oof.mean(axis=0) if oof.ndim == 2 else oof
    frame = pd.DataFrame({"y": np.asarray(y, dtype=float), "pred": pred, "group": groups, "cell": cells})
    if unit == "config":
        frame = frame.groupby("group", sort=True).agg(y=("y", "mean"), pred=("pred", "mean"), cell=("cell", "first"))
        frame = frame.reset_index()
    elif unit != "row":
        raise ValueError(f"unit {unit!r} is not one of {UNITS}")
    return frame.assign(score=(frame["y"] - frame["pred"]).abs())[["group", "cell", "score"]]


@dataclass(frozen=True)
class Calibration:
    """Half-widths of the conformal intervals of one scope's predictions."""

    level: float
    unit: str
    half_width: dict[str, float]
    """Per cell (``task/direction`` in an algorithm's scope), target units; inf: too few configurations."""
    configs: dict[str, int]
    """Calibration configurations per cell."""
    pooled: float
    """The half-width from every cell's scores together (for a cell the calibration never saw)."""

    def interval(self, prediction: float, cell: str) -> tuple[float, float]:
        q = self.half_width.get(cell, self.pooled)
        return prediction - q, prediction + q


def calibrate(
    y: np.ndarray, oof: np.ndarray, groups: np.ndarray, cells: np.ndarray, level: float = 0.9, unit: str = "config"
) -> Calibration:
    """Mondrian split-conformal half-widths from out-of-fold predictions (see the module docstring)."""
    scores = conformity_scores(y, oof, groups, cells, unit)
    return _calibrate(scores, level, unit)


def _calibrate(scores: pd.DataFrame, level: float, unit: str) -> Calibration:
    half, configs = {}, {}
    for cell, g in scores.groupby("cell", sort=True):
        configs[str(cell)] = int(g["group"].nunique())
        half[str(cell)] = conformal_quantile(g["score"].to_numpy(), level, configs[str(cell)])
    pooled = conformal_quantile(scores["score"].to_numpy(), level, int(scores["group"].nunique()))
    return Calibration(level, unit, half, configs, pooled)


@dataclass(frozen=True)
class Coverage:
    """How often held-out scores fell inside intervals calibrated without them."""

    level: float
    unit: str
    coverage: float
    """Share of the held-out units (configurations or rows) covered."""
    by_cell: dict[str, float]
    n: int
    """Held-out units counted."""
    mean_half_width: float
    """Mean half-width over the units' cells (target units)."""


def held_out_coverage(
    y: np.ndarray,
    oof: np.ndarray,
    groups: np.ndarray,
    cells: np.ndarray,
    level: float = 0.9,
    unit: str = "config",
    folds: int = 5,
    seed: int = 0,
) -> Coverage:
    """Calibrate on the scores of all configurations but a fold's, count the fold's covered, in turn."""
    scores = conformity_scores(y, oof, groups, cells, unit)
    folds = min(folds, scores["group"].nunique())  # a small study: one configuration per fold
    if folds < 2:
        nan = float("nan")
        return Coverage(level=level, unit=unit, coverage=nan, by_cell={}, n=0, mean_half_width=nan)
    covered = np.zeros(len(scores), bool)
    width = np.zeros(len(scores))
    splitter = GroupKFold(n_splits=folds, shuffle=True, random_state=seed)
    for train, test in splitter.split(scores, groups=scores["group"]):
        calibration = _calibrate(scores.iloc[train], level, unit)
        q = scores["cell"].iloc[test].astype(str).map(calibration.half_width).fillna(calibration.pooled).to_numpy()
        covered[test] = scores["score"].iloc[test].to_numpy() <= q
        width[test] = q
    by_cell = pd.Series(covered).groupby(scores["cell"].astype(str).to_numpy()).mean()
    return Coverage(
        level=level,
        unit=unit,
        coverage=float(covered.mean()),
        by_cell={str(k): float(v) for k, v in by_cell.items()},
        n=len(scores),
        mean_half_width=float(width.mean()),
    )


def coverage(measured: Sequence[float], low: Sequence[float], high: Sequence[float]) -> float:
    """Share of ``measured`` values inside their ``[low, high]`` (e.g. ``shaprl validate``'s
    measured means against the intervals of the predictions they test); NaN for none."""
    m, lo, hi = (np.asarray(v, dtype=float) for v in (measured, low, high))
    return float(np.mean((m >= lo) & (m <= hi))) if len(m) else float("nan")
