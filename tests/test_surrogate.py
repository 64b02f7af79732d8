"""Surrogate features, grouped cross-validation, the seed ceiling and the targets."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from synthetic_results import synthetic_rows

from shaprl_ray.analysis.options import SurrogateParams
from shaprl_ray.analysis.surrogate import cross_validate, design_matrix, feature_set, folds_of, seed_variance
from shaprl_ray.analysis.targets import get_target, target_values, transfer_ratio
from shaprl_ray.errors import UnknownNameError

FAST = SurrogateParams(iterations=60, forest_trees=30)


def _frame(**kwargs) -> pd.DataFrame:
    return pd.DataFrame(synthetic_rows(**kwargs))


def test_features_follow_the_data() -> None:
    pooled = _frame(configs=4)
    f = feature_set(pooled)
    assert f.categorical == ("algorithm", "direction")  # one task: not a feature
    X = design_matrix(pooled, f)
    ppo = (pooled["algorithm"] == "PPO").to_numpy()
    assert X.loc[ppo, "tau"].isna().all() and X.loc[~ppo, "clip_range"].isna().all()
    sac = pooled[pooled["algorithm"] == "SAC"]
    assert feature_set(sac).categorical == ("direction",)
    assert set(feature_set(sac).numeric) == {"learning_rate", "gamma", "tau", "ent_coef"}


def test_folds_keep_configurations_together() -> None:
    groups = np.repeat(np.arange(20), 3)
    for train, test in folds_of(groups, 5, seed=0):
        assert not set(groups[train]) & set(groups[test])


def _cv(frame: pd.DataFrame):
    f = feature_set(frame)
    return cross_validate(
        design_matrix(frame, f), frame["gap"].to_numpy(), frame["config_id"].to_numpy(), f, FAST, folds=3
    )


def test_cross_validation_tells_signal_from_noise() -> None:
    signal = _cv(_frame(configs=15))
    assert signal.cv_r2 > 0.8 and signal.informative
    assert signal.constant_cv_r2 <= 0.0 and signal.rf_cv_r2 > 0.5
    noise = _cv(_frame(configs=15, pure_noise=True))
    assert noise.cv_r2 < 0.05 and not noise.informative


def test_seed_variance_is_the_within_configuration_share() -> None:
    y = np.array([0.0, 2.0, 10.0, 12.0])  # configuration means 1 and 11; each seed 1 away from its mean
    out = seed_variance(y, np.array(["a", "a", "b", "b"]))
    assert out["seed_variance_fraction"] == pytest.approx(4 / 104)
    assert out["r2_ceiling"] == pytest.approx(100 / 104)
    single = seed_variance(y, np.array(["a", "b", "c", "d"]))  # one seed each: nothing to measure
    assert np.isnan(single["seed_variance_fraction"]) and np.isnan(single["r2_ceiling"])


def test_transfer_ratio_does_not_reward_learning_nothing() -> None:
    # Hopper's random return is 20; the references come from the frame (its 95th percentile).
    frame = pd.DataFrame(
        {
            "task": ["Hopper"] * 4,
            "direction": ["mj2pb"] * 4,
            "j_source": [20.0, 1020.0, 1020.0, 1020.0],
            "j_target": [20.0, 20.0, 1020.0, 520.0],
        }
    )
    refs = {("Hopper", "mujoco"): 1020.0, ("Hopper", "pybullet"): 1020.0}
    ratio = transfer_ratio(frame, refs)
    assert ratio.tolist() == pytest.approx([0.0, 0.0, 1.0, 0.5])
    gap = frame["j_source"] - frame["j_target"]
    assert gap[0] == gap[2] == 0  # the gap cannot tell these two policies apart; the ratio can


def test_targets_by_name() -> None:
    frame = pd.DataFrame(
        {
            "gap": [None, 3.0],
            "j_source": [5.0, 9.0],
            "j_target": [1.0, 6.0],
            "task": ["Hopper"] * 2,
            "direction": ["pb2mj"] * 2,
        }
    )
    assert target_values(frame, "gap").tolist() == [4.0, 3.0]
    assert target_values(frame, "j_target").tolist() == [1.0, 6.0]
    assert get_target("gap").lower_is_better and not get_target("transfer_ratio").lower_is_better
    with pytest.raises(UnknownNameError, match=r"unknown target 'reward'; valid: gap"):
        get_target("reward")
