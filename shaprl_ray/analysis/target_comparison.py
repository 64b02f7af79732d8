"""Which target? How much the conclusion depends on what "transfers well" is taken to mean.

The gap ``J_source - J_target`` rewards a policy that learned nothing (a gap of 0 in both
engines); ``J_target`` rewards what works in the target engine whether or not it transfers; the
transfer ratio keeps the share of the source performance. :func:`compare_targets` puts one
algorithm's surrogates of several targets side by side on one common set of candidate
configurations (the mean prediction over the contexts):

- each target's best configuration, and where it stands under every *other* target (its
  percentile among the candidates there: 1 = the best candidate, 0.5 = a typical one), so a
  user sees what the best-gap configuration costs in J_target;
- the rank correlations of the targets' importances (:func:`~shaprl_ray.analysis.fanova.compare_importances`);
- with surrogates of ``j_source`` and ``j_target``, the gap they imply (``f_S - f_T``,
  ``gap_from_returns``) beside the gap's own surrogate: Spearman's rho of the two over the
  candidates, and its best configuration as one more row.

:func:`shap_additivity` checks SHAP's linearity where the gap is modelled directly: per feature,
how close the gap surrogate's SHAP values are to ``SHAP(J_S) - SHAP(J_T)`` on the same rows.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from shaprl_ray.analysis.fanova import ImportanceAgreement, compare_importances
from shaprl_ray.analysis.selection import draw
from shaprl_ray.analysis.surface import Predict, by_context
from shaprl_ray.common import seeded_rng
from shaprl_ray.vocab import Range, python_config

#: The gap implied by the surrogates of the two returns, as a target name.
GAP_FROM_RETURNS = "gap_from_returns"


@dataclass(frozen=True)
class TargetBest:
    """The best candidate under one target, and its standing under each target."""

    target: str
    config: dict[str, float | int]
    predicted: float
    """Its prediction under its own target (mean over the contexts, target units)."""
    percentile: dict[str, float]
    """Per target: the share of the candidates it is at least as good as there (1 = the best)."""


@dataclass(frozen=True)
class TargetComparison:
    algorithm: str
    targets: list[str]
    best: list[TargetBest]
    importance: ImportanceAgreement | None
    """The targets' importances by rank (None when no importances were given)."""
    gap_from_returns_spearman: float | None
    """Spearman's rho over the candidates of the gap surrogate and ``f_S - f_T`` (None without both)."""
    candidates: int


def compare_targets(
    predicts: Mapping[str, Predict],
    lower_is_better: Mapping[str, bool],
    algorithm: str,
    space: Mapping[str, Range],
    contexts: pd.DataFrame,
    importance: Mapping[str, Mapping[str, float]] | None = None,
    n_candidates: int = 1000,
    seed: int = 0,
) -> TargetComparison:
    """Best configurations and importances of ``algorithm`` under each target (module docstring).

    :param predicts: target name -> its surrogate; ``j_source`` with ``j_target`` adds
        :data:`GAP_FROM_RETURNS`.
    :param lower_is_better: target name -> its orientation.
    :param importance: target name -> feature -> importance (any scale: only ranks are compared).
    """
    candidates = draw(space, n_candidates, seeded_rng(seed, "targets", algorithm))
    mean = {t: by_context(p, candidates, algorithm, contexts).mean(axis=1) for t, p in predicts.items()}
    orient = dict(lower_is_better)
    rho = None
    if "j_source" in mean and "j_target" in mean:
        mean[GAP_FROM_RETURNS] = mean["j_source"] - mean["j_target"]
        orient[GAP_FROM_RETURNS] = True
        if "gap" in mean:
            rho = float(stats.spearmanr(mean["gap"], mean[GAP_FROM_RETURNS]).statistic)
    # Oriented so that larger is better everywhere: the percentile is then one comparison.
    good = {t: -v if orient[t] else v for t, v in mean.items()}
    best = []
    for t in mean:
        k = int(np.argmax(good[t]))
        best.append(
            TargetBest(
                target=t,
                config=python_config(candidates.iloc[k].to_dict()),
                predicted=float(mean[t][k]),
                percentile={u: float(np.mean(good[u] <= good[u][k])) for u in mean},
            )
        )
    return TargetComparison(
        algorithm=algorithm,
        targets=list(mean),
        best=best,
        importance=compare_importances(importance) if importance and len(importance) > 1 else None,
        gap_from_returns_spearman=rho,
        candidates=n_candidates,
    )


@dataclass(frozen=True)
class Additivity:
    """SHAP(gap) against SHAP(J_S) - SHAP(J_T), per feature, on the same rows."""

    correlation: dict[str, float]
    """Pearson's r per feature (NaN where either side is constant)."""
    relative_error: dict[str, float]
    """RMS of the difference over the RMS of SHAP(gap), per feature."""


def shap_additivity(
    features: list[str], shap_gap: np.ndarray, shap_source: np.ndarray, shap_target: np.ndarray
) -> Additivity:
    """How far the directly modelled gap's SHAP values are from the difference of the returns' ones.

    :param shap_gap: (rows, features) SHAP values of the gap surrogate; ``shap_source`` and
        ``shap_target`` those of the J_S and J_T surrogates on the same rows and features.
    """
    implied = np.asarray(shap_source) - np.asarray(shap_target)
    gap = np.asarray(shap_gap)
    correlation, error = {}, {}
    for j, f in enumerate(features):
        a, b = gap[:, j], implied[:, j]
        constant = np.ptp(a) == 0 or np.ptp(b) == 0
        correlation[f] = float("nan") if constant else float(np.corrcoef(a, b)[0, 1])
        scale = float(np.sqrt(np.mean(a**2)))
        error[f] = float(np.sqrt(np.mean((a - b) ** 2)) / scale) if scale > 0 else float("nan")
    return Additivity(correlation, error)
