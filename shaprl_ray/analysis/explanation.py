"""Explanation: exact TreeSHAP values, interaction values and their uncertainty.

SHAP values come from CatBoost's own exact TreeSHAP (``get_feature_importance(type="ShapValues")``)
so they satisfy efficiency: the expected value plus a row's SHAP values is the model's prediction.

A hyperparameter that an algorithm lacks is missing in that algorithm's rows, yet a pooled model can
still give it a SHAP value there (its missing-value branch stands in for "which algorithm is this").
:func:`group_absent` moves that credit to the algorithm, so the pooled ranking reports the algorithm
together with the hyperparameters missing for it as one group, ``algorithm+absent``.

:func:`bootstrap_importance` resamples configurations (all seeds of one together) of the SHAP
matrix, not refits: it measures how much the global importance depends on which configurations
were sampled, for the fitted model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from catboost import CatBoostRegressor

from shaprl_ray.analysis.surrogate import FeatureSet, pool

ALGORITHM_GROUP = "algorithm+absent"


@dataclass
class ShapResult:
    """SHAP values of one model on some rows."""

    features: list[str]
    """Feature names, the columns of ``values``."""
    values: np.ndarray
    """(rows, features) SHAP values, in target units."""
    expected_value: float
    """The model's mean prediction over its training data (the SHAP base value)."""
    predictions: np.ndarray
    """The model's prediction per row."""
    X: pd.DataFrame
    """The explained rows (the design matrix)."""


def shap_values(model: CatBoostRegressor, X: pd.DataFrame, features: FeatureSet) -> ShapResult:
    """Exact TreeSHAP values of ``model`` on the rows ``X``."""
    raw = np.asarray(model.get_feature_importance(pool(X, features), type="ShapValues"))
    return ShapResult(features.names, raw[:, :-1], float(raw[0, -1]), np.asarray(model.predict(pool(X, features))), X)


def subsample(n: int, max_rows: int | None, seed: int) -> np.ndarray:
    """Sorted indices of at most ``max_rows`` of ``n`` rows, chosen by a seeded generator."""
    if max_rows is None or n <= max_rows:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=max_rows, replace=False))


def shap_interactions(model: CatBoostRegressor, X: pd.DataFrame, features: FeatureSet) -> np.ndarray:
    """Exact SHAP interaction values, (rows, features, features); row i sums to SHAP value i.

    Off-diagonal entry (i, j) is half the interaction of the pair (CatBoost's convention, as shap's).
    """
    raw = np.asarray(model.get_feature_importance(pool(X, features), type="ShapInteractionValues"))
    return raw[:, :-1, :-1]


def group_absent(result: ShapResult) -> tuple[list[str], np.ndarray]:
    """SHAP values with an absent hyperparameter's credit moved to the algorithm.

    Returns (names, values): the algorithm column becomes :data:`ALGORITHM_GROUP`, and in each row
    the SHAP value of every hyperparameter missing there is added to it and zeroed. Rows still sum
    to the same prediction. Without an algorithm feature the values are returned unchanged.
    """
    if "algorithm" not in result.features:
        return list(result.features), result.values.copy()
    values = result.values.copy()
    a = result.features.index("algorithm")
    for j, name in enumerate(result.features):
        if name in ("algorithm", "task", "direction"):
            continue
        absent = result.X[name].isna().to_numpy()
        values[absent, a] += values[absent, j]
        values[absent, j] = 0.0
    names = [ALGORITHM_GROUP if n == "algorithm" else n for n in result.features]
    return names, values


def bootstrap_importance(
    names: list[str], values: np.ndarray, groups: np.ndarray, n_boot: int = 200, seed: int = 0, level: float = 0.95
) -> pd.DataFrame:
    """Mean |SHAP| per feature with bootstrap intervals for it and for its rank.

    :param values: (rows, features) SHAP values.
    :param groups: configuration id per row; the bootstrap draws configurations with replacement.
    :param n_boot: bootstrap replicates.
    :param level: confidence level of the percentile intervals.
    :return: one row per feature, most important first: ``feature, mean_abs_shap, ci_low, ci_high,
        rank, rank_ci_low, rank_ci_high`` (rank 1 = most important).
    """
    codes, _ = pd.factorize(pd.Series(groups), sort=True)
    n_cfg = codes.max() + 1
    sums = np.zeros((n_cfg, values.shape[1]))
    np.add.at(sums, codes, np.abs(values))
    counts = np.bincount(codes, minlength=n_cfg).astype(float)
    point = np.abs(values).mean(axis=0)
    rng = np.random.default_rng(seed)
    weights = rng.multinomial(n_cfg, np.full(n_cfg, 1.0 / n_cfg), size=n_boot).astype(float)
    boot = (weights @ sums) / (weights @ counts)[:, None]
    boot_rank = _ranks(boot)
    q = [(1 - level) / 2 * 100, (1 + level) / 2 * 100]
    low, high = np.percentile(boot, q, axis=0)
    rank_low, rank_high = np.percentile(boot_rank, q, axis=0)
    table = pd.DataFrame(
        {
            "feature": names,
            "mean_abs_shap": point,
            "ci_low": low,
            "ci_high": high,
            "rank": _ranks(point[None, :])[0],
            "rank_ci_low": rank_low,
            "rank_ci_high": rank_high,
        }
    )
    return table.sort_values(["rank", "feature"]).reset_index(drop=True)


def _ranks(a: np.ndarray) -> np.ndarray:
    # Rank 1 = largest; ties broken by column order so ranks are a permutation and deterministic.
    order = np.argsort(-a, axis=1, kind="stable")
    ranks = np.empty_like(order)
    np.put_along_axis(ranks, order, np.arange(1, a.shape[1] + 1)[None, :].repeat(a.shape[0], 0), axis=1)
    return ranks


def interaction_table(features: list[str], inter: np.ndarray) -> pd.DataFrame:
    """Mean signed and mean absolute SHAP interaction of every feature pair (i < j).

    ``mean`` is the average of the off-diagonal entry (i, j) over rows (the paper's heatmap value,
    negative = the pair lowers the prediction together); ``mean_abs`` is its average magnitude.
    """
    rows = []
    for i in range(len(features)):
        for j in range(i + 1, len(features)):
            v = inter[:, i, j]
            rows.append(
                {
                    "feature_i": features[i],
                    "feature_j": features[j],
                    "mean": float(v.mean()),
                    "mean_abs": float(np.abs(v).mean()),
                }
            )
    return pd.DataFrame(rows, columns=["feature_i", "feature_j", "mean", "mean_abs"])
