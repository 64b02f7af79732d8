"""Leave-one-task-out and leave-one-direction-out surrogates, and Kendall's W with its null."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from synthetic_results import known_gap, synthetic_rows

from shaprl_ray.analysis.generalisation import (
    concordance,
    cross_context,
    kendall_w,
    leave_one_out,
    per_context_models,
    within_context_rank,
)
from shaprl_ray.analysis.options import SurrogateParams
from shaprl_ray.analysis.surrogate import FeatureSet, design_matrix, feature_set, fit_catboost
from shaprl_ray.vocab import HYPERPARAMETERS, TABLE1

FAST = SurrogateParams(iterations=60)
TASKS = ("InvertedPendulum", "HalfCheetah", "Hopper", "Walker2d")


def frame_of(**kwargs) -> pd.DataFrame:
    """Synthetic rows with every hyperparameter column, as the dataset has them (null where absent)."""
    frame = pd.DataFrame(synthetic_rows(**kwargs))
    return frame.reindex(columns=list(dict.fromkeys([*frame.columns, *HYPERPARAMETERS])))


def fitter(without: str):
    """The pipeline's kind of fit: CatBoost on the rows' varying features, less column ``without``."""

    def fit(rows: pd.DataFrame, y: np.ndarray):
        found = feature_set(rows)
        features = FeatureSet(tuple(c for c in found.categorical if c != without), found.numeric)
        model = fit_catboost(design_matrix(rows, features), y, features, FAST)
        return lambda frame: np.asarray(model.predict(design_matrix(frame, features)))

    return fit


def _rows(signs: dict[str, float], configs: int = 30, seed: int = 0) -> tuple[pd.DataFrame, np.ndarray]:
    """One algorithm in four tasks (mj2pb); task t's gap is signs[t] x the known gap, scaled by task."""
    contexts = tuple((t, "mj2pb") for t in TASKS)
    frame = frame_of(configs=configs, seeds=2, algorithms=("A2C",), contexts=contexts, seed=seed)
    scale = frame["task"].map({t: 10.0**i for i, t in enumerate(TASKS)})
    truth = np.array([known_gap("A2C", r) for r in frame.to_dict("records")])
    noise = np.random.default_rng(seed).normal(0, 20, len(frame))
    y = (frame["task"].map(signs) * truth + noise) * scale
    return frame, y.to_numpy(dtype=float)


def test_within_context_rank_spans_zero_to_one_in_each_context() -> None:
    rows = pd.DataFrame({"task": ["a", "a", "a", "b", "b"], "direction": ["d"] * 5})
    r = within_context_rank(rows, np.array([5.0, 1.0, 3.0, -7.0, 100.0]))
    np.testing.assert_allclose(r, [1.0, 0.0, 0.5, 0.0, 1.0])


def test_a_shared_effect_transfers_to_the_held_out_task() -> None:
    rows, y = _rows(dict.fromkeys(TASKS, 1.0))
    scores = leave_one_out(rows, y, fitter("task"), "task", lower_is_better=True, reference=y)
    assert [s.held_out for s in scores] == [f"task={t}" for t in sorted(TASKS)]
    assert all(s.configs == 30 for s in scores)
    # The effect is the same everywhere (only its scale differs): the other tasks rank this one well.
    assert min(s.spearman for s in scores) > 0.7, [s.spearman for s in scores]
    assert max(s.p for s in scores) < 1e-3
    assert np.mean([s.top_percentile for s in scores]) > 0.8
    assert all(s.reference_spearman == pytest.approx(1.0) for s in scores)  # y itself as the "reference"


def test_an_effect_that_flips_between_tasks_does_not_transfer() -> None:
    """Two tasks reward what the other two punish: three tasks always hold the held-out one's opposite
    as their majority, so every held-out ranking comes out reversed."""
    signs = {"InvertedPendulum": 1.0, "HalfCheetah": 1.0, "Hopper": -1.0, "Walker2d": -1.0}
    rows, y = _rows(signs)
    scores = leave_one_out(rows, y, fitter("task"), "task", lower_is_better=True)
    assert max(s.spearman for s in scores) < -0.3, [s.spearman for s in scores]
    assert all(s.p > 0.9 and s.reference_spearman is None for s in scores)
    assert np.mean([s.top_percentile for s in scores]) < 0.5


def test_leave_one_direction_out_scores_each_task_in_the_held_out_direction() -> None:
    contexts = (("Hopper", "mj2pb"), ("Hopper", "pb2mj"), ("Walker2d", "mj2pb"), ("Walker2d", "pb2mj"))
    rows = frame_of(configs=25, seeds=2, algorithms=("PPO",), contexts=contexts)
    scores = leave_one_out(rows, rows["gap"].to_numpy(), fitter("direction"), "direction", lower_is_better=True)
    assert [(s.held_out, s.context) for s in scores] == [
        ("direction=mj2pb", "Hopper/mj2pb"),
        ("direction=mj2pb", "Walker2d/mj2pb"),
        ("direction=pb2mj", "Hopper/pb2mj"),
        ("direction=pb2mj", "Walker2d/pb2mj"),
    ]
    assert min(s.spearman for s in scores) > 0.7


def test_kendall_w_is_friedmans_statistic_rescaled() -> None:
    """W = chi2_Friedman / (m (n - 1)), ties included (scipy's tie-corrected Friedman test)."""
    rng = np.random.default_rng(2)
    scores = rng.integers(0, 4, size=(6, 9)).astype(float)  # many ties
    chi2 = stats.friedmanchisquare(*scores.T).statistic
    assert kendall_w(scores) == pytest.approx(chi2 / (6 * 8))
    assert kendall_w(np.tile(np.arange(5.0), (4, 1))) == pytest.approx(1.0)
    assert kendall_w(np.array([[1.0, 2, 3], [3, 2, 1]])) == pytest.approx(0.0)


def test_concordance_p_value_separates_agreement_from_chance() -> None:
    rng = np.random.default_rng(4)
    agree = np.arange(20.0) + rng.normal(0, 3, size=(8, 20))
    result = concordance(agree, [f"c{i}" for i in range(8)], "configurations", "PPO", permutations=199)
    assert result.w > 0.6 and result.p == pytest.approx(1 / 200)
    assert result.mean_spearman == pytest.approx((8 * result.w - 1) / 7)
    chance = concordance(rng.normal(size=(8, 20)), [f"c{i}" for i in range(8)], "configurations", "PPO", 199)
    assert chance.w < 0.25 and chance.p > 0.05


def test_cross_context_transfer_holds_where_the_contexts_share_an_effect() -> None:
    contexts = tuple((t, "mj2pb") for t in TASKS)
    rows = frame_of(configs=30, seeds=2, algorithms=("A2C",), contexts=contexts)
    y = rows["gap"].to_numpy() * rows["task"].map({t: 10.0**i for i, t in enumerate(TASKS)}).to_numpy()
    models = per_context_models(rows, y, fitter(""))
    result = cross_context(rows, y, models, "A2C", permutations=199)
    assert result.contexts == [f"{t}/mj2pb" for t in sorted(TASKS)]
    assert all(result.spearman[i][i] is None for i in range(4))
    off = [v for row in result.spearman for v in row if v is not None]
    assert len(off) == 12 and min(off) > 0.6 and result.mean_spearman == pytest.approx(np.mean(off))
    assert result.p == pytest.approx(1 / 200)


def _nearest_neighbour(rows: pd.DataFrame, y: np.ndarray):
    """A cheap smooth surrogate (5 nearest configurations in Table 1's unit coordinates)."""
    space = TABLE1["A2C"]

    def unit(frame: pd.DataFrame) -> np.ndarray:
        v = frame[list(space)].to_numpy(dtype=float)
        log = np.array([space[h].log for h in space])
        low, high = np.array([[space[h].low, space[h].high] for h in space]).T
        v, low, high = np.where(log, np.log(v), v), np.where(log, np.log(low), low), np.where(log, np.log(high), high)
        return (v - low) / (high - low)

    train, target = unit(rows), np.asarray(y)

    def predict(frame: pd.DataFrame) -> np.ndarray:
        distance = ((unit(frame)[:, None, :] - train[None, :, :]) ** 2).sum(axis=2)
        return target[np.argsort(distance, axis=1)[:, :5]].mean(axis=1)

    return predict


def test_cross_context_null_is_calibrated_under_pure_noise() -> None:
    """Under no effect the p-value is uniform: over 40 seeded noise datasets (smooth surrogates, the
    case that makes a common-candidates W test reject far too often) about 5% fall below 0.05."""
    contexts = tuple((t, "mj2pb") for t in TASKS)
    ps = []
    for seed in range(40):
        rows = frame_of(configs=25, seeds=2, algorithms=("A2C",), contexts=contexts, pure_noise=True, seed=seed)
        y = rows["gap"].to_numpy()
        ps.append(cross_context(rows, y, per_context_models(rows, y, _nearest_neighbour), "A2C", 99, seed).p)
    assert np.mean(np.array(ps) <= 0.05) <= 0.15
    assert 0.3 < np.mean(ps) < 0.7
