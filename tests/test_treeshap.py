"""Exact SHAP values against a brute-force enumeration of every coalition (2^M) on small models.

The enumeration reads nothing of :mod:`shaprl_ray.analysis.treeshap`: the path-dependent value
function walks CatBoost's own JSON export tree by tree (root = the last split, a missing value
goes the way of the smallest value: CatBoost's ``nan_mode=Min``), and the interventional one
averages the model's own predictions over hybrid rows ``(x_S, b_-S)``. CatBoost's ``ShapValues``
(both modes) and this project's fast version must each match it to 1e-9.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from catboost import CatBoostRegressor, Pool

from shaprl_ray.analysis.treeshap import leaf_index, shap_interventional, shap_path_dependent, trees_of
from shaprl_ray.errors import DatasetError

TOL = 1e-9


@pytest.fixture(scope="module")
def model_and_data(tmp_path_factory: pytest.TempPathFactory):
    """30 trees of depth 5 on 4 features, one with 30% missing values and one used repeatedly."""
    rng = np.random.default_rng(3)
    n = 400
    X = pd.DataFrame(
        {
            "a": rng.uniform(0, 1, n),
            "b": rng.uniform(0, 1, n),
            "c": rng.normal(size=n),
            "d": rng.uniform(0, 1, n),
        }
    )
    X.loc[rng.random(n) < 0.3, "b"] = np.nan
    y = 3 * X["a"] + 2 * X["b"].fillna(-1) + X["c"] * X["a"] + np.sin(6 * X["a"]) + rng.normal(0, 0.1, n)
    model = CatBoostRegressor(
        iterations=30, depth=5, learning_rate=0.3, random_seed=0, thread_count=1, verbose=0, allow_writing_files=False
    )
    model.fit(X, y)
    path = tmp_path_factory.mktemp("treeshap") / "model.json"
    model.save_model(str(path), format="json")
    return model, X, y, json.loads(Path(path).read_text())


def _shapley(v, m: int) -> np.ndarray:
    """Shapley values of the game ``v(frozenset)`` over players 0..m-1, by the definition."""
    phi = np.zeros(m)
    for i in range(m):
        others = [j for j in range(m) if j != i]
        for size in range(m):
            w = math.factorial(size) * math.factorial(m - size - 1) / math.factorial(m)
            for S in itertools.combinations(others, size):
                phi[i] += w * (v(frozenset(S) | {i}) - v(frozenset(S)))
    return phi


def _goes_right(x: np.ndarray, split: dict) -> bool:
    value = x[split["float_feature_index"]]
    return bool(not np.isnan(value) and value > split["border"])  # nan_mode=Min: a NaN is below every border


def _path_value(tree: dict, x: np.ndarray, S: frozenset) -> float:
    """E[tree | x_S] by the path-dependent rule, walking from the root (the last split) down."""
    splits, values, weights = tree["splits"], tree["leaf_values"], tree["leaf_weights"]
    depth = len(splits)

    def walk(level: int, prefix: int) -> tuple[float, float]:  # (cover-weighted value, cover) of the node
        if level < 0:
            return values[prefix], weights[prefix]
        split = splits[level]
        children = [walk(level - 1, prefix | (b << level)) for b in (0, 1)]
        if split["float_feature_index"] in S:
            value, _ = children[int(_goes_right(x, split))]
            return value, children[0][1] + children[1][1]
        cover = children[0][1] + children[1][1]
        value = sum(v * c for v, c in children) / cover if cover > 0 else 0.0
        return value, cover

    return walk(depth - 1, 0)[0]


def test_path_dependent_values_match_brute_force(model_and_data) -> None:
    model, X, _y, data = model_and_data
    assert any(len({s["float_feature_index"] for s in t["splits"]}) < len(t["splits"]) for t in data["oblivious_trees"])
    scale, bias = data["scale_and_bias"]
    rows = X.to_numpy()[:12].copy()
    rows[0, 1] = np.nan  # a missing value among the explained rows for sure
    brute = np.array(
        [
            scale * sum(_shapley(lambda S, x=x, t=t: _path_value(t, x, S), 4) for t in data["oblivious_trees"])
            for x in rows
        ]
    )
    pool = Pool(pd.DataFrame(rows, columns=X.columns))
    catboost_values = np.asarray(model.get_feature_importance(pool, type="ShapValues"))[:, :-1]
    ours, expected = shap_path_dependent(trees_of(model, pool), leaf_index(model, pool))
    np.testing.assert_allclose(catboost_values, brute, atol=TOL, rtol=0)
    np.testing.assert_allclose(ours, brute, atol=TOL, rtol=0)
    np.testing.assert_allclose(expected + ours.sum(axis=1), model.predict(pool), atol=TOL, rtol=0)
    assert bias[0] != 0  # the expected value carries the model's bias


def test_interventional_values_match_brute_force(model_and_data) -> None:
    model, X, y, _data = model_and_data
    rows, background = X.iloc[:8].to_numpy(), X.iloc[100:140].to_numpy()

    def v(x: np.ndarray, S: frozenset) -> float:
        hybrid = background.copy()
        for j in S:
            hybrid[:, j] = x[j]
        return float(model.predict(pd.DataFrame(hybrid, columns=X.columns)).mean())

    brute = np.array([_shapley(lambda S, x=x: v(x, S), 4) for x in rows])
    pool = Pool(pd.DataFrame(rows, columns=X.columns), label=y[:8])
    reference = Pool(pd.DataFrame(background, columns=X.columns), label=y[100:140])
    catboost_values = np.asarray(model.get_feature_importance(pool, type="ShapValues", reference_data=reference))
    trees = trees_of(model, pool)
    ours, base = shap_interventional(trees, leaf_index(model, pool), leaf_index(model, reference))
    np.testing.assert_allclose(catboost_values[:, :-1], brute, atol=TOL, rtol=0)
    np.testing.assert_allclose(ours, brute, atol=TOL, rtol=0)
    np.testing.assert_allclose(base, model.predict(reference).mean(), atol=TOL, rtol=0)


def test_matched_backgrounds_explain_each_group_against_its_own_rows(model_and_data) -> None:
    model, X, _y, _data = model_and_data
    trees = trees_of(model, Pool(X))
    leaves = leaf_index(model, Pool(X))
    groups = (X["d"] > 0.5).to_numpy().astype(int)
    matched, base = shap_interventional(trees, leaves, leaves, groups, groups)
    for g in (0, 1):
        alone, alone_base = shap_interventional(trees, leaves[groups == g], leaves[groups == g])
        np.testing.assert_allclose(matched[groups == g], alone, atol=TOL, rtol=0)
        np.testing.assert_allclose(base[groups == g], alone_base, atol=TOL, rtol=0)
    np.testing.assert_allclose(base + matched.sum(axis=1), model.predict(X), atol=TOL, rtol=0)


def test_a_background_of_distinct_rows_weighted_by_counts_is_the_full_background(model_and_data) -> None:
    model, X, _y, _data = model_and_data
    trees = trees_of(model, Pool(X))
    distinct = leaf_index(model, Pool(X.iloc[:50]))
    counts = np.random.default_rng(1).integers(1, 4, len(distinct))
    groups = np.where(np.arange(50) % 3 == 0, "SAC", "PPO")
    full, full_base = shap_interventional(
        trees, distinct, np.repeat(distinct, counts, axis=0), groups, np.repeat(groups, counts)
    )
    weighted, weighted_base = shap_interventional(trees, distinct, distinct, groups, groups, counts)
    np.testing.assert_allclose(weighted, full, atol=TOL, rtol=0)
    np.testing.assert_allclose(weighted_base, full_base, atol=TOL, rtol=0)
    # Weights matter: unweighted, the same rows give other values.
    unweighted, _ = shap_interventional(trees, distinct, distinct, groups, groups)
    assert np.abs(unweighted - full).max() > 1e-3


def _categorical_model(one_hot_max_size: int) -> tuple[CatBoostRegressor, Pool]:
    rng = np.random.default_rng(5)
    n = 300
    X = pd.DataFrame({"algorithm": rng.choice(["PPO", "A2C", "SAC"], n), "a": rng.uniform(0, 1, n)})
    X.loc[X["algorithm"] != "SAC", "a"] = np.nan  # a hyperparameter only one algorithm has
    y = 2.0 * (X["algorithm"] == "SAC") + X["a"].fillna(0) + rng.normal(0, 0.1, n)
    data = Pool(X, label=y, cat_features=["algorithm"])
    model = CatBoostRegressor(
        iterations=20,
        depth=3,
        one_hot_max_size=one_hot_max_size,
        random_seed=0,
        thread_count=1,
        verbose=0,
        allow_writing_files=False,
    )
    return model.fit(data), data


def test_trees_are_read_as_catboost_exports_them(tmp_path: Path) -> None:
    model, data = _categorical_model(one_hot_max_size=16)
    path = tmp_path / "model.json"
    model.save_model(str(path), format="json")
    export = json.loads(path.read_text())
    flat = {
        ("FloatFeature", f["feature_index"]): f["flat_feature_index"] for f in export["features_info"]["float_features"]
    }
    flat |= {
        ("OneHotFeature", f["feature_index"]): f["flat_feature_index"]
        for f in export["features_info"]["categorical_features"]
    }
    key = {"FloatFeature": "float_feature_index", "OneHotFeature": "cat_feature_index"}
    expected = np.array(
        [[flat[(s["split_type"], s[key[s["split_type"]]])] for s in t["splits"]] for t in export["oblivious_trees"]]
    )
    trees = trees_of(model, data)
    assert set(expected.ravel()) == {0, 1}  # both the one-hot categorical and the float feature are split on
    np.testing.assert_array_equal(trees.level_feature, expected)
    scale, bias = export["scale_and_bias"]
    np.testing.assert_allclose(trees.values, scale * np.array([t["leaf_values"] for t in export["oblivious_trees"]]))
    np.testing.assert_allclose(trees.weights, np.array([t["leaf_weights"] for t in export["oblivious_trees"]]))
    assert trees.bias == pytest.approx(bias[0])
    # The trees reproduce the model: bias plus each row's leaf values is its prediction.
    leaves = leaf_index(model, data)
    predicted = trees.bias + trees.values[np.arange(trees.values.shape[0]), leaves].sum(axis=1)
    np.testing.assert_allclose(predicted, model.predict(data), atol=TOL, rtol=0)


def test_a_model_with_ctr_splits_is_refused() -> None:
    model, data = _categorical_model(one_hot_max_size=1)
    with pytest.raises(DatasetError, match="one-feature splits"):
        trees_of(model, data)
