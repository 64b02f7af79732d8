"""What changes over training: learning curves, and each hyperparameter's importance at every budget.

A study with checkpoints has one row per trial and budget (training steps). The analysis fits its
surrogates at one budget (the final one unless ``--budget``); this module adds what needs every
budget (the pipeline fits the algorithm scopes at the other budgets with the same machinery):

- :func:`learning_curves`: per algorithm x context and budget, the median and interquartile range
  over configurations (each its seeds' mean) of J_source, J_target and the gap;
- :func:`rank_agreement`: whether an algorithm's ranking of its hyperparameters at a budget agrees
  with the final one's: Kendall's tau between the full-data surrogates' mean |SHAP|, a delete-d
  jackknife interval over the paired fold models (the folds hold out the same configurations at
  every budget, as they split the configuration ids), and the exact null of two unrelated rankings.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from functools import cache

import numpy as np
import pandas as pd
from scipy import stats

from shaprl_ray.analysis.summary import CurvePoint, RankAgreement
from shaprl_ray.analysis.targets import target_values

#: The quantities every learning curve shows (the analysis's target joins them if it is another).
CURVE_QUANTITIES = ("j_source", "j_target", "gap")


def learning_curves(frame: pd.DataFrame, target: str) -> list[CurvePoint]:
    """Median and quartiles over configurations of each quantity, per algorithm x context x budget.

    :param frame: usable rows at every budget (status ok, the analysed row kinds)
    :param target: the analysis's target (a curve too, where it is not one of :data:`CURVE_QUANTITIES`)
    """
    quantities = [*CURVE_QUANTITIES, *([target] if target not in CURVE_QUANTITIES else [])]
    values = pd.DataFrame(
        {q: frame[q].astype(float) if q in frame.columns else target_values(frame, q) for q in quantities},
        index=frame.index,
    )
    keys = frame[["algorithm", "task", "direction", "budget", "config_id"]]
    per_config = pd.concat([keys, values], axis=1).groupby(list(keys.columns), observed=True).mean()
    points: list[CurvePoint] = []
    for (algorithm, task, direction, budget), group in per_config.groupby(level=[0, 1, 2, 3], observed=True):
        for q in quantities:
            v = group[q].dropna().to_numpy(dtype=float)
            if not len(v):
                continue
            q25, median, q75 = np.percentile(v, [25, 50, 75])
            points.append(
                CurvePoint(
                    algorithm=str(algorithm),
                    context=f"{task}/{direction}",
                    budget=int(budget),
                    quantity=q,
                    n_configs=len(v),
                    median=median,
                    q25=q25,
                    q75=q75,
                )
            )
    return points


def kendall_tau(a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray) -> float:
    """Kendall's tau-b of two score vectors (NaN where either is constant)."""
    tau = stats.kendalltau(a, b).statistic
    return float(tau) if tau is not None else math.nan


@cache
def _null_taus(n: int) -> np.ndarray:
    """Kendall's tau of every ranking of ``n`` items against the identity."""
    identity = list(range(n))
    return np.array([kendall_tau(identity, list(p)) for p in itertools.permutations(identity)])


def tau_null_p(tau: float, n: int) -> float:
    """P(tau >= ``tau``) between two unrelated rankings of ``n`` items: exact up to 8 items, else
    the normal approximation (variance 2(2n + 5) / (9n(n - 1)))."""
    if not math.isfinite(tau) or n < 2:
        return math.nan
    if n <= 8:
        return float(np.mean(_null_taus(n) >= tau - 1e-12))
    return float(stats.norm.sf(tau / math.sqrt(2 * (2 * n + 5) / (9 * n * (n - 1)))))


def rank_agreement(
    scope: str,
    budget: int,
    final_budget: int,
    features: Sequence[str],
    at_budget: tuple[np.ndarray, np.ndarray],
    at_final: tuple[np.ndarray, np.ndarray],
    held_out_share: float,
    alpha: float = 0.05,
    level: float = 0.95,
) -> RankAgreement:
    """Kendall's tau between two budgets' rankings of ``features``, its interval and its null.

    :param at_budget: (full-data mean |SHAP| of ``features``, fold models' (folds x features)) at ``budget``
    :param at_final: the same at ``final_budget``, the fold models in the same order (same folds)
    :param held_out_share: d / n, the share of configurations a fold model did not see
    """
    point = kendall_tau(at_budget[0], at_final[0])
    folds = np.array([kendall_tau(a, b) for a, b in zip(at_budget[1], at_final[1], strict=True)])
    folds = folds[np.isfinite(folds)]
    if len(folds) > 1 and math.isfinite(point):
        # The delete-d jackknife of jackknife_intervals: the fold replicates' spread, inflated by (n - d) / d.
        se = math.sqrt((1 - held_out_share) / held_out_share * float(np.mean((folds - folds.mean()) ** 2)))
        z = float(stats.norm.ppf((1 + level) / 2))
        low, high = max(-1.0, point - z * se), min(1.0, point + z * se)
    else:
        low = high = math.nan
    top_same = bool(np.argmax(at_budget[0]) == np.argmax(at_final[0]))
    p = tau_null_p(point, len(features))
    return RankAgreement(
        scope=scope,
        budget=budget,
        final_budget=final_budget,
        features=list(features),
        tau=point,
        tau_low=low,
        tau_high=high,
        p_null=p,
        top_same=top_same,
        agrees=bool(top_same and math.isfinite(p) and p <= alpha),
    )
