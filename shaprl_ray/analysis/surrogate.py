"""The surrogate: a model from configuration to target, and the evidence for believing it.

The explained model is a :class:`catboost.CatBoostRegressor` with the algorithm (and the task and
direction, where the data holds more than one) as native categorical features; a hyperparameter
that an algorithm lacks is a missing value, which CatBoost sends down its own branch, rather than a
sentinel number that would sit on the same axis as real values.

Before any SHAP value is read, :func:`cross_validate` scores it with K-fold cross-validation
grouped by configuration (the seeds of one configuration never straddle train and test), beside
a constant predictor and the paper's surrogate (a scikit-learn random forest with the algorithm as
an integer) on the same folds. :func:`seed_variance` gives the share of the target's variance that
lies between seeds of one configuration: no surrogate of the configuration can explain it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from catboost import CatBoostRegressor, Pool
from sklearn.ensemble import RandomForestRegressor
from sklearn.metrics import mean_absolute_error, r2_score
from sklearn.model_selection import GroupKFold

from shaprl_ray.analysis.options import SurrogateParams
from shaprl_ray.errors import DatasetError
from shaprl_ray.vocab import ALGORITHMS, DIRECTIONS, HYPERPARAMETERS, POOL_KEYS, TASKS

# The setup keys (testbed, budget, twin_version) vary only where the analysis was asked to pool them.
CATEGORICAL = ("algorithm", "task", "direction", *POOL_KEYS)
# A surrogate must beat the constant predictor's cross-validated R^2 by this much to be believed.
MIN_R2_GAIN = 0.05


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


def forest_matrix(X: pd.DataFrame, features: FeatureSet) -> np.ndarray:
    """The paper's encoding for its random forest: categories as integer codes (PPO=0 ... SAC=3).

    Missing hyperparameters stay NaN, which scikit-learn's forests split on natively.
    """
    vocab = {"algorithm": ALGORITHMS, "task": TASKS, "direction": DIRECTIONS}
    Z = X.copy()
    for c in features.categorical:
        levels = vocab.get(c, sorted(set(Z[c])))  # the setup keys: their sorted values
        Z[c] = Z[c].map({v: i for i, v in enumerate(levels)}).astype(float)
    return Z.to_numpy(dtype=float)


def pool(X: pd.DataFrame, features: FeatureSet, y: np.ndarray | None = None) -> Pool:
    return Pool(X, label=y, cat_features=list(features.categorical))


def fit_catboost(X: pd.DataFrame, y: np.ndarray, features: FeatureSet, params: SurrogateParams) -> CatBoostRegressor:
    """Fit the explained surrogate on ``(X, y)``."""
    model = CatBoostRegressor(
        iterations=params.iterations,
        learning_rate=params.learning_rate,
        depth=params.depth,
        random_seed=params.seed,
        thread_count=params.threads,
        # One-hot the few-valued categoricals: exact, and far cheaper than CatBoost's target statistics.
        one_hot_max_size=16,
        allow_writing_files=False,
        verbose=0,
    )
    model.fit(pool(X, features, y))
    return model


def fit_forest(X: pd.DataFrame, y: np.ndarray, features: FeatureSet, params: SurrogateParams) -> RandomForestRegressor:
    """Fit the paper's surrogate: scikit-learn's default random forest on the integer encoding."""
    forest = RandomForestRegressor(n_estimators=params.forest_trees, random_state=params.seed, n_jobs=params.threads)
    forest.fit(forest_matrix(X, features), y)
    # Parallel prediction sums the trees in thread order, which changes the last bits between runs.
    forest.n_jobs = 1
    return forest


@dataclass
class CVScores:
    """Out-of-fold scores of the surrogate, the paper's forest and a constant, on the same folds.

    R^2 and MAE are computed once over all out-of-fold predictions (MAE in target units).
    """

    n_rows: int
    n_configs: int
    folds: int
    cv_r2: float
    cv_mae: float
    rf_cv_r2: float
    rf_cv_mae: float
    constant_cv_r2: float
    constant_cv_mae: float
    oof: np.ndarray = field(repr=False)

    @property
    def informative(self) -> bool:
        """Whether the surrogate predicts clearly better than the constant (:data:`MIN_R2_GAIN`) and
        better than the held-out mean (a positive R^2): otherwise its SHAP values explain noise."""
        return bool(self.cv_r2 > max(self.constant_cv_r2 + MIN_R2_GAIN, 0.0))

    def as_dict(self) -> dict[str, float | int | bool]:
        d = {k: v for k, v in self.__dict__.items() if k != "oof"}
        d["informative"] = self.informative
        return d


def folds_of(groups: np.ndarray, folds: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(train, test) row indices of K folds that keep every configuration in one fold."""
    n_groups = len(np.unique(groups))
    if n_groups < folds:
        raise DatasetError(f"{n_groups} configuration(s) cannot fill {folds} cross-validation folds")
    splitter = GroupKFold(n_splits=folds, shuffle=True, random_state=seed)
    return list(splitter.split(np.zeros(len(groups)), groups=groups))


def cross_validate(
    X: pd.DataFrame, y: np.ndarray, groups: np.ndarray, features: FeatureSet, params: SurrogateParams, folds: int = 5
) -> CVScores:
    """Grouped K-fold scores of CatBoost, the paper's forest and the training-fold mean.

    :param X: design matrix (:func:`design_matrix`).
    :param y: target per row.
    :param groups: configuration id per row; a configuration's seeds share a fold.
    :param folds: number of folds K.
    """
    y = np.asarray(y, dtype=float)
    oof = np.empty_like(y)
    oof_rf = np.empty_like(y)
    oof_const = np.empty_like(y)
    for train, test in folds_of(np.asarray(groups), folds, params.seed):
        Xtr, Xte = X.iloc[train], X.iloc[test]
        oof[test] = fit_catboost(Xtr, y[train], features, params).predict(pool(Xte, features))
        oof_rf[test] = fit_forest(Xtr, y[train], features, params).predict(forest_matrix(Xte, features))
        oof_const[test] = y[train].mean()
    return CVScores(
        n_rows=len(y),
        n_configs=len(np.unique(groups)),
        folds=folds,
        cv_r2=float(r2_score(y, oof)),
        cv_mae=float(mean_absolute_error(y, oof)),
        rf_cv_r2=float(r2_score(y, oof_rf)),
        rf_cv_mae=float(mean_absolute_error(y, oof_rf)),
        constant_cv_r2=float(r2_score(y, oof_const)),
        constant_cv_mae=float(mean_absolute_error(y, oof_const)),
        oof=oof,
    )


def seed_variance(y: np.ndarray, groups: np.ndarray) -> dict[str, float]:
    """How much of the target's variance lies between seeds of one configuration.

    Returns ``seed_variance_fraction`` (within-configuration sum of squares over the total) and
    ``r2_ceiling`` = 1 - that fraction: the R^2 of predicting every seed by its configuration's
    mean, the most a surrogate of the configuration can reach on these rows (it is optimistic for
    configurations with a single seed, which contribute no within-configuration variance). Both
    are NaN when no configuration has two seeds: the ceiling cannot be measured then.
    """
    s = pd.Series(np.asarray(y, dtype=float))
    g = pd.Series(np.asarray(groups))
    total = float(((s - s.mean()) ** 2).sum())
    within = float(((s - s.groupby(g).transform("mean")) ** 2).sum())
    repeated = bool((g.value_counts() > 1).any())
    fraction = within / total if total > 0 and repeated else float("nan")
    return {
        "seed_variance_fraction": fraction,
        "r2_ceiling": 1.0 - fraction,
        "seeds_per_config": float(g.value_counts().mean()),
    }
