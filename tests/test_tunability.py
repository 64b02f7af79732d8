"""Tunability and ablation games from SB3's defaults, against brute force and known answers."""

from __future__ import annotations

import inspect
import itertools
import math
from collections.abc import Callable

import numpy as np
import pandas as pd
import pytest

from shaprl_ray.analysis.surface import ALL_CONTEXTS
from shaprl_ray.analysis.tunability import (
    Default,
    Game,
    ablation,
    defaults_of,
    local_importance,
    tunability,
)
from shaprl_ray.vocab import SB3_DEFAULTS, TABLE1, Range

CONTEXTS = pd.DataFrame({"task": ["Hopper", "Hopper"], "direction": ["mj2pb", "pb2mj"]})
OFFSET = {"mj2pb": 0.0, "pb2mj": 40.0}
LR_WEIGHT, GAMMA_WEIGHT = 100.0, 4000.0
# What tuning each alone buys in _quadratic, from A2C's defaults (lr 7e-4, gamma 0.99).
LR_GAIN = LR_WEIGHT * (np.log10(7e-4) - np.log10(3e-3)) ** 2
GAMMA_GAIN = GAMMA_WEIGHT * (0.99 - 0.85) ** 2


def test_sb3_defaults_are_sb3s_own() -> None:
    """The table the analysis uses (it may not import SB3) is what SB3's constructors say."""
    import stable_baselines3

    for algorithm, defaults in SB3_DEFAULTS.items():
        signature = inspect.signature(getattr(stable_baselines3, algorithm).__init__).parameters
        assert set(defaults) == set(TABLE1[algorithm])
        for name, value in defaults.items():
            assert signature[name].default == value, (algorithm, name)


def test_defaults_outside_table1_are_its_nearest_point_never_an_average() -> None:
    a2c = defaults_of("A2C", TABLE1["A2C"])
    assert a2c["gae_lambda"].treatment == "nearest" and a2c["gae_lambda"].values == (0.99,)
    assert (
        "SB3's 1 lies outside" in a2c["gae_lambda"].note and "nearest point of Table 1: 0.99" in a2c["gae_lambda"].note
    )
    assert a2c["learning_rate"] == Default("learning_rate", 7e-4, (7e-4,), "sb3")
    ppo = defaults_of("PPO", TABLE1["PPO"])
    assert {d.treatment for d in ppo.values()} == {"sb3"} and ppo["clip_range"].values == (0.2,)
    # SAC's 'auto' is learned from 1.0: one configuration, the nearest Table 1 holds, not a range's mean
    ent = defaults_of("SAC", TABLE1["SAC"])["ent_coef"]
    assert ent.treatment == "nearest" and ent.values == (0.2,) and ent.sb3 == "auto"
    assert "from 1" in ent.note and "nearest point of Table 1: 0.2" in ent.note
    assert defaults_of("SAC", TABLE1["SAC"], {**SB3_DEFAULTS["SAC"], "ent_coef": "auto_0.05"})["ent_coef"].values == (
        0.05,
    )
    # A study that narrows the space moves the projection with it; a choice goes to its nearest value.
    narrow = {"n_steps": Range.choice([128, 512]), "gamma": Range("loguniform", 0.8, 0.95)}
    ppo_narrow = defaults_of("PPO", narrow)
    assert ppo_narrow["n_steps"].values == (512.0,) and ppo_narrow["gamma"].values == (0.95,)


def _brute_shapley(game: Game) -> dict[str, float]:
    """The Shapley value by its definition: the mean marginal contribution over all n! orderings."""
    n = len(game.players)
    phi = dict.fromkeys(game.players, 0.0)
    for order in itertools.permutations(range(n)):
        mask = 0
        for i in order:
            phi[game.players[i]] += (game.values[mask | 1 << i] - game.values[mask]) / math.factorial(n)
            mask |= 1 << i
    return phi


def test_shapley_values_match_the_orderings_definition() -> None:
    rng = np.random.default_rng(3)
    game = Game(("a", "b", "c", "d"), tuple(rng.normal(size=16)))
    exact = game.shapley()
    brute = _brute_shapley(game)
    for p in game.players:
        assert exact[p] == pytest.approx(brute[p], abs=1e-12)
    assert sum(exact.values()) == pytest.approx(game.values[-1] - game.values[0])


def _quadratic(frame: pd.DataFrame) -> np.ndarray:
    """Lower is better: lr best at 3e-3 (log scale), gamma best at 0.85, gae_lambda and vf_coef inert."""
    lr = LR_WEIGHT * (np.log10(frame["learning_rate"]) - np.log10(3e-3)) ** 2
    gamma = GAMMA_WEIGHT * (frame["gamma"] - 0.85) ** 2
    return (lr + gamma + frame["direction"].map(OFFSET)).to_numpy(dtype=float)


def test_tunability_of_an_additive_surrogate_is_each_hyperparameters_own_gain() -> None:
    space = TABLE1["A2C"]
    defaults = defaults_of("A2C", space)
    results = tunability(_quadratic, "A2C", space, defaults, CONTEXTS, lower_is_better=True, n_candidates=2000)
    assert [r.context for r in results] == ["Hopper/mj2pb", "Hopper/pb2mj", ALL_CONTEXTS]
    lr_gain, gamma_gain = LR_GAIN, GAMMA_GAIN
    for r in results:  # the context offset shifts f, not what tuning gains
        game = r.game
        assert game.value(["learning_rate"]) == pytest.approx(lr_gain, rel=0.01)
        assert game.value(["gamma"]) == pytest.approx(gamma_gain, rel=0.01)
        assert game.value(["gae_lambda"]) == game.value(["vf_coef"]) == 0.0
        assert game.synergy("learning_rate", "gamma") == pytest.approx(0.0, abs=0.03 * (lr_gain + gamma_gain))
        phi = game.shapley()
        assert phi["learning_rate"] == pytest.approx(lr_gain, rel=0.03)
        assert phi["gae_lambda"] == pytest.approx(0.0, abs=0.01 * lr_gain)
        assert sum(phi.values()) == pytest.approx(r.gain)
        assert r.gain == pytest.approx(lr_gain + gamma_gain, rel=0.03)
        assert r.incumbent["learning_rate"] == pytest.approx(3e-3, rel=0.25)
        assert r.incumbent["gamma"] == pytest.approx(0.85, abs=0.02)
    mj = results[0]
    assert mj.default_prediction == pytest.approx(lr_gain + gamma_gain)
    assert mj.incumbent_prediction == pytest.approx(
        _quadratic(pd.DataFrame([mj.incumbent]).assign(direction="mj2pb"))[0]
    )


def test_tunability_equals_brute_force_on_a_small_grid() -> None:
    """Three listed hyperparameters (27 configurations): random search with enough draws sees every
    configuration, so each coalition's value is the brute-force maximum, to the bit."""
    space = {"a": Range.choice([1, 2, 3]), "b": Range.choice([1, 2, 3]), "c": Range.choice([1, 2, 3])}
    defaults = {k: Default(k, 2, (2.0,), "sb3") for k in space}

    def f(frame: pd.DataFrame) -> np.ndarray:  # higher is better, with interactions and a context effect
        a, b, c = (frame[k].to_numpy(dtype=float) for k in "abc")
        return a * b - (c - 1) ** 2 * a + np.where(frame["direction"] == "pb2mj", b * c, 0.0)

    results = tunability(f, "X", space, defaults, CONTEXTS, lower_is_better=False, n_candidates=3000)
    grid = pd.DataFrame(list(itertools.product([1, 2, 3], repeat=3)), columns=list("abc"))
    for r in results:
        directions = ["mj2pb", "pb2mj"] if r.context == ALL_CONTEXTS else [r.context.split("/")[1]]

        def mean_f(frame: pd.DataFrame, directions=directions) -> np.ndarray:
            return np.mean([f(frame.assign(direction=d)) for d in directions], axis=0)

        at_default = mean_f(pd.DataFrame([{"a": 2, "b": 2, "c": 2}]))[0]
        assert r.default_prediction == pytest.approx(at_default)
        for size in range(4):
            for coalition in itertools.combinations("abc", size):
                rows = grid.copy()
                for k in set("abc") - set(coalition):
                    rows[k] = 2
                assert r.game.value(coalition) == pytest.approx(mean_f(rows).max() - at_default, abs=1e-12)


def test_coalition_values_are_monotone_and_never_negative() -> None:
    space = TABLE1["PPO"]

    def bumpy(frame: pd.DataFrame) -> np.ndarray:
        lr, g, c, n = (frame[k].to_numpy(dtype=float) for k in space)
        return np.sin(30 * lr / 1e-2) * 50 + np.cos(20 * g) * 30 + 40 * c * np.log2(n / 128)

    results = tunability(bumpy, "PPO", space, defaults_of("PPO", space), CONTEXTS, True, n_candidates=300)
    for r in results:
        v = r.game.values
        assert v[0] == 0.0 and min(v) >= 0.0
        for small in range(16):
            for big in range(16):
                if small & big == small:
                    assert v[small] <= v[big]


def test_a_cross_fitted_game_does_not_credit_one_models_noise() -> None:
    # Two surrogates of an inert hyperparameter set, each with its own noise over the candidates:
    # the best of 1,000 under one model's noise is a large gain under that model, none under the other.
    space = TABLE1["A2C"]
    defaults = defaults_of("A2C", space)

    def noisy(seed: int) -> Callable[[pd.DataFrame], np.ndarray]:
        noise = np.random.default_rng(seed).normal(0, 10, 100_003)
        noise[int(7e-4 * 1e7)] = 0.0  # none at the default

        def f(frame: pd.DataFrame) -> np.ndarray:
            return noise[(frame["learning_rate"].to_numpy(dtype=float) * 1e7).astype(np.int64) % 100_003]

        return f

    one, other = noisy(1), noisy(2)
    [own] = [t for t in tunability(one, "A2C", space, defaults, CONTEXTS.iloc[:1], True) if t.context == "all"]
    [cross] = [
        t for t in tunability(one, "A2C", space, defaults, CONTEXTS.iloc[:1], True, score=other) if t.context == "all"
    ]
    assert own.gain > 25  # the best of 1,000 draws of its own noise, about 3 SD: the winner's curse
    assert cross.gain < 15 and cross.default_prediction == 0.0  # the pick's value under an independent model


def test_ablation_of_an_additive_surrogate_switches_the_most_rewarding_first() -> None:
    space = TABLE1["A2C"]
    defaults = defaults_of("A2C", space)
    incumbent = {"learning_rate": 3e-3, "gamma": 0.85, "gae_lambda": 0.95, "vf_coef": 0.9}
    result = ablation(_quadratic, "A2C", defaults, incumbent, CONTEXTS, lower_is_better=True)
    lr_gain, gamma_gain = LR_GAIN, GAMMA_GAIN
    assert gamma_gain > lr_gain
    assert [s.hyperparameter for s in result.path[:2]] == ["gamma", "learning_rate"]
    assert [s.gain for s in result.path] == pytest.approx([gamma_gain] + [gamma_gain + lr_gain] * 3)
    phi = result.game.shapley()
    assert phi["gamma"] == pytest.approx(gamma_gain) and phi["learning_rate"] == pytest.approx(lr_gain)
    assert phi["vf_coef"] == pytest.approx(0.0, abs=1e-9)
    assert result.context == ALL_CONTEXTS


def test_ablation_shapley_values_split_the_incumbents_whole_gain() -> None:
    space = TABLE1["DDPG"]
    defaults = defaults_of("DDPG", space)

    def f(frame: pd.DataFrame) -> np.ndarray:
        lr, g, tau, buf = (frame[k].to_numpy(dtype=float) for k in space)
        return 1e3 * lr * g - 5e3 * tau * np.log10(buf) + (g > 0.9) * lr * 1e4

    [r] = [t for t in tunability(f, "DDPG", space, defaults, CONTEXTS, False, n_candidates=400) if t.context == "all"]
    result = ablation(f, "DDPG", defaults, r.incumbent, CONTEXTS, lower_is_better=False)
    assert sum(result.game.shapley().values()) == pytest.approx(result.game.values[-1])
    assert result.game.values[-1] == pytest.approx(r.gain)  # fixed defaults: the incumbent's gain is v(N)
    assert result.path[-1].gain == pytest.approx(r.gain)


def test_local_importance_finds_the_one_hyperparameter_that_moves_f() -> None:
    space = TABLE1["A2C"]
    incumbent = {"learning_rate": 3e-3, "gamma": 0.85, "gae_lambda": 0.95, "vf_coef": 0.9}

    def only_lr(frame: pd.DataFrame) -> np.ndarray:
        return np.log(frame["learning_rate"].to_numpy(dtype=float))

    shares = local_importance(only_lr, "A2C", space, incumbent, CONTEXTS)
    assert shares["learning_rate"] == pytest.approx(1.0) and shares["gamma"] == 0.0
    shares = local_importance(_quadratic, "A2C", space, incumbent, CONTEXTS)
    assert sum(shares.values()) == pytest.approx(1.0) and shares["vf_coef"] == 0.0


def test_a_default_outside_the_space_is_described_to_three_significant_digits() -> None:
    measured = {**TABLE1["SAC"], "gamma": Range("uniform", 0.900097, 0.989892)}
    notes = {n: d.note for n, d in defaults_of("SAC", measured).items()}
    assert "uniform(0.9, 0.99)" in notes["gamma"] and "the study's space: 0.99" in notes["gamma"], notes
    assert "0.900097" not in " ".join(notes.values())
