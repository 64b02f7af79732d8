"""Explanation: exact SHAP values, their importance ranking, its uncertainty and its null.

**Which SHAP values.** In a scope of one algorithm the values are path-dependent TreeSHAP (the
paper's and CatBoost's default value function). A scope that pools algorithms explains each row
against a background of its own algorithm's rows (interventional SHAP, algorithm-matched): with
the path-dependent values a present ``tau`` of a SAC row is compared with a background half of
whose cover are PPO and A2C rows (no ``tau``, so below every ``tau`` under ``nan_mode=Min``), and
``tau`` absorbs the on-policy/off-policy contrast. Matched, a hyperparameter an algorithm lacks
gets 0 (to rounding) and one it has is compared with its own algorithm's values only; the algorithm's
own effect, the mean prediction of its rows minus the mean over all rows, is the ``algorithm``
feature's value. Both satisfy efficiency: expected value plus a row's values is its prediction.

**Importance** of a feature is its mean |SHAP| over the scope's rows (:func:`importance`).

**Intervals** (:func:`jackknife_intervals`): the R x K cross-validation fold models each give the
same statistic on their own training rows (fitted and explained there), and the delete-d
jackknife (Shao & Wu 1989; d = the configurations of a fold) turns their spread into a standard
error of the full-data statistic. It includes the model's own estimation uncertainty, which a
bootstrap of one fitted model's SHAP matrix leaves out. Rank intervals come from draws of the
jackknife's normal approximation (its covariance across features included).

**Null** (:func:`null_test`): the same statistic after permuting the feature across
configurations (seeds together, within the cells of the other categorical features) and
refitting, repeated (Altmann et al. 2010, PIMP): the null's mean beside the importance, and the
permutation p ``(1 + exceed) / (draws + 1)``, which 20 refits cannot bring below 0.048. It is a
check on the scale of the importance: whether a feature is significant is decided on held-out
configurations instead (:mod:`~shaprl_ray.analysis.heldout_importance`), where the units are many.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from catboost import CatBoostRegressor
from scipy import stats

from shaprl_ray.analysis.surrogate import FeatureSet, pool
from shaprl_ray.analysis.treeshap import leaf_index, shap_interventional, shap_path_dependent, trees_of

#: The value functions, as summary.json names them.
PATH_DEPENDENT = "path_dependent"
MATCHED = "interventional_by_algorithm"


def shap_method(features: FeatureSet) -> str:
    """The value function of a scope with these features: matched by algorithm where it pools them."""
    return MATCHED if "algorithm" in features.categorical else PATH_DEPENDENT


@dataclass
class ShapResult:
    """SHAP values of one model on some rows."""

    features: list[str]
    """Feature names, the columns of ``values``."""
    values: np.ndarray
    """(rows, features) SHAP values, in target units."""
    expected_value: float
    """The mean prediction over the background (the scope's rows): the base of every row's values."""
    predictions: np.ndarray
    """The model's prediction per row."""
    X: pd.DataFrame
    """The explained rows (the design matrix)."""


def _unique(X: pd.DataFrame) -> tuple[pd.DataFrame, np.ndarray, np.ndarray]:
    """The distinct rows of ``X`` (a configuration's seeds share one), each row's distinct row, and counts."""
    key = np.zeros(len(X), dtype=np.int64)
    for c in X.columns:
        codes, levels = pd.factorize(X[c], use_na_sentinel=False)  # NaN == NaN here: one missing value
        key = pd.factorize(key * len(levels) + codes)[0]  # renumbered each time: stays below len(X)
    _, first, inverse, counts = np.unique(key, return_index=True, return_inverse=True, return_counts=True)
    return X.iloc[first].reset_index(drop=True), inverse.reshape(-1), counts


def shap_values(
    model: CatBoostRegressor, X: pd.DataFrame, features: FeatureSet, background: pd.DataFrame | None = None
) -> ShapResult:
    """Exact SHAP values of ``model`` on the rows ``X`` (the module docstring says which).

    :param background: the rows the model was fitted on (default ``X``): the path-dependent
        values use the model's own covers; the matched values explain each row against the rows of
        its algorithm here, and the expected value is the mean prediction over these rows.
    """
    rows, inverse, counts = _unique(X)
    data = pool(rows, features)
    trees = trees_of(model, data)
    leaves = leaf_index(model, data)
    distinct_predictions = np.asarray(model.predict(data))
    predictions = distinct_predictions[inverse]
    if shap_method(features) == PATH_DEPENDENT:
        values, expected = shap_path_dependent(trees, leaves)
        return ShapResult(features.names, values[inverse], expected, predictions, X)
    if background is None:
        ref, ref_leaves, ref_predictions, weight = rows, leaves, distinct_predictions, counts
    else:
        ref, _, weight = _unique(background)
        ref_data = pool(ref, features)
        ref_leaves, ref_predictions = leaf_index(model, ref_data), np.asarray(model.predict(ref_data))
    values, base = shap_interventional(
        trees, leaves, ref_leaves, rows["algorithm"].to_numpy(), ref["algorithm"].to_numpy(), weight
    )
    expected = float(np.average(ref_predictions, weights=weight))
    values[:, features.names.index("algorithm")] = base - expected
    return ShapResult(features.names, values[inverse], expected, predictions, X)


def importance(result: ShapResult) -> np.ndarray:
    """Mean |SHAP| per feature over the explained rows where it exists (target units).

    A hyperparameter an algorithm lacks is missing on that algorithm's rows, and its SHAP value 0
    there: averaging those zeros in would dilute tau (two algorithms of four) two-fold and a
    hyperparameter of one algorithm four-fold against learning_rate and gamma.
    """
    present = result.X[result.features].notna().to_numpy()
    total = (np.abs(result.values) * present).sum(axis=0)
    return total / np.maximum(present.sum(axis=0), 1)


def feature_importance(model: CatBoostRegressor, X: pd.DataFrame, features: FeatureSet, feature: str) -> float:
    """:func:`importance` of one ``feature`` of a model fitted on ``X``, explained on ``X``,
    computed from the trees that split on it only (what a null refit needs, at a fraction of the cost)."""
    j = features.names.index(feature)
    rows, inverse, counts = _unique(X)
    data = pool(rows, features)
    if shap_method(features) == MATCHED and feature == "algorithm":
        pred = np.asarray(model.predict(data))[inverse]
        by_algorithm = pd.Series(pred).groupby(X["algorithm"].to_numpy()).transform("mean").to_numpy()
        return float(np.abs(by_algorithm - pred.mean()).mean())
    every = trees_of(model, data)
    used = (every.level_feature == j).any(axis=1)
    if not used.any():
        return 0.0
    trees = every.using(j)
    total = counts.sum()
    leaves = leaf_index(model, data)[:, used]
    if shap_method(features) == PATH_DEPENDENT:
        values, _ = shap_path_dependent(trees, leaves, only=j)
        return float((np.abs(values[:, j]) * counts).sum() / total)
    # Matched: the rows of an algorithm that lacks the feature (missing for them and for their whole
    # background) give it 0; only the others need computing, each against its algorithm's rows.
    # They are left out of the mean too, as in importance().
    present = rows[feature].notna().to_numpy() if feature in features.numeric else np.ones(len(rows), bool)
    leaves, counts = leaves[present], counts[present]
    algorithm = rows["algorithm"].to_numpy()[present]
    values, _ = shap_interventional(trees, leaves, leaves, algorithm, algorithm, counts, only=j)
    return float((np.abs(values[:, j]) * counts).sum() / max(counts.sum(), 1))


def subsample(n: int, max_rows: int | None, seed: int) -> np.ndarray:
    """Sorted indices of at most ``max_rows`` of ``n`` rows, chosen by a seeded generator."""
    if max_rows is None or n <= max_rows:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=max_rows, replace=False))


def shap_interactions(model: CatBoostRegressor, X: pd.DataFrame, features: FeatureSet) -> np.ndarray:
    """Exact (path-dependent) SHAP interaction values, (rows, features, features); row i sums to
    the path-dependent SHAP value i.

    Off-diagonal entry (i, j) is half the interaction of the pair (CatBoost's convention, as shap's).
    """
    raw = np.asarray(model.get_feature_importance(pool(X, features), type="ShapInteractionValues", thread_count=1))
    return raw[:, :-1, :-1]


def jackknife_intervals(
    point: np.ndarray,
    replicates: np.ndarray,
    held_out_share: float,
    n_draws: int = 200,
    seed: int = 0,
    level: float = 0.95,
) -> pd.DataFrame:
    """Intervals of importances and their ranks from statistics of subsample refits.

    :param point: (features,) the statistic of the model fitted on all rows.
    :param replicates: (fold models, features) the same statistic of each fold model on its own
        training rows.
    :param held_out_share: d / n, the share of configurations a fold model did not see.
    :param n_draws: normal draws (covariance from the jackknife) whose ranks give the rank intervals.
    :return: one row per feature: ``mean_abs_shap, se, ci_low, ci_high, rank, rank_ci_low, rank_ci_high``
        (the interval: ``point +- t * se``, t with fold models - 1 degrees of freedom).
    """
    s, _ = replicates.shape
    inflation = (1.0 - held_out_share) / held_out_share  # (n - d) / d
    dev = replicates - replicates.mean(axis=0)
    cov = inflation * (dev.T @ dev) / s
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    # t with s - 1 degrees of freedom: the practitioner's stage has only one repeat's 5 fold models
    z = stats.t.ppf((1 + level) / 2, df=max(s - 1, 1))
    draws = np.random.default_rng(seed).multivariate_normal(point, cov, size=n_draws, method="eigh")
    q = [(1 - level) / 2 * 100, (1 + level) / 2 * 100]
    rank_low, rank_high = np.percentile(_ranks(draws), q, axis=0)
    return pd.DataFrame(
        {
            "mean_abs_shap": point,
            "se": se,
            "ci_low": np.clip(point - z * se, 0.0, None),
            "ci_high": point + z * se,
            "rank": _ranks(point[None, :])[0],
            "rank_ci_low": rank_low,
            "rank_ci_high": rank_high,
        }
    )


def _ranks(a: np.ndarray) -> np.ndarray:
    # Rank 1 = largest; ties broken by column order so ranks are a permutation and deterministic.
    order = np.argsort(-a, axis=1, kind="stable")
    ranks = np.empty_like(order)
    np.put_along_axis(ranks, order, np.arange(1, a.shape[1] + 1)[None, :].repeat(a.shape[0], 0), axis=1)
    return ranks


@dataclass(frozen=True)
class NullTest:
    """A feature's importance against its permutation null."""

    null_mean: float
    """Mean of the statistic over the permuted refits."""
    null_sd: float
    p: float
    """One-sided permutation p, ``(1 + exceed) / (draws + 1)``: never below what the draws resolve."""
    exceed: int
    """Null draws at or above the observed statistic."""


def permutation_p(exceed: int, draws: int) -> float:
    """The permutation p of ``exceed`` null draws at or above the observed statistic out of ``draws``
    (the observed statistic counts as one of the permutations, so p >= 1 / (draws + 1))."""
    return (1 + exceed) / (draws + 1)


def null_test(observed: float, draws: np.ndarray) -> NullTest:
    """Observed importance against its null draws (see the module docstring)."""
    draws = np.asarray(draws, float)
    exceed = int((draws >= observed).sum())
    sd = float(draws.std(ddof=1)) if len(draws) > 1 else 0.0
    return NullTest(float(draws.mean()), sd, permutation_p(exceed, len(draws)), exceed)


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
