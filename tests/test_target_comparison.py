"""Which target: best configurations across targets, importance ranks, SHAP additivity of the gap."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from shaprl_ray.analysis.explanation import shap_values
from shaprl_ray.analysis.options import SurrogateParams
from shaprl_ray.analysis.surrogate import FeatureSet, design_matrix, fit_catboost
from shaprl_ray.analysis.target_comparison import GAP_FROM_RETURNS, compare_targets, shap_additivity
from shaprl_ray.vocab import TABLE1

SPACE = TABLE1["PPO"]
CONTEXTS = pd.DataFrame({"task": ["Hopper", "Hopper"], "direction": ["mj2pb", "pb2mj"]})


def _u_lr(frame: pd.DataFrame) -> np.ndarray:
    r = SPACE["learning_rate"]
    return (np.log(frame["learning_rate"].to_numpy(dtype=float)) - np.log(r.low)) / (np.log(r.high) - np.log(r.low))


def j_source(frame: pd.DataFrame) -> np.ndarray:
    return 1000 * _u_lr(frame)


def j_target(frame: pd.DataFrame) -> np.ndarray:
    # Half of what was learned survives the change of engine, and a long horizon costs a little.
    return 500 * _u_lr(frame) - 50 * (frame["gamma"].to_numpy(dtype=float) - 0.8)


def gap(frame: pd.DataFrame) -> np.ndarray:
    return j_source(frame) - j_target(frame)


def test_the_best_gap_is_the_policy_that_learned_least() -> None:
    result = compare_targets(
        {"gap": gap, "j_target": j_target, "j_source": j_source},
        {"gap": True, "j_target": False, "j_source": False},
        "PPO",
        SPACE,
        CONTEXTS,
        n_candidates=500,
    )
    assert result.targets == ["gap", "j_target", "j_source", GAP_FROM_RETURNS]
    best = {b.target: b for b in result.best}
    assert best["gap"].config["learning_rate"] < 1.2e-4  # the lowest learning rate: nothing learned
    assert best["gap"].percentile["gap"] == 1.0
    assert best["gap"].percentile["j_target"] < 0.01  # ... and the worst J_target of all candidates
    assert best["j_target"].config["learning_rate"] > 8e-3
    assert best["j_target"].percentile["gap"] < 0.01
    # The returns' surrogates imply exactly this gap: same ranking, same best configuration.
    assert result.gap_from_returns_spearman == pytest.approx(1.0)
    assert best[GAP_FROM_RETURNS].config == best["gap"].config
    assert best["gap"].predicted == pytest.approx(gap(pd.DataFrame([best["gap"].config]))[0])
    assert result.importance is None and result.candidates == 500


def test_importance_ranks_are_compared_across_targets() -> None:
    result = compare_targets(
        {"gap": gap, "j_target": j_target},
        {"gap": True, "j_target": False},
        "PPO",
        SPACE,
        CONTEXTS,
        importance={
            "gap": {"learning_rate": 5.0, "gamma": 1.0, "clip_range": 0.1, "n_steps": 0.2},
            "j_target": {"learning_rate": 1.0, "gamma": 5.0, "clip_range": 0.1, "n_steps": 0.2},
        },
        n_candidates=50,
    )
    assert result.gap_from_returns_spearman is None
    assert result.importance is not None
    assert result.importance.top == {"gap": "learning_rate", "j_target": "gamma"}
    assert result.importance.spearman["gap~j_target"] == pytest.approx(0.8)  # two swapped of four


def test_shap_of_a_modelled_gap_is_close_to_the_difference_of_the_returns_shap() -> None:
    """Three CatBoost surrogates of the same rows: SHAP is linear in the model, and a gap model
    that learns J_S - J_T well has SHAP values near SHAP(J_S) - SHAP(J_T)."""
    rng = np.random.default_rng(0)
    n = 600
    frame = pd.DataFrame(
        {
            "learning_rate": np.exp(rng.uniform(np.log(1e-4), np.log(1e-2), n)),
            "gamma": rng.uniform(0.8, 0.999, n),
            "clip_range": rng.uniform(0.1, 0.3, n),
            "n_steps": rng.choice([128, 512, 1024, 2048], n).astype(float),
        }
    )
    features = FeatureSet((), tuple(SPACE))
    X = design_matrix(frame, features)
    params = SurrogateParams(iterations=150)
    values = {}
    for name, f in (("gap", gap), ("source", j_source), ("target", j_target)):
        model = fit_catboost(X, f(frame) + rng.normal(0, 5, n), features, params)
        values[name] = shap_values(model, X, features).values
    result = shap_additivity(features.names, values["gap"], values["source"], values["target"])
    assert result.correlation["learning_rate"] > 0.98
    assert result.relative_error["learning_rate"] < 0.2
    exact = shap_additivity(["a"], np.array([[1.0], [-1.0]]), np.array([[3.0], [0.0]]), np.array([[2.0], [1.0]]))
    assert exact.correlation["a"] == pytest.approx(1.0) and exact.relative_error["a"] == 0.0
