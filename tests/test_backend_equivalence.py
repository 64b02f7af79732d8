"""analysis/backend_equivalence.py: its statistics, and the committed rows against its design."""

from __future__ import annotations

import runpy
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy import stats

ROOT = Path(__file__).resolve().parents[1]
EQUIVALENCE = runpy.run_path(str(ROOT / "analysis" / "backend_equivalence.py"))
cell, tost = EQUIVALENCE["_cell"], EQUIVALENCE["_tost"]


def _cells(gs: list[float], var: float = 0.4) -> list[dict[str, float]]:
    return [{"std_diff": g, "std_diff_var": var} for g in gs]


def test_a_cells_interval_is_welchs() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(100, 10, 5), rng.normal(120, 30, 5)
    c = cell(a, b)
    welch = stats.ttest_ind(b, a, equal_var=False).confidence_interval(0.95)
    assert c["ci95"] == pytest.approx([welch.low, welch.high])
    pooled = np.sqrt((4 * a.var(ddof=1) + 4 * b.var(ddof=1)) / 8)
    assert c["std_diff"] == pytest.approx((b.mean() - a.mean()) / pooled)


def test_identical_learners_are_equivalent_and_a_shift_is_different() -> None:
    same = tost(_cells([0.0] * 6))
    # se = sqrt(6 * 0.4) / 6 = 0.258: TOST p = P(Z > 0.5 / 0.258) = 0.026
    assert same["tost_p"] == pytest.approx(stats.norm.sf(0.5 / np.sqrt(2.4) * 6), rel=1e-9)
    assert same["verdict"] == "equivalent" and same["equivalent"]
    shifted = tost(_cells([1.0] * 6))
    assert shifted["verdict"] == "different" and not shifted["equivalent"]
    assert shifted["ci95"][0] > 0


def test_cells_that_differ_both_ways_are_not_equivalent_on_average() -> None:
    split = tost(_cells([2.0, -2.0] * 3, var=0.1))
    assert split["std_diff"] == pytest.approx(0.0) and split["tost_p"] < 0.05
    assert split["q_p"] < 0.001 and split["verdict"] == "cells disagree" and not split["equivalent"]


def test_the_designs_power_is_the_chance_identical_learners_pass() -> None:
    rng = np.random.default_rng(1)
    se = np.sqrt(2.4) / 6
    means = rng.normal(0.0, se, 20_000)  # the pooled mean of identical learners at this design
    passed = np.maximum(stats.norm.sf((means + 0.5) / se), stats.norm.cdf((means - 0.5) / se)) < 0.05
    assert tost(_cells([0.0] * 6))["power"] == pytest.approx(passed.mean(), abs=0.01)
    assert tost(_cells([0.0] * 6, var=4.0))["power"] == 0.0  # a margin inside 1.645 se can never be shown


def test_the_committed_rows_are_the_designs_trials() -> None:
    path = ROOT / "analysis" / "results" / "backend_equivalence.parquet"
    rows = pd.read_parquet(path)
    planned = {(backend, row["trial_id"]): row for backend, row in EQUIVALENCE["design"]()}
    assert len(planned) == 240
    for r in rows.itertuples():
        plan = planned[(r.backend, r.trial_id)]  # a row the design has no trial for is a KeyError
        assert (r.algorithm, r.task, r.seed, r.train_steps) == (
            plan["algorithm"],
            plan["task"],
            plan["seed"],
            plan["train_steps"],
        )
    assert not rows.duplicated(["backend", "trial_id"]).any()


def test_the_seeds_for_power_reach_it() -> None:
    def power(seeds: int) -> float:
        return tost(_cells([0.0] * 6, var=2 / seeds))["power"]

    seeds = EQUIVALENCE["seeds_for_power"](6)
    assert power(seeds) >= 0.8 > power(seeds - 1)


def test_the_docs_say_which_algorithms_stay_opt_in() -> None:
    same, shifted = tost(_cells([0.0] * 6, var=0.05)), tost(_cells([1.0] * 6))
    metrics = ("j_source", "j_target", "gap")
    data = {
        "design": {"planned_trials": 4},
        "rows": {"sb3": {"ok": 2}, "sbx": {"ok": 2}},
        "verdicts": {"PPO": dict.fromkeys(metrics, same), "SAC": {**dict.fromkeys(metrics, same), "gap": shifted}},
        "pooled": dict.fromkeys(metrics, same),
    }
    text = " ".join(EQUIVALENCE["_conclusion"](data))
    assert "SBX's PPO train policies equivalent" in text and "provisional" not in text
    assert "Not shown equivalent (SAC: gap different)" in text and "stays opt-in" in text
