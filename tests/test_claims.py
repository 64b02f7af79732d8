"""Claims judged with their uncertainty: intervals from a bootstrap over configurations, one Holm
adjustment across all the claims, and what a claim not shown could have detected."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from test_findings import selection, summary  # records that pass every test

from shaprl_ray.analysis.claims import Direction, Effect, Rank, Selected, Sensitivity, judge_claims
from shaprl_ray.analysis.summary import RankingEntry, Summary

DRAWS = 499


def _n(value: float | None) -> float:
    """A number the claim must have measured."""
    assert value is not None
    return value


def _summary(rankings: dict[str, list[RankingEntry]] | None = None) -> Summary:
    return summary([], rankings)


def _entry(feature: str, p: float, se: float = 1.0) -> RankingEntry:
    fields: dict[str, Any] = {
        "feature": feature,
        "mean_abs_shap": 1.0,
        "ci_low": 0.5,
        "ci_high": 1.5,
        "rank": 1,
        "rank_ci_low": 1,
        "rank_ci_high": 1,
        "heldout_increase": 3.0,
        "heldout_se": se,
        "p_heldout": p,
        "heldout_folds": 25,
    }
    return RankingEntry(**fields)


def _scope(out: Path, name: str, columns: dict[str, Any], configs: int = 60, seed: int = 0) -> None:
    """A scope's stored rows: 3 seeds a configuration; ``columns`` maps a column to a function of
    (per-configuration uniform value, rng) -> per-row values."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(0, 1, configs), 3)
    frame = pd.DataFrame(
        {"config_id": np.repeat([f"{name}-c{i}" for i in range(configs)], 3), "trial_id": np.arange(3 * configs)}
    )
    for column, make in columns.items():
        frame[column.replace("__", ":")] = make(u, rng)
    (out / "shap").mkdir(parents=True, exist_ok=True)
    frame.to_parquet(out / "shap" / f"{name.replace('/', '-')}.parquet")


def _gain(gain: float, noise: float) -> dict[str, Any]:
    """Columns whose hp gain is ``gain`` with configuration-level noise ``noise`` in each row's error."""
    return {
        "target": lambda u, rng: u * 10 + rng.normal(0, 1, len(u)),
        "context_sq_error": lambda u, rng: np.full(len(u), 10.0),
        "cv_sq_error": lambda u, rng: np.clip(10.0 * (1 - gain * 1.2) + rng.normal(0, noise, len(u)), 0, None),
    }


def test_a_first_place_by_a_hair_is_not_shown_and_a_clear_one_holds(tmp_path: Path) -> None:
    # per direction R^2 gains: A 0.40 vs B 0.37 in noise (0.395 against 0.373 in the paper's data)
    gains = {"A/x": 0.40, "A/y": 0.40, "B/x": 0.37, "B/y": 0.37, "C/x": 0.1, "C/y": 0.1}
    for seed, (scope, gain) in enumerate(gains.items()):
        _scope(tmp_path, scope, _gain(gain, noise=6.0), seed=seed)
    groups = {t: (f"{t}/x", f"{t}/y") for t in "ABC"}
    claims = [
        Sensitivity("3", "A most sensitive", groups, "A"),
        Sensitivity("3", "C least sensitive", groups, "C", highest=False),
    ]
    judged = judge_claims(_summary(), tmp_path, claims, draws=DRAWS).claims
    near, clear = judged
    assert _n(near.low) < 0 < _n(near.high) and near.verdict == "not shown"
    assert _n(near.detectable) > _n(near.estimate) > 0
    assert near.rank_low == 1 and near.rank_high == 2
    assert clear.verdict == "holds" and _n(clear.low) > 0 and clear.rank_high == 1
    assert set(clear.parts) == {f"{t}/{d}" for t in "ABC" for d in "xy"}


def test_one_holm_adjustment_across_all_the_claims(tmp_path: Path) -> None:
    # ten effects at p 0.01 each: every one holds alone, none after Holm across the ten
    features = [f"f{i}" for i in range(10)]
    summary = _summary({"PPO": [_entry(f, 0.01) for f in features]})
    judged = judge_claims(summary, tmp_path, [Effect("1", f, "PPO", f) for f in features], draws=DRAWS)
    assert [c.p_adjusted for c in judged.claims] == [0.1] * 10
    assert all(c.verdict == "not shown" and c.method == "held-out t" for c in judged.claims)
    # its smallest detectable effect: at the first Holm threshold (0.005) with 80% power, ~3.5 SE
    assert all(3.0 < _n(c.detectable) < 4.0 for c in judged.claims)
    alone = judge_claims(summary, tmp_path, [Effect("1", "f0", "PPO", "f0")], draws=DRAWS).claims[0]
    assert alone.verdict == "holds" and alone.p_adjusted == 0.01


def test_direction_needs_its_sign_and_its_effect_and_a_wrong_sign_does_not_hold(tmp_path: Path) -> None:
    _scope(
        tmp_path,
        "PPO",
        {
            "x__gamma": lambda u, rng: u,
            "shap__gamma": lambda u, rng: 50 * u + rng.normal(0, 1, len(u)),
            "x__clip_range": lambda u, rng: u,
            "shap__clip_range": lambda u, rng: rng.normal(0, 1, len(u)),
        },
    )
    summary = _summary({"PPO": [_entry("gamma", 1e-5), _entry("clip_range", 0.6)]})
    claims = [
        Direction("1", "gamma raises", "PPO", "gamma", +1),
        Direction("1", "gamma lowers", "PPO", "gamma", -1),
        Direction("1", "clip raises", "PPO", "clip_range", +1),
    ]
    up, down, noise = judge_claims(summary, tmp_path, claims, draws=DRAWS).claims
    # no resample turns the sign: the p the draws resolve, no smaller, and Holm across the three
    assert up.exceed == 0 and up.p == 1 / (DRAWS + 1) and up.p_adjusted == 3 / (DRAWS + 1)
    assert up.verdict == "holds" and _n(up.low) > 0.9
    assert down.verdict == "does not hold" and _n(down.high) < 0
    assert noise.verdict == "not shown" and _n(noise.low) < 0 < _n(noise.high)
    # 180 rows of independent noise, first Holm threshold 0.05 / 3: about 3 / sqrt(180) of rho
    assert 0.15 < _n(noise.detectable) < 0.3


def test_a_rank_claim_reads_its_margin_and_its_rank_interval(tmp_path: Path) -> None:
    _scope(
        tmp_path,
        "SAC",
        {
            "x__gamma": lambda u, rng: u,
            "shap__gamma": lambda u, rng: rng.normal(0, 10, len(u)),
            "x__learning_rate": lambda u, rng: u,
            "shap__learning_rate": lambda u, rng: rng.normal(0, 3, len(u)),
            "x__tau": lambda u, rng: u,
            "shap__tau": lambda u, rng: rng.normal(0, 1, len(u)),
        },
    )
    claims = [
        Rank("1", "gamma first", "SAC", "gamma"),
        Rank("1", "learning rate third", "SAC", "learning_rate", 3, 3),
        Rank("1", "learning rate second", "SAC", "learning_rate", 2, 2),
    ]
    first, third, second = judge_claims(_summary(), tmp_path, claims, draws=DRAWS).claims
    assert first.verdict == "holds" and first.rank_low == first.rank_high == 1
    assert abs(_n(first.estimate) - (_n(first.parts["gamma"]) - _n(first.parts["learning_rate"]))) < 1e-9
    assert third.verdict == "does not hold" and third.rank_low == third.rank_high == 2
    assert second.verdict == "holds"


def test_a_selection_claim_reads_the_algorithms_fold_models(tmp_path: Path) -> None:

    # lower gaps are better: A2C's best is 40 below PPO's, each fold model within a few units
    picks = [
        selection("A2C", "A2C", goal="best", predicted=10.0, fold_predictions=[8.0, 12.0, 9.0, 11.0, 10.0]),
        selection("PPO", "PPO", goal="best", predicted=50.0, fold_predictions=[48.0, 52.0, 50.0, 49.0, 51.0]),
    ]
    base = _summary().model_copy(update={"selections": picks})
    [best] = judge_claims(base, tmp_path, [Selected("4", "best: A2C", "best", "A2C")], draws=DRAWS).claims
    assert best.method == "fold-model jackknife" and best.goal == "best"
    assert best.estimate == 40.0 and _n(best.low) > 0 and best.verdict == "holds"
    assert best.parts == {"A2C": 10.0, "PPO": 50.0}
    [other] = judge_claims(base, tmp_path, [Selected("4", "best: PPO", "best", "PPO")], draws=DRAWS).claims
    assert other.estimate == -40.0 and other.verdict == "does not hold"
