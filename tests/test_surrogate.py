"""Surrogate features, folds, the seed ceiling, the baselines, the paired test and the targets."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from synthetic_results import synthetic_rows

from shaprl_ray.analysis.surrogate import (
    cell_means,
    compare,
    design_matrix,
    feature_set,
    paper_forest_predict,
    r2,
    repeated_folds,
    seed_variance,
)
from shaprl_ray.analysis.targets import get_target, target_values, transfer_ratio
from shaprl_ray.errors import UnknownNameError
from shaprl_ray.vocab import HYPERPARAMETERS


def _frame(**kwargs) -> pd.DataFrame:
    """Synthetic rows as the store reads them back: every hyperparameter column, null where absent."""
    frame = pd.DataFrame(synthetic_rows(**kwargs))
    for h in HYPERPARAMETERS:
        if h not in frame:
            frame[h] = np.nan
    return frame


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


def test_repeated_folds_keep_configurations_together_and_differ_between_repeats() -> None:
    groups = np.repeat(np.arange(20), 3)
    splits = repeated_folds(groups, 5, 3, seed=0)
    assert len(splits) == 3 and all(len(r) == 5 for r in splits)
    for repeat in splits:
        assert sorted(np.concatenate([test for _, test in repeat])) == list(range(60))
        for train, test in repeat:
            assert not set(groups[train]) & set(groups[test])
    assert [set(test) for _, test in splits[0]] != [set(test) for _, test in splits[1]]
    assert [t.tolist() for _, t in repeated_folds(groups, 5, 3, seed=0)[2]] == [t.tolist() for _, t in splits[2]]


def test_repeated_folds_of_string_ids_are_scikit_learns_grouped_folds() -> None:
    """The folds come from the ids' ranks; they must be the folds GroupKFold makes of the ids."""
    from sklearn.model_selection import GroupKFold

    rng = np.random.default_rng(2)
    groups = np.array([f"srr-{rng.integers(2**40):x}" for _ in range(40)]).repeat(3)
    ours = repeated_folds(groups, 5, 2, seed=7)
    for r in range(2):
        theirs = GroupKFold(n_splits=5, shuffle=True, random_state=7 + r).split(groups, groups=groups)
        assert [t.tolist() for _, t in ours[r]] == [t.tolist() for _, t in theirs]


def test_seed_variance_is_the_unbiased_within_configuration_share() -> None:
    y = np.array([0.0, 2.0, 10.0, 12.0])  # configuration means 1 and 11; each seed 1 away from its mean
    out = seed_variance(y, np.array(["a", "a", "b", "b"]))
    # MS_within = 4 / (4 - 2), MS_total = 104 / (4 - 1)
    assert out["seed_variance_fraction"] == pytest.approx((4 / 2) / (104 / 3))
    assert out["r2_ceiling"] == pytest.approx(1 - (4 / 2) / (104 / 3))
    single = seed_variance(y, np.array(["a", "b", "c", "d"]))  # one seed each: nothing to measure
    assert np.isnan(single["seed_variance_fraction"]) and np.isnan(single["r2_ceiling"])


def test_the_ceiling_is_the_r2_of_the_true_means_on_new_seeds() -> None:
    # Known answer: between-configuration variance 1, seed variance 1, so the ceiling is 0.5.
    rng = np.random.default_rng(0)
    configs, seeds = 3000, 3
    means = rng.normal(0, 1, configs)
    groups = np.repeat(np.arange(configs), seeds)
    y = means[groups] + rng.normal(0, 1, configs * seeds)
    ceiling = seed_variance(y, groups)["r2_ceiling"]
    assert ceiling == pytest.approx(0.5, abs=0.03)
    # The best any model of the configuration can do out of sample: predict the true mean.
    fresh = means[groups] + rng.normal(0, 1, configs * seeds)
    assert r2(fresh, means[groups]) == pytest.approx(ceiling, abs=0.03)
    # The in-sample share of the sample means overstates it (about 2/3 here).
    sample_means = pd.Series(y).groupby(groups).transform("mean").to_numpy()
    assert r2(y, sample_means) > ceiling + 0.1


def test_the_ceiling_holds_when_noisy_configurations_lose_seeds() -> None:
    # Half the configurations are noisy (seed SD 2.5, the rest 0.5) and lose each seed with
    # probability 0.5, as failed trials are dropped; the true means have variance 1.
    rng = np.random.default_rng(0)
    configs, seeds = 1500, 3
    means = rng.normal(0, 1, configs)
    noise = np.where(rng.uniform(size=configs) < 0.5, 2.5, 0.5)
    groups = np.repeat(np.arange(configs), seeds)
    y = means[groups] + noise[groups] * rng.normal(0, 1, configs * seeds)
    oracle = 1 / (1 + float(np.mean(noise**2)))  # about 0.24
    assert seed_variance(y, groups)["r2_ceiling"] == pytest.approx(oracle, abs=0.03)
    kept = (noise[groups] < 1) | (rng.uniform(size=len(y)) > 0.5)
    # weighing seeds rather than configurations, the quiet configurations' noise stood for all (~0.47)
    assert seed_variance(y[kept], groups[kept])["r2_ceiling"] == pytest.approx(oracle, abs=0.08)


def test_context_baseline_is_the_training_mean_of_the_cell() -> None:
    cells = np.array(["a", "a", "b", "b", "c"])
    y = np.array([1.0, 3.0, 10.0, 20.0, 7.0])
    train, test = np.array([0, 1, 2]), np.array([3, 4])
    # b's training mean is 10; c has no training row: the overall training mean (14 / 3)
    np.testing.assert_allclose(cell_means(cells, y, train, test), [10.0, 14 / 3])


def test_the_papers_surrogates_see_only_what_the_papers_code_gave_them() -> None:
    # The gap depends on the direction only: a per-algorithm paper forest (four hyperparameters,
    # no direction) cannot predict it; a forest given the direction can.
    rows = _frame(configs=20, algorithms=("PPO",), pure_noise=True)
    rows["gap"] = np.where(rows["direction"] == "mj2pb", 100.0, -100.0) + np.random.default_rng(0).normal(
        0, 1, len(rows)
    )
    f = feature_set(rows)
    X, y, groups = design_matrix(rows, f), rows["gap"].to_numpy(), rows["config_id"].to_numpy()
    train, test = repeated_folds(groups, 4, 1, seed=0)[0][0]
    paper = paper_forest_predict("algorithm", X, y, groups, train, test, seed=0)
    assert r2(y[test], paper) < 0.2
    pooled = paper_forest_predict("pooled", X, y, groups, train, test, seed=0)  # algorithm + hyperparameters
    assert r2(y[test], pooled) < 0.2
    # Pattern 4's forest is fitted on seed means: the same prediction for every seed of a configuration.
    by_config = pd.Series(pooled).groupby(groups[test]).nunique()
    assert (by_config == 1).all()


def test_paired_comparison_calls_a_difference_within_the_noise_comparable() -> None:
    rng = np.random.default_rng(1)
    base = rng.normal(0.5, 0.05, 25)
    same = compare("x", base + rng.normal(0, 0.02, 25), base, test_share=0.25, alpha=0.05)
    assert same.verdict == "comparable" and same.p > 0.05
    better = compare("x", base + 0.1 + rng.normal(0, 0.01, 25), base, test_share=0.25, alpha=0.05)
    assert better.verdict == "better" and better.diff == pytest.approx(0.1, abs=0.01)
    worse = compare("x", base - 0.1, base + rng.normal(0, 0.01, 25), test_share=0.25, alpha=0.05)
    assert worse.verdict == "worse"
    # The correction: with overlapping training sets the SE is larger than the naive one.
    d = rng.normal(0.01, 0.03, 25)
    corrected = compare("x", d, np.zeros(25), test_share=0.25, alpha=0.05)
    assert corrected.se > d.std(ddof=1) / np.sqrt(25) * 2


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
