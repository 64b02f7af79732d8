"""Table 1 as Tune domains: ranges, distributions, sampling and validation."""

import math

import numpy as np
import pytest

from shaprl_ray.analysis.selection import draw
from shaprl_ray.errors import StudyError, UnknownNameError
from shaprl_ray.study import space
from shaprl_ray.vocab import ALGORITHMS, HYPERPARAMETERS, INTEGER_HYPERPARAMETERS, applicable
from shaprl_ray.vocab import TABLE1 as RANGES

# The paper's Table 1, written out independently of the module.
TABLE1 = {
    "PPO": {
        "learning_rate": "loguniform(0.0001, 0.01)",
        "gamma": "loguniform(0.8, 0.999)",
        "clip_range": "uniform(0.1, 0.3)",
        "n_steps": "choice[128, 512, 1024, 2048]",
    },
    "A2C": {
        "learning_rate": "loguniform(0.0001, 0.01)",
        "gamma": "loguniform(0.8, 0.999)",
        "gae_lambda": "uniform(0.9, 0.99)",
        "vf_coef": "uniform(0.25, 1)",
    },
    "DDPG": {
        "learning_rate": "loguniform(0.0001, 0.01)",
        "gamma": "loguniform(0.8, 0.999)",
        "tau": "uniform(0.001, 0.01)",
        "buffer_size": "choice[10000, 100000, 1000000]",
    },
    "SAC": {
        "learning_rate": "loguniform(0.0001, 0.01)",
        "gamma": "loguniform(0.8, 0.999)",
        "tau": "uniform(0.001, 0.01)",
        "ent_coef": "uniform(0.01, 0.2)",
    },
}


def test_space_is_table1_exactly():
    got = {algo: {name: r.describe() for name, r in ranges.items()} for algo, ranges in RANGES.items()}
    assert got == TABLE1
    assert tuple(RANGES) == ALGORITHMS
    assert all(set(ranges) <= set(HYPERPARAMETERS) for ranges in RANGES.values())


@pytest.mark.parametrize("algorithm", list(TABLE1))
def test_samples_stay_in_range_and_have_the_right_types(algorithm):
    configs = space.sample_table1(algorithm, 500, seed=1)
    for name, r in RANGES[algorithm].items():
        values = [c[name] for c in configs]
        if name in INTEGER_HYPERPARAMETERS:
            assert all(type(v) is int for v in values)
            assert set(values) == set(r.values)  # 500 draws reach every listed value
        else:
            assert all(type(v) is float and r.low <= v <= r.high for v in values)
    space.validate_config(algorithm, configs[0])


def test_learning_rate_and_gamma_are_log_uniform_the_others_uniform():
    configs = space.sample_table1("SAC", 4000, seed=2)
    log_lr = np.log10([c["learning_rate"] for c in configs])
    # log-uniform on (1e-4, 1e-2): log10 is uniform on (-4, -2), median -3 (uniform would give ~-2.3)
    assert abs(np.median(log_lr) + 3) < 0.05
    gamma = np.array([c["gamma"] for c in configs])
    assert abs(np.median(np.log(gamma)) - (math.log(0.8) + math.log(0.999)) / 2) < 0.01
    ent = np.array([c["ent_coef"] for c in configs])
    assert abs(np.median(ent) - 0.105) < 0.005


def test_sampling_is_deterministic_given_the_seed():
    assert space.sample_table1("PPO", 20, seed=3) == space.sample_table1("PPO", 20, seed=3)
    assert space.sample_table1("PPO", 20, seed=3) != space.sample_table1("PPO", 20, seed=4)


def test_the_analysis_draws_what_tune_samples():
    # The analysis's random search must not import Tune, yet sample the plan's distribution exactly.
    for algorithm in ALGORITHMS:
        narrowed = space.restrict(algorithm, {"learning_rate": [1e-4, 1e-3]})
        tune_draws = space.sample(narrowed, 200, np.random.default_rng(7))
        ours = draw(narrowed, 200, np.random.default_rng(7)).to_dict("records")
        assert ours == tune_draws


def test_applicable_hyperparameters():
    assert applicable("A2C") == ("learning_rate", "gamma", "gae_lambda", "vf_coef")
    assert set().union(*map(set, (applicable(a) for a in TABLE1))) == set(HYPERPARAMETERS)
    with pytest.raises(UnknownNameError, match="unknown algorithm 'TD3'"):
        applicable("TD3")
    with pytest.raises(UnknownNameError, match="did you mean 'PPO'"):
        applicable("ppo")


@pytest.mark.parametrize(
    "config, message",
    [
        ({"learning_rate": 0.02, "gamma": 0.9, "clip_range": 0.2, "n_steps": 128}, "learning_rate"),
        ({"learning_rate": 1e-3, "gamma": 0.9, "clip_range": 0.2, "n_steps": 256}, "n_steps"),
        ({"learning_rate": 1e-3, "gamma": 0.9, "clip_range": 0.2, "n_steps": 128.0}, "n_steps"),
        ({"learning_rate": 1e-3, "gamma": 0.9, "clip_range": 0.2}, "n_steps: PPO needs a value"),
        ({"learning_rate": 1e-3, "gamma": 0.9, "clip_range": 0.2, "n_steps": 128, "tau": 0.005}, "tau"),
        ({"learning_rate": "0.001", "gamma": 0.9, "clip_range": 0.2, "n_steps": 128}, "learning_rate"),
    ],
)
def test_validate_config_rejects_points_outside_table1(config, message):
    with pytest.raises(StudyError, match=message):
        space.validate_config("PPO", config)


def test_restrict_narrows_but_never_widens():
    narrowed = space.restrict("PPO", {"n_steps": [512, 128], "learning_rate": [1e-4, 1e-3], "clip_range": 0.2})
    assert narrowed["n_steps"].describe() == "choice[128, 512]"
    assert narrowed["learning_rate"].describe() == "loguniform(0.0001, 0.001)"
    configs = space.sample(narrowed, 50, np.random.default_rng(0))
    assert {c["clip_range"] for c in configs} == {0.2}
    assert all(c["learning_rate"] <= 1e-3 for c in configs)
    for bad in ({"learning_rate": [1e-5, 1e-3]}, {"n_steps": [4096]}, {"tau": 0.005}, {"gamma": [0.9]}):
        with pytest.raises(StudyError, match=r"space\.PPO\."):
            space.restrict("PPO", bad)


def test_configurations_come_back_from_json_with_integer_list_values():
    from shaprl_ray.study.space import validate_config
    from shaprl_ray.vocab import python_config

    config = python_config({"learning_rate": 1e-3, "gamma": 0.99, "clip_range": 0.2, "n_steps": 512.0})
    assert config["n_steps"] == 512 and isinstance(config["n_steps"], int)
    validate_config("PPO", config)  # 512.0 itself is refused: SB3 wants the integer
