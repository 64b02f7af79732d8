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

The promise is checked where it can fail: ``shaprl validate`` trains random configurations drawn
like the study's (its random-control arms) and counts with :func:`coverage` how often their measured
means fall inside. Re-splitting these scores into calibration and test folds could not fail it: the
scores are exchangeable by construction, so such a split covers at the level whatever the surrogate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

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


def coverage(measured: Sequence[float], low: Sequence[float], high: Sequence[float]) -> float:
    """Share of ``measured`` values inside their ``[low, high]`` (e.g. ``shaprl validate``'s
    measured means against the intervals of the predictions they test); NaN for none."""
    m, lo, hi = (np.asarray(v, dtype=float) for v in (measured, low, high))
    return float(np.mean((m >= lo) & (m <= hi))) if len(m) else float("nan")
