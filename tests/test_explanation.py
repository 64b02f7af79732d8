"""SHAP values, the algorithm-matched background, interactions, jackknife intervals and the null."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from synthetic_results import synthetic_rows

from shaprl_ray.analysis.explanation import (
    MATCHED,
    PATH_DEPENDENT,
    feature_importance,
    importance,
    interaction_table,
    jackknife_intervals,
    null_test,
    shap_interactions,
    shap_method,
    shap_values,
)
from shaprl_ray.analysis.options import SurrogateParams
from shaprl_ray.analysis.surrogate import design_matrix, feature_set, fit_catboost, pool
from shaprl_ray.analysis.treeshap import leaf_index, shap_path_dependent, trees_of
from shaprl_ray.vocab import HYPERPARAMETERS

FAST = SurrogateParams(iterations=80)


def _frame(**kwargs) -> pd.DataFrame:
    frame = pd.DataFrame(synthetic_rows(**kwargs))
    for h in HYPERPARAMETERS:
        if h not in frame:
            frame[h] = np.nan
    return frame


def _fit(frame: pd.DataFrame, params: SurrogateParams = FAST):
    features = feature_set(frame)
    X = design_matrix(frame, features)
    return features, X, fit_catboost(X, frame["gap"].to_numpy(), features, params)


@pytest.fixture(scope="module")
def fitted():
    frame = _frame(configs=15)
    return (frame, *_fit(frame))


def test_efficiency_base_plus_shap_is_the_prediction(fitted) -> None:
    frame, features, X, model = fitted
    assert shap_method(features) == MATCHED
    r = shap_values(model, X, features)
    np.testing.assert_allclose(r.expected_value + r.values.sum(axis=1), model.predict(X), atol=1e-6)
    sac = frame[frame["algorithm"] == "SAC"].reset_index(drop=True)
    f_sac, X_sac, m_sac = _fit(sac)
    assert shap_method(f_sac) == PATH_DEPENDENT
    r = shap_values(m_sac, X_sac, f_sac)
    catboost = np.asarray(m_sac.get_feature_importance(pool(X_sac, f_sac), type="ShapValues"))
    np.testing.assert_allclose(r.values, catboost[:, :-1], atol=1e-9)
    np.testing.assert_allclose(r.expected_value, catboost[0, -1], atol=1e-9)


def test_an_absent_hyperparameter_gets_zero_and_the_algorithm_its_own_effect(fitted) -> None:
    frame, features, X, model = fitted
    r = shap_values(model, X, features)
    names = features.names
    ppo = (frame["algorithm"] == "PPO").to_numpy()
    np.testing.assert_allclose(r.values[ppo, names.index("ent_coef")], 0, atol=1e-9)
    np.testing.assert_allclose(r.values[~ppo, names.index("clip_range")], 0, atol=1e-9)
    # The algorithm's value: its rows' mean prediction minus the mean over all rows.
    pred = model.predict(X)
    for a in ("PPO", "SAC"):
        rows = (frame["algorithm"] == a).to_numpy()
        np.testing.assert_allclose(r.values[rows, names.index("algorithm")], pred[rows].mean() - pred.mean(), atol=1e-6)


def test_importance_averages_only_the_rows_where_the_feature_exists(fitted) -> None:
    # clip_range is PPO's alone: its zeros on the other algorithms' rows are no evidence of anything
    frame, features, X, model = fitted
    r = shap_values(model, X, features)
    j, ppo = features.names.index("clip_range"), (frame["algorithm"] == "PPO").to_numpy()
    assert importance(r)[j] == pytest.approx(np.abs(r.values[ppo, j]).mean())
    assert importance(r)[j] > 3 * np.abs(r.values[:, j]).mean()  # four algorithms: 4x the pooled mean
    lr = features.names.index("learning_rate")
    assert importance(r)[lr] == pytest.approx(np.abs(r.values[:, lr]).mean())


def test_no_hyperparameter_carries_the_algorithms_effect() -> None:
    # Known answer: only the algorithm matters (offsets 0/50/400/450, noise 20).
    frame = _frame(configs=30, effect="algorithm", noise=20.0)
    features, X, model = _fit(frame, SurrogateParams())
    names = features.names
    r = shap_values(model, X, features)
    per_feature = importance(r)
    assert per_feature[names.index("algorithm")] > 150
    for h in features.numeric:
        assert per_feature[names.index(h)] < 10, (h, per_feature[names.index(h)])
    sac = (frame["algorithm"] == "SAC").to_numpy()
    assert np.abs(r.values[sac, names.index("tau")]).mean() < 10
    # The path-dependent values (the paper's and CatBoost's default) credit tau with the contrast.
    path, _ = shap_path_dependent(trees_of(model, pool(X, features)), leaf_index(model, pool(X, features)))
    assert np.abs(path[sac, names.index("tau")]).mean() > 50


def test_one_feature_importance_equals_the_full_computation(fitted) -> None:
    frame, features, X, model = fitted
    full = importance(shap_values(model, X, features))
    for f in ("learning_rate", "tau", "algorithm", "direction"):
        assert feature_importance(model, X, features, f) == pytest.approx(full[features.names.index(f)], abs=1e-9)
    # One algorithm: the path-dependent values, for every feature.
    sac = frame[frame["algorithm"] == "SAC"].reset_index(drop=True)
    features, X, model = _fit(sac)
    assert shap_method(features) == PATH_DEPENDENT
    full = importance(shap_values(model, X, features))
    assert full.min() > 0  # every feature is split on: none is trivially 0 on both sides
    for f in features.names:
        assert feature_importance(model, X, features, f) == pytest.approx(full[features.names.index(f)], abs=1e-9)


def test_interaction_rows_sum_to_path_dependent_shap_values(fitted) -> None:
    frame, _features, _X, _model = fitted
    sac = frame[frame["algorithm"] == "SAC"].reset_index(drop=True)
    features, X, model = _fit(sac)
    sub = X.iloc[:40].reset_index(drop=True)
    inter = shap_interactions(model, sub, features)
    np.testing.assert_allclose(inter.sum(axis=2), shap_values(model, sub, features).values, atol=1e-6)
    table = interaction_table(features.names, inter)
    assert len(table) == len(features.names) * (len(features.names) - 1) // 2


def test_jackknife_intervals_scale_the_spread_of_subsample_refits() -> None:
    rng = np.random.default_rng(0)
    point = np.array([10.0, 5.0, 1.0])
    replicates = point + rng.normal(0, [1.0, 0.5, 0.1], size=(25, 3))
    table = jackknife_intervals(point, replicates, held_out_share=0.2, n_draws=400, seed=1)
    # delete-d jackknife: se^2 = (n - d) / d * mean squared deviation = 4 x for d = n / 5
    spread = np.sqrt(((replicates - replicates.mean(axis=0)) ** 2).mean(axis=0))
    np.testing.assert_allclose(table["se"], 2 * spread)
    # a t interval with 24 degrees of freedom: the practitioner's 5 fold models get t_4 = 2.78, not 1.96
    np.testing.assert_allclose(table["ci_high"] - point, stats.t.ppf(0.975, 24) * table["se"])
    assert (table["ci_low"] < point).all() and (point < table["ci_high"]).all()
    assert table["rank"].tolist() == [1, 2, 3] and table["rank_ci_high"].tolist() == [1, 2, 3]
    again = jackknife_intervals(point, replicates, held_out_share=0.2, n_draws=400, seed=1)
    pd.testing.assert_frame_equal(table, again)


def test_null_test() -> None:
    rng = np.random.default_rng(0)
    null = rng.lognormal(np.log(10), 0.1, 20)
    # Far above every draw, yet 20 draws resolve p = 1/21 and no less: no tail model extrapolates.
    above = null_test(30.0, null)
    assert (above.exceed, above.p) == (0, pytest.approx(1 / 21))
    inside = null_test(10.0, null)
    assert inside.exceed > 0 and inside.p == pytest.approx((1 + inside.exceed) / 21) and inside.p > 0.2
