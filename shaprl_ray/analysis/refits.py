"""Every model fit of an analysis, as seeded independent tasks, run inline or in worker processes.

An analysis refits its surrogates thousands of times (repeated cross-validation, the permutation
test of the CV score, the importance nulls), each fit single-threaded. :class:`Runner` runs the
tasks in ``threads`` worker processes (or inline for 1) and returns their results in submission
order; a task's randomness comes from :func:`~shaprl_ray.common.seeded_rng` of its own name, so the
numbers do not depend on the number of workers or on which worker ran what.

The tasks:

- :func:`fold_task`: one cross-validation fold: CatBoost's out-of-fold predictions, its
  importances on its own training rows (the jackknife's replicates), its held-out permutation
  importances (:mod:`~shaprl_ray.analysis.heldout_importance`), its predictions of the
  selection candidates, and, in the first ``forest_repeats`` repeats, both random forests'.
- :func:`permutation_task`: the first repeat's K-fold CV with the hyperparameters permuted across
  configurations (seeds together) within the context cells: one draw of the CV score's null.
- :func:`null_task`: one refit with one feature permuted the same way: a draw of its importance's null.
- :func:`final_task`: the full-data surrogate, its SHAP values, interaction values and the
  surrogates of the source and target returns.
- :func:`practice_task`: the practitioner's stage of one algorithm scope
  (:func:`~shaprl_ray.analysis.practice.practice_stage`) on the full-data surrogate and the first
  repeat's fold models the tasks above fitted (:func:`fold_task` returns those models where the
  scope has ``practice`` set); it fits only what they did not: the leave-one-task-out,
  leave-one-direction-out and per-context surrogates and the other targets' full-data surrogates.
"""

from __future__ import annotations

import functools
import time
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

# loky (scikit-learn's process pool, through joblib) starts fresh interpreters, never a fork of a
# process holding CatBoost's threads, and unlike multiprocessing's spawn it does not re-run the
# caller's __main__ script in them: the analysis may be called from any script.
from joblib.externals.loky import ProcessPoolExecutor
from threadpoolctl import threadpool_limits

from shaprl_ray.analysis.explanation import (
    feature_importance,
    importance,
    shap_interactions,
    shap_values,
    subsample,
)
from shaprl_ray.analysis.heldout_importance import permute_within, permuted_increase
from shaprl_ray.analysis.options import PracticeOptions, SurrogateParams
from shaprl_ray.analysis.practice import FittedScope, StageResult, jackknife, practice_stage
from shaprl_ray.analysis.surface import Predict
from shaprl_ray.analysis.surrogate import (
    FeatureSet,
    design_matrix,
    feature_set,
    fit_catboost,
    fit_forest,
    forest_matrix,
    is_constant,
    paper_forest_predict,
    pool,
)
from shaprl_ray.common import seeded_rng
from shaprl_ray.vocab import Range


@dataclass
class ScopeData:
    """What the tasks of one scope need (shipped once to every worker)."""

    name: str
    scope_type: str
    X: pd.DataFrame
    """The scope's design matrix."""
    y: np.ndarray
    groups: np.ndarray
    """Configuration id per row."""
    features: FeatureSet
    cells: np.ndarray
    """Each row's cell of the scope's categorical features (the hyperparameters are permuted within)."""
    strata: dict[str, np.ndarray]
    """Per feature, the cell each row's configuration is permuted within (the other categoricals)."""
    folds: list[list[tuple[np.ndarray, np.ndarray]]]
    params: SurrogateParams
    forest_repeats: int
    seed: int
    interaction_rows: int | None = None
    interactions: bool = True
    """Whether an algorithm scope's full-data fit explains interactions too (not at the other budgets)."""
    candidates: dict[str, pd.DataFrame] = field(default_factory=dict)
    """Per algorithm, the candidates' design matrix (candidate x context, context fastest)."""
    returns: dict[str, np.ndarray] = field(default_factory=dict)
    """``j_source`` and ``j_target`` per row, for the selections' return surrogates."""
    practice: PracticeOptions | None = None
    """Set where the practitioner's stage runs on this scope (an algorithm's)."""
    rows: pd.DataFrame | None = None
    """The scope's rows in the dataset's columns (the practitioner's stage reads them)."""
    space: dict[str, Range] = field(default_factory=dict)
    """The algorithm's effective space (the practitioner's games search it)."""
    defaults: dict[str, Any] = field(default_factory=dict)
    """The algorithm's constructor defaults (where the practitioner's games start), read in the
    main process: a declared algorithm's come from its class, which imports its library."""
    other_targets: dict[str, np.ndarray] = field(default_factory=dict)
    """Per row, the targets other than the analysed one and the returns, for the target comparison."""
    first_row: np.ndarray = field(init=False)
    """Each configuration's first row (configurations in the order of their sorted ids)."""
    configuration: np.ndarray = field(init=False)
    """Each row's configuration, as a position in ``first_row``."""

    def __post_init__(self) -> None:
        _, self.first_row, configuration = np.unique(self.groups, return_index=True, return_inverse=True)
        self.configuration = configuration.reshape(-1)


_DATA: dict[str, ScopeData] = {}


def _install(data: dict[str, ScopeData]) -> None:
    """Worker initializer: the scopes' data, and one BLAS thread (the workers are the parallelism)."""
    _DATA.clear()
    _DATA.update(data)
    threadpool_limits(1)


def installed(scope: str) -> ScopeData:
    """The data of ``scope`` that :class:`Runner` installed in this process (for tasks of other modules)."""
    return _DATA[scope]


def permute(d: ScopeData, columns: list[str], strata: np.ndarray, rng: np.random.Generator) -> pd.DataFrame:
    """``d.X`` with ``columns`` permuted across configurations within ``strata`` (seeds stay together)."""
    first, inverse = d.first_row, d.configuration
    order = permute_within(strata[first], rng)
    X = d.X.copy()
    X[columns] = d.X[columns].iloc[first[order][inverse]].to_numpy()
    return X


def fold_task(scope: str, r: int, k: int) -> dict[str, Any]:
    """One fold of the repeated cross-validation (see the module docstring)."""
    d = _DATA[scope]
    train, test = d.folds[r][k]
    X_train = d.X.iloc[train].reset_index(drop=True)
    model = fit_catboost(X_train, d.y[train], d.features, d.params)
    X_test = d.X.iloc[test].reset_index(drop=True)
    out: dict[str, Any] = {
        "catboost": np.asarray(model.predict(pool(X_test, d.features))),
        "test": test,
        "heldout": permuted_increase(
            lambda X: model.predict(pool(X, d.features)),
            X_test,
            d.y[test],
            d.groups[test],
            {f: d.strata[f][test] for f in d.features.names},
            d.features.names,
            d.seed,
            scope,
            str(r),
            str(k),
        ),
        "importance": importance(shap_values(model, X_train, d.features)),
        "candidates": {a: np.asarray(model.predict(pool(c, d.features))) for a, c in d.candidates.items()},
    }
    if d.practice is not None:
        out["model"] = model  # the practitioner's stage cross-fits its games on every repeat's fold models
    if r < d.forest_repeats:
        forest = fit_forest(X_train, d.y[train], d.features, d.params)
        out["rf_same"] = forest.predict(forest_matrix(d.X.iloc[test], d.features))
        out["paper_rf"] = paper_forest_predict(d.scope_type, d.X, d.y, d.groups, train, test, d.params.seed)
    return out


def permutation_task(scope: str, b: int) -> np.ndarray:
    """:func:`permuted_oof` of an installed scope."""
    return permuted_oof(_DATA[scope], b)


def permuted_oof(d: ScopeData, b: int) -> np.ndarray:
    """Out-of-fold predictions of the first repeat with the hyperparameters permuted (draw ``b``)."""
    rng = seeded_rng(d.seed, "permutation", d.name, str(b))
    X = permute(d, list(d.features.numeric), d.cells, rng)
    oof = np.empty_like(d.y)
    for train, test in d.folds[0]:
        model = fit_catboost(X.iloc[train], d.y[train], d.features, d.params)
        oof[test] = model.predict(pool(X.iloc[test], d.features))
    return oof


def null_task(scope: str, feature: str, b: int) -> float:
    """The importance of ``feature`` after permuting it across configurations and refitting (draw ``b``)."""
    d = _DATA[scope]
    rng = seeded_rng(d.seed, "null", scope, feature, str(b))
    X = permute(d, [feature], d.strata[feature], rng)
    model = fit_catboost(X, d.y, d.features, d.params)
    return feature_importance(model, X, d.features, feature)


def final_task(scope: str) -> dict[str, Any]:
    """The full-data surrogate with its SHAP values (and interactions, returns surrogates)."""
    d = _DATA[scope]
    model = fit_catboost(d.X, d.y, d.features, d.params)
    result = shap_values(model, d.X, d.features)
    out: dict[str, Any] = {"model": model, "shap": result, "importance": importance(result)}
    if d.scope_type == "algorithm" and d.interactions:
        idx = subsample(len(d.X), d.interaction_rows, d.seed)
        out["interaction_rows"] = idx
        out["interactions"] = shap_interactions(model, d.X.iloc[idx].reset_index(drop=True), d.features)
    out["returns"] = {
        name: fit_catboost(d.X, values, d.features, d.params)
        for name, values in d.returns.items()
        if np.isfinite(values).all()
    }
    return out


def _predictor(model: Any, features: FeatureSet) -> Predict:
    """A fitted CatBoost model as a function of rows in the dataset's columns."""
    return lambda rows: np.asarray(model.predict(pool(design_matrix(rows, features), features)))


def _fit_predictor(X: pd.DataFrame, y: np.ndarray, features: FeatureSet, params: SurrogateParams) -> Predict:
    """:func:`_predictor` of a surrogate fitted on (X, y); the mean of y where CatBoost refuses to fit:
    every y the same, or every feature constant (a small study's context with one configuration)."""
    if is_constant(y) or (X.nunique(dropna=False) <= 1).all():
        value = float(np.mean(y))
        return lambda rows: np.full(len(rows), value)
    return _predictor(fit_catboost(X, y, features, params), features)


def _fitter(d: ScopeData, without: str) -> Any:
    """Fits the scope's surrogate on (rows, target) without the categorical feature ``without``."""

    def fit(rows: pd.DataFrame, y: np.ndarray) -> Predict:
        found = feature_set(rows)
        features = FeatureSet(tuple(c for c in found.categorical if c != without), found.numeric)
        return _fit_predictor(design_matrix(rows, features), y, features, d.params)

    return fit


def practice_task(
    scope: str,
    target: str,
    lower_is_better: dict[str, bool],
    model: Any,
    fold_models: list[Any],
    oof: np.ndarray,
    mean_abs_shap: dict[str, float],
    returns: dict[str, Any],
) -> StageResult:
    """The practitioner's stage of one algorithm scope (see the module docstring).

    :param model: the full-data surrogate (:func:`final_task`'s).
    :param fold_models: every repeat's fold models (:func:`fold_task`'s), repeat by repeat in the order
        of the folds.
    :param oof: (repeats, rows) out-of-fold predictions of every repeat.
    :param mean_abs_shap: the full-data surrogate's mean |SHAP| per feature (:func:`final_task`'s).
    :param returns: :func:`final_task`'s surrogates of the returns (reused for the target comparison).
    """
    d = _DATA[scope]
    assert d.practice is not None and d.rows is not None, f"scope {scope} was not prepared for the practice stage"
    features, (algorithm,) = d.features, d.rows["algorithm"].unique()
    others = {name: _predictor(m, features) for name, m in returns.items()}
    for name, values in d.other_targets.items():
        ok = np.isfinite(values)
        if ok.sum() >= 2 and name not in others:
            others[name] = _fit_predictor(d.X[ok], values[ok], features, d.params)
    first, k = d.folds[0], len(d.folds[0])
    predicts = [_predictor(m, features) for m in fold_models]
    n_cfg = len(d.first_row)
    held_out = float(np.mean([len(np.unique(d.groups[test])) for _, test in first])) / n_cfg
    fitted = FittedScope(
        algorithm=algorithm,
        rows=d.rows,
        y=d.y,
        predict=_predictor(model, features),
        folds=[(f, test) for f, (_, test) in zip(predicts[:k], first, strict=True)],
        oof=oof,
        refit=lambda column: _fitter(d, column),
        mean_abs_shap=mean_abs_shap,
        others=others,
        repeats=[predicts[i : i + k] for i in range(0, len(predicts), k)],
    )
    interval = functools.partial(jackknife, held_out_share=held_out)
    return practice_stage(fitted, d.space, target, lower_is_better, interval, d.practice, d.seed, d.defaults)


@dataclass
class Runner:
    """Runs tasks over the installed scopes, inline (``workers`` 1) or in worker processes."""

    data: dict[str, ScopeData]
    workers: int
    cpu: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    """CPU seconds per task kind (the tasks' own clocks, summed over workers)."""

    def __enter__(self) -> Runner:
        if self.workers > 1:
            self._pool: ProcessPoolExecutor | None = ProcessPoolExecutor(
                max_workers=self.workers, initializer=_install, initargs=(self.data,)
            )
        else:
            self._pool = None
            self._limits = threadpool_limits(1)
            _install(self.data)
        return self

    def __exit__(self, kind: object, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, kill_workers=kind is not None)
        else:
            self._limits.unregister()
            _DATA.clear()

    def submit(self, kind: str, fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]]) -> Callable[[], list[Any]]:
        """Start ``fn(*args)`` for every ``args`` of ``calls``; calling the result waits for their
        values, in the order of ``calls`` (so every kind of task can be queued before any is awaited)."""
        if self._pool is None:
            results = [_timed(fn, *args) for args in calls]
            self.cpu[kind] += sum(seconds for _, seconds in results)
            values = [value for value, _ in results]
            return lambda: values
        futures = [self._pool.submit(_timed, fn, *args) for args in calls]

        def collect() -> list[Any]:
            results = [f.result() for f in futures]
            self.cpu[kind] += sum(seconds for _, seconds in results)
            return [value for value, _ in results]

        return collect


def _timed(fn: Callable[..., Any], *args: Any) -> tuple[Any, float]:
    start = time.process_time()
    return fn(*args), time.process_time() - start
