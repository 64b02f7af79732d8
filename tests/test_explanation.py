"""TreeSHAP values: efficiency, interactions, absent-hyperparameter grouping and the bootstrap."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from synthetic_results import synthetic_rows

from shaprl_ray.analysis.explanation import (
    ALGORITHM_GROUP,
    bootstrap_importance,
    group_absent,
    interaction_table,
    shap_interactions,
    shap_values,
)
from shaprl_ray.analysis.options import SurrogateParams
from shaprl_ray.analysis.surrogate import design_matrix, feature_set, fit_catboost

FAST = SurrogateParams(iterations=80)


@pytest.fixture(scope="module")
def fitted():
    frame = pd.DataFrame(synthetic_rows(configs=15))
    features = feature_set(frame)
    X = design_matrix(frame, features)
    model = fit_catboost(X, frame["gap"].to_numpy(), features, FAST)
    return frame, features, X, model


def test_efficiency_base_plus_shap_is_the_prediction(fitted) -> None:
    _frame, features, X, model = fitted
    r = shap_values(model, X, features)
    np.testing.assert_allclose(r.expected_value + r.values.sum(axis=1), model.predict(X), rtol=1e-6, atol=1e-6)


def test_native_values_agree_with_shap_tree_explainer(fitted) -> None:
    import shap

    _frame, features, X, model = fitted
    r = shap_values(model, X.iloc[:50], features)
    theirs = shap.TreeExplainer(model).shap_values(X.iloc[:50])
    np.testing.assert_allclose(r.values, theirs, atol=1e-6)


def test_interaction_rows_sum_to_shap_values(fitted) -> None:
    _frame, features, X, model = fitted
    sub = X.iloc[:40].reset_index(drop=True)
    inter = shap_interactions(model, sub, features)
    np.testing.assert_allclose(inter.sum(axis=2), shap_values(model, sub, features).values, atol=1e-6)
    table = interaction_table(features.names, inter)
    assert len(table) == len(features.names) * (len(features.names) - 1) // 2


def test_absent_hyperparameters_earn_no_credit_of_their_own(fitted) -> None:
    frame, features, X, model = fitted
    r = shap_values(model, X, features)
    names, grouped = group_absent(r)
    np.testing.assert_allclose(grouped.sum(axis=1), r.values.sum(axis=1))
    ppo = (frame["algorithm"] == "PPO").to_numpy()
    assert np.all(grouped[ppo, names.index("ent_coef")] == 0)
    assert np.all(grouped[~ppo, names.index("clip_range")] == 0)
    assert ALGORITHM_GROUP in names


def test_bootstrap_ranks_the_real_driver_first_with_intervals(fitted) -> None:
    frame, features, X, model = fitted
    names, grouped = group_absent(shap_values(model, X, features))
    table = bootstrap_importance(names, grouped, frame["config_id"].to_numpy(), n_boot=100, seed=1)
    top = table.iloc[0]
    assert top["feature"] == "learning_rate" and top["rank_ci_high"] == 1
    assert (table["ci_low"] <= table["mean_abs_shap"]).all() and (table["mean_abs_shap"] <= table["ci_high"]).all()
    lr = table.set_index("feature").loc["learning_rate", "mean_abs_shap"]
    assert lr > 5 * table.set_index("feature").loc["vf_coef", "mean_abs_shap"]
    again = bootstrap_importance(names, grouped, frame["config_id"].to_numpy(), n_boot=100, seed=1)
    pd.testing.assert_frame_equal(table, again)
