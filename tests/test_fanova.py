"""fANOVA variance shares against closed forms; permutation importance; the comparison of measures."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest

from shaprl_ray.analysis.fanova import compare_importances, fanova, permutation_importance
from shaprl_ray.analysis.surface import ALL_CONTEXTS
from shaprl_ray.vocab import TABLE1, Range

CONTEXTS = pd.DataFrame({"task": ["Hopper", "Walker2d"], "direction": ["mj2pb", "mj2pb"]})
SPACE = TABLE1["A2C"]


def _unit(frame: pd.DataFrame, name: str) -> np.ndarray:
    r = SPACE[name]
    v = frame[name].to_numpy(dtype=float)
    if r.log:
        return (np.log(v) - np.log(r.low)) / (np.log(r.high) - np.log(r.low))
    return (v - r.low) / (r.high - r.low)


def test_a_product_splits_into_two_main_effects_and_their_interaction() -> None:
    """f = u_lr * u_gamma on Table 1's unit scale: with the grid's variance s of u, each main effect
    holds s/4 and the pair s^2 (as points grow: 3/7, 3/7 and 1/7 of the variance)."""
    points = 20

    def f(frame: pd.DataFrame) -> np.ndarray:
        scale = np.where(frame["task"] == "Hopper", 1.0, 10.0)  # a context scales f, not its shares
        return scale * _unit(frame, "learning_rate") * _unit(frame, "gamma")

    results = fanova(f, "A2C", SPACE, CONTEXTS, points=points)
    assert [r.context for r in results] == ["Hopper/mj2pb", "Walker2d/mj2pb", ALL_CONTEXTS]
    s = 1 / 12 - 1 / (12 * points**2)  # variance of the midpoints (k + 0.5) / points
    total = s / 2 + s**2
    for r in results:
        assert r.main["learning_rate"] == pytest.approx(s / 4 / total, abs=1e-12)
        assert r.main["gamma"] == pytest.approx(s / 4 / total, abs=1e-12)
        assert r.main["gae_lambda"] == pytest.approx(0.0, abs=1e-12)
        pair = {(p.a, p.b): p.share for p in r.pairs}
        assert pair[("learning_rate", "gamma")] == pytest.approx(s**2 / total, abs=1e-12)
        assert pair[("gae_lambda", "vf_coef")] == pytest.approx(0.0, abs=1e-12)
        assert r.higher_order == pytest.approx(0.0, abs=1e-12)
        # Sobol's total index: the main effect and the one interaction.
        assert r.total["learning_rate"] == pytest.approx((s / 4 + s**2) / total, abs=1e-12)
    assert results[1].variance == pytest.approx(100 * results[0].variance)
    assert s / 4 / total == pytest.approx(3 / 7, abs=0.01)


def test_shares_of_an_arbitrary_table_match_the_definition() -> None:
    """A random function of three listed hyperparameters: the parts computed by definition (nested
    sums over the grid) give the same shares, and all seven parts add up to the variance."""
    space = {"a": Range.choice([1, 2, 3]), "b": Range.choice([1, 2]), "c": Range.choice([1, 2, 3, 4])}
    table = np.random.default_rng(0).normal(size=(3, 2, 4))

    def f(frame: pd.DataFrame) -> np.ndarray:
        return table[frame["a"].astype(int) - 1, frame["b"].astype(int) - 1, frame["c"].astype(int) - 1]

    [r, _] = fanova(f, "X", space, CONTEXTS.iloc[:1])
    f0 = table.mean()
    ma, mb, mc = table.mean(axis=(1, 2)) - f0, table.mean(axis=(0, 2)) - f0, table.mean(axis=(0, 1)) - f0
    ab = np.array([[table[i, j].mean() - f0 - ma[i] - mb[j] for j in range(2)] for i in range(3)])
    ac = np.array([[table[i, :, k].mean() - f0 - ma[i] - mc[k] for k in range(4)] for i in range(3)])
    bc = np.array([[table[:, j, k].mean() - f0 - mb[j] - mc[k] for k in range(4)] for j in range(2)])
    abc = np.empty_like(table)
    for i, j, k in itertools.product(range(3), range(2), range(4)):
        abc[i, j, k] = table[i, j, k] - f0 - ma[i] - mb[j] - mc[k] - ab[i, j] - ac[i, k] - bc[j, k]
    variance = table.var()
    assert r.variance == pytest.approx(variance)
    assert r.main["a"] == pytest.approx(np.mean(ma**2) / variance)
    assert r.main["c"] == pytest.approx(np.mean(mc**2) / variance)
    pair = {(p.a, p.b): p.share for p in r.pairs}
    assert pair[("a", "c")] == pytest.approx(np.mean(ac**2) / variance)
    assert pair[("b", "c")] == pytest.approx(np.mean(bc**2) / variance)
    assert r.higher_order == pytest.approx(np.mean(abc**2) / variance)
    assert r.total["b"] == pytest.approx(
        (np.mean(mb**2) + np.mean(ab**2) + np.mean(bc**2) + np.mean(abc**2)) / variance
    )


def test_permutation_importance_of_a_linear_model_is_twice_its_variance_share() -> None:
    """y = 3 x1 + noise, model = the truth: permuting x1 adds 2 * 9 * Var(x1) to the squared error
    in expectation, permuting x2 (unused) adds nothing; seeds of one configuration move together."""
    rng = np.random.default_rng(1)
    configs = 3000
    x1, x2 = rng.uniform(0, 1, configs), rng.uniform(0, 1, configs)
    rows = pd.DataFrame({"x1": np.repeat(x1, 2), "x2": np.repeat(x2, 2)})
    groups = np.repeat(np.arange(configs), 2)
    y = 3 * rows["x1"].to_numpy() + rng.normal(0, 0.1, len(rows))

    def model(frame: pd.DataFrame) -> np.ndarray:
        return 3 * frame["x1"].to_numpy()

    idx = np.arange(len(rows))
    folds = [(model, idx[groups % 2 == 0]), (model, idx[groups % 2 == 1])]
    imp = permutation_importance(folds, rows, y, ["x1", "x2"], groups, repeats=2)
    assert imp["x1"] == pytest.approx(2 * 9 / 12, rel=0.08)
    assert imp["x2"] == 0.0
    # Within strata: a feature constant inside each stratum cannot be moved by the permutation.
    strata = (rows["x1"] > 0.5).to_numpy().astype(int)
    rows["step"] = strata.astype(float)

    def step_model(frame: pd.DataFrame) -> np.ndarray:
        return 5 * frame["step"].to_numpy()

    step_folds = [(step_model, idx)]
    assert permutation_importance(step_folds, rows, y, ["step"], groups, strata=strata)["step"] == 0.0
    assert permutation_importance(step_folds, rows, y, ["step"], groups)["step"] > 1.0


def test_comparison_names_the_features_the_measures_rank_apart() -> None:
    agreement = compare_importances(
        {
            "fanova": {"lr": 0.6, "gamma": 0.3, "tau": 0.05, "buffer": 0.01},
            "shap": {"lr": 90.0, "gamma": 80.0, "tau": 2.0, "buffer": 1.0},
            "permutation": {"lr": 10.0, "gamma": 30.0, "tau": 0.1, "buffer": 5.0},
        }
    )
    assert agreement.features == ["lr", "gamma", "tau", "buffer"]
    assert agreement.ranks["permutation"] == [2, 1, 4, 3]
    assert agreement.top == {"fanova": "lr", "shap": "lr", "permutation": "gamma"}
    assert not agreement.agree_on_top
    assert agreement.spearman["fanova~shap"] == pytest.approx(1.0)
    assert agreement.disagreements == []  # every feature's ranks stay within one place
    far = compare_importances({"a": {"x": 3, "y": 2, "z": 1}, "b": {"x": 1, "y": 2, "z": 3}})
    assert far.disagreements == ["x", "z"] and far.spearman["a~b"] == pytest.approx(-1.0)
