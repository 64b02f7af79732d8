"""The surrogate: a model from configuration to target, and the evidence for believing it.

The explained model is a :class:`catboost.CatBoostRegressor` with the algorithm (and the task and
direction, where the data holds more than one) as native categorical features. A hyperparameter
that an algorithm lacks is a missing value, which CatBoost's default ``nan_mode=Min`` treats as
smaller than every real value: a sentinel at minus infinity on the hyperparameter's own axis, so a
split on ``tau`` also separates the on-policy algorithms (no ``tau``) from SAC and DDPG. The
explanation (:mod:`shaprl_ray.analysis.explanation`) accounts for that; the fit does not need to.

Before any SHAP value is read, the surrogate is scored by repeated K-fold cross-validation
grouped by configuration (the seeds of one configuration never straddle train and test), beside
baselines on the very same folds (:data:`BASELINES`): a constant, the mean per context cell, a
random forest on the same features and the paper's own surrogate as its code builds it.
:func:`compare` tests a difference of two models on those folds with the Nadeau-Bengio corrected
paired t-test. :func:`seed_variance` gives the share of the target's variance that lies between
seeds of one configuration, which no model of the configuration can explain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from catboost import CatBoostRegressor, Pool
from scipy import stats
from sklearn.ensemble import RandomForestRegressor
from sklearn.model_selection import GroupKFold

from shaprl_ray.analysis.options import SurrogateParams
from shaprl_ray.errors import DatasetError
from shaprl_ray.vocab import ALGORITHMS, DIRECTIONS, HYPERPARAMETERS, POOL_KEYS, TASKS

# The setup keys (testbed, budget, twin_version, backend) vary only where the analysis was asked to pool them.
CATEGORICAL = ("algorithm", "task", "direction", *POOL_KEYS)
#: Baselines scored on the surrogate's folds, in the order the report shows them.
BASELINES = ("constant", "context", "rf_same", "paper_rf")
#: The paper's random forests (SHAP-RLROBO, ``scripts/``), as its code builds them.
PAPER_FOREST = {
    # SHAPImpactExplainer (Pattern 1, per algorithm): sklearn's defaults on the algorithm's four
    # hyperparameters, per-seed rows, no task or direction.
    "algorithm": {"n_estimators": 100},
    # SHAPConfigAnalyzer (Pattern 4, all algorithms): seed-averaged rows, algorithm code + the
    # nine hyperparameters (NaN where absent), no task or direction, random_state=42.
    "pooled": {"n_estimators": 200, "max_depth": 10, "random_state": 42},
    # SHAPTransferExplainer (Pattern 3, per task x direction): algorithm code + hyperparameters,
    # NaN filled with 0 (n_steps, buffer_size) or the column's median, per-seed rows.
    "task_direction": {"n_estimators": 100, "max_depth": 10, "min_samples_split": 5},
}


@dataclass(frozen=True)
class FeatureSet:
    """The surrogate's inputs."""

    categorical: tuple[str, ...]
    """Categorical columns (algorithm, task, direction) that vary in the data."""
    numeric: tuple[str, ...]
    """Hyperparameter columns with at least one value in the data."""

    @property
    def names(self) -> list[str]:
        return [*self.categorical, *self.numeric]


def feature_set(frame: pd.DataFrame) -> FeatureSet:
    """The features of a surrogate fitted on ``frame``: varying categoricals, present hyperparameters."""
    categorical = tuple(c for c in CATEGORICAL if c in frame and frame[c].nunique() > 1)
    numeric = tuple(h for h in HYPERPARAMETERS if frame[h].notna().any())
    if not numeric:
        raise DatasetError("no hyperparameter column holds a value")
    return FeatureSet(categorical, numeric)


def design_matrix(frame: pd.DataFrame, features: FeatureSet) -> pd.DataFrame:
    """The CatBoost input: categoricals as strings, hyperparameters as floats with NaN where absent."""
    X = pd.DataFrame(index=frame.index)
    for c in features.categorical:
        X[c] = frame[c].astype(str)
    for h in features.numeric:
        X[h] = pd.to_numeric(frame[h], errors="coerce").astype(float)
    return X.reset_index(drop=True)


def _codes(X: pd.DataFrame, columns: tuple[str, ...] | list[str]) -> pd.DataFrame:
    """Categories as the paper's integer codes (PPO=0 ... SAC=3; a pooled setup key's sorted
    values; a declared testbed's own tasks and directions after the vocabulary's, sorted), numbers
    unchanged."""
    vocab = {"algorithm": ALGORITHMS, "task": TASKS, "direction": tuple(DIRECTIONS)}
    Z = X[list(columns)].copy()
    for c in Z.columns:
        if c in vocab or c in POOL_KEYS:
            known = vocab.get(c, ())
            levels = (*known, *sorted(set(Z[c].astype(str)) - set(known)))
            Z[c] = Z[c].astype(str).map({v: i for i, v in enumerate(levels)}).astype(float)
    return Z


def forest_matrix(X: pd.DataFrame, features: FeatureSet) -> np.ndarray:
    """The random forest's encoding of the surrogate's features: categories as integer codes.

    Missing hyperparameters stay NaN, which scikit-learn's forests split on natively.
    """
    return _codes(X, features.names).to_numpy(dtype=float)


def pool(X: pd.DataFrame, features: FeatureSet, y: np.ndarray | None = None) -> Pool:
    return Pool(X, label=y, cat_features=list(features.categorical))


def is_constant(y: np.ndarray) -> bool:
    """Whether ``y`` holds one value, up to floating-point rounding (a saturated return, a zero gap)."""
    y = np.asarray(y, dtype=float)
    return len(y) == 0 or float(np.ptp(y)) <= 1e-9 * max(1.0, float(np.max(np.abs(y))))


def fit_catboost(X: pd.DataFrame, y: np.ndarray, features: FeatureSet, params: SurrogateParams) -> CatBoostRegressor:
    """Fit the explained surrogate on ``(X, y)`` (single-threaded: the analysis runs fits side by side).

    A constant ``y`` (a task that saturates: every return at its maximum) gives the model that
    predicts it, with SHAP values of zero, rather than CatBoost's "All train targets are equal".
    """
    # A constant's gradients are all zero, which leaves MVS sampling nothing to sample.
    sampling = {"bootstrap_type": "No"} if is_constant(y) else {}
    model = CatBoostRegressor(
        iterations=params.iterations,
        learning_rate=params.learning_rate,
        depth=params.depth,
        border_count=params.border_count,
        random_seed=params.seed,
        thread_count=1,
        # One-hot the few-valued categoricals: exact, and far cheaper than CatBoost's target statistics.
        one_hot_max_size=16,
        allow_writing_files=False,
        allow_const_label=True,
        verbose=0,
        **sampling,
    )
    model.fit(pool(X, features, y))
    return model


def fit_forest(X: pd.DataFrame, y: np.ndarray, features: FeatureSet, params: SurrogateParams) -> RandomForestRegressor:
    """Fit the random forest on the surrogate's own features (the ``rf_same`` baseline)."""
    forest = RandomForestRegressor(n_estimators=params.forest_trees, random_state=params.seed, n_jobs=1)
    forest.fit(forest_matrix(X, features), y)
    return forest


def paper_forest_predict(
    scope_type: str,
    X: pd.DataFrame,
    y: np.ndarray,
    groups: np.ndarray,
    train: np.ndarray,
    test: np.ndarray,
    seed: int,
) -> np.ndarray:
    """Out-of-fold predictions of the paper's surrogate for ``scope_type`` (:data:`PAPER_FOREST`).

    :param X: the scope's design matrix (its rows, all folds).
    :param groups: configuration per row; the Pattern-4 forest is fitted on configuration means.
    :param train: training rows of the fold; ``test``: its test rows.
    :return: a prediction per test row.
    """
    settings = {"random_state": seed, "n_jobs": 1, **PAPER_FOREST[scope_type]}
    if scope_type == "algorithm":  # an algorithm scope's matrix holds that algorithm's hyperparameters only
        Z = X[[h for h in HYPERPARAMETERS if h in X]].to_numpy(dtype=float)
        forest = RandomForestRegressor(**settings).fit(Z[train], y[train])
        return forest.predict(Z[test])
    columns = [c for c in ("algorithm", *HYPERPARAMETERS) if c in X]
    Z = _codes(X, columns)
    if "algorithm" not in X:
        Z.insert(0, "algorithm", 0.0)  # one algorithm in the data: the paper's code column is constant
    if scope_type == "pooled":
        means = pd.DataFrame(Z.iloc[train]).assign(_y=y[train], _g=groups[train]).groupby("_g", sort=True).mean()
        forest = RandomForestRegressor(**settings).fit(means.drop(columns="_y").to_numpy(dtype=float), means["_y"])
        return forest.predict(Z.iloc[test].to_numpy(dtype=float))
    fill = {c: 0.0 if c in ("n_steps", "buffer_size", "algorithm") else Z[c].iloc[train].median() for c in Z}
    Z = Z.fillna(fill).fillna(0.0)  # a column with no value among the training rows: the paper's code leaves NaN
    forest = RandomForestRegressor(**settings).fit(Z.iloc[train].to_numpy(dtype=float), y[train])
    return forest.predict(Z.iloc[test].to_numpy(dtype=float))


def cell_means(cells: np.ndarray, y: np.ndarray, train: np.ndarray, test: np.ndarray) -> np.ndarray:
    """The ``context`` baseline: the training mean of each test row's cell (the overall training
    mean for a cell with no training row)."""
    means = pd.Series(y[train]).groupby(cells[train]).mean()
    return pd.Series(cells[test]).map(means).fillna(y[train].mean()).to_numpy(dtype=float)


def repeated_folds(
    groups: np.ndarray, folds: int, repeats: int, seed: int
) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """``repeats`` K-fold splits, each keeping every configuration in one fold: repeat r, fold k."""
    # Each configuration's rank among the sorted ids: the same folds as the ids themselves give
    # (GroupKFold shuffles the sorted distinct groups), without its per-fold isin over strings.
    labels, codes = np.unique(groups, return_inverse=True)
    if len(labels) < folds:
        raise DatasetError(f"{len(labels)} configuration(s) cannot fill {folds} cross-validation folds")
    out = []
    for r in range(repeats):
        splitter = GroupKFold(n_splits=folds, shuffle=True, random_state=seed + r)
        out.append(list(splitter.split(np.zeros(len(groups)), groups=codes.reshape(-1))))
    return out


def r2(y: np.ndarray, pred: np.ndarray) -> float:
    """Coefficient of determination of ``pred`` against ``y`` (NaN when ``y`` is constant)."""
    total = float(((y - y.mean()) ** 2).sum())
    return 1.0 - float(((y - pred) ** 2).sum()) / total if total > 0 else float("nan")


@dataclass(frozen=True)
class Comparison:
    """A paired comparison of two models' per-fold R^2 on the same folds (Nadeau & Bengio 2003)."""

    baseline: str
    diff: float
    """Mean per-fold R^2 of the surrogate minus the baseline's."""
    se: float
    """Corrected standard error of ``diff``: the folds' training sets overlap, so the naive one is too small."""
    p: float
    """Two-sided p-value of the corrected paired t-test (t with folds x repeats - 1 degrees of freedom)."""
    verdict: str
    """``better``, ``comparable`` or ``worse`` at level ``alpha``."""
    folds: int
    """Paired folds the test used."""


def corrected_se(per_fold: np.ndarray, test_share: float) -> float:
    """Nadeau-Bengio standard error of the mean of ``per_fold`` values from repeated K-fold CV.

    :param test_share: test rows over training rows of one fold (1 / (K - 1)).
    """
    j = len(per_fold)
    if j < 2:
        return float("nan")
    return float(np.sqrt((1.0 / j + test_share) * np.var(per_fold, ddof=1)))


def compare(baseline: str, ours: np.ndarray, theirs: np.ndarray, test_share: float, alpha: float) -> Comparison:
    """Corrected paired t-test of per-fold scores ``ours - theirs`` (one entry per shared fold)."""
    d = np.asarray(ours, float) - np.asarray(theirs, float)
    diff, se = float(d.mean()), corrected_se(d, test_share)
    if not np.isfinite(se) or se == 0:
        p = 1.0 if diff == 0 else 0.0
    else:
        p = float(2 * stats.t.sf(abs(diff) / se, df=len(d) - 1))
    verdict = "comparable" if p >= alpha else ("better" if diff > 0 else "worse")
    return Comparison(baseline, diff, se, p, verdict, len(d))


def seed_variance(y: np.ndarray, groups: np.ndarray) -> dict[str, float]:
    """How much of the target's variance lies between seeds of one configuration.

    With every configuration at the same seed count, one-way ANOVA: with ``MS_within = SS_within /
    (N - C)`` and ``MS_total = SS_total / (N - 1)`` over N rows in C configurations,
    ``seed_variance_fraction = MS_within / MS_total`` estimates the share of the variance of one
    seed's target that is seed noise, and ``r2_ceiling = 1 - that`` the intraclass correlation: the
    out-of-sample R^2 of the configurations' true means, the most any model of the configuration
    can reach on held-out configurations. (``1 - SS_within / SS_total`` would be the in-sample R^2
    of the sample means, which have seen each seed's noise: it overstates the ceiling, by about half
    the noise share with 3 seeds.)

    Where configurations lost seeds (failed trials), ANOVA weighs each configuration's noise by its
    surviving seeds, so the configurations that lose most, often the noisy ones, barely count and the
    ceiling reads high. Then each configuration with two seeds or more weighs the same: seed noise
    ``w = mean of s_c^2``, between-configuration variance ``b = var(means) - mean(s_c^2 / n_c)``, and
    the fraction ``w / (b + w)``. Both are NaN when no configuration has two seeds.
    """
    s = pd.Series(np.asarray(y, dtype=float))
    g = pd.Series(np.asarray(groups))
    counts = g.value_counts()
    n, c = len(s), len(counts)
    fraction = float("nan")
    if counts.nunique() == 1:
        total = float(((s - s.mean()) ** 2).sum())
        within = float(((s - s.groupby(g).transform("mean")) ** 2).sum())
        if n > c and total > 0:
            fraction = (within / (n - c)) / (total / (n - 1))
    else:
        per = s.groupby(g).agg(["mean", "var", "count"])
        per = per[per["count"] >= 2]
        if len(per) >= 2:
            noise = float(per["var"].mean())
            spread = float(per["mean"].var()) - float((per["var"] / per["count"]).mean()) + noise
            fraction = noise / spread if spread > 0 else float("nan")
    return {
        "seed_variance_fraction": fraction,
        "r2_ceiling": 1.0 - fraction,
        "seeds_per_config": float(counts.mean()),
    }
