"""analysis/twin_pilot.py: what it measures of the committed pilot's rows."""

from __future__ import annotations

import runpy
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
PILOT = runpy.run_path(str(ROOT / "analysis" / "twin_pilot.py"))


def test_the_checkpoints_overhead_is_the_earlier_evaluations_over_the_rest_of_each_trial() -> None:
    # Two trials of 100 steps evaluated at 50 and 100; trial b has no earlier checkpoint row (an old row).
    every = pd.DataFrame(
        {
            "trial_id": ["a", "a", "b"],
            "budget": [50, 100, 100],
            "train_steps": [100, 100, 100],
            "cpu_s": [40.0, 110.0, 50.0],
            "eval_cpu_s": [10.0, 10.0, 5.0],
            "eval_episodes": [1, 1, 1],
            "ep_len_source": [10.0, 10.0, 10.0],
            "ep_len_target": [10.0, 10.0, 10.0],
        }
    )
    o = PILOT["_checkpoint_overhead"](every)
    assert o["share"] == pytest.approx(10 / (160 - 10))  # a's mid-run evaluation over everything else
    assert o["max"] == pytest.approx(10 / 100) and o["median"] == pytest.approx(0.05)  # a: 10/100, b: 0
    assert "added **6.7%**" in PILOT["_overhead_sentence"](o)


def test_the_committed_pilot_rows_are_the_presets_plan() -> None:
    from shaprl_ray.store.results import ResultStore, read_results
    from shaprl_ray.study.plan import build_plan
    from shaprl_ray.study.study import load_study

    data = PILOT["DATA"]
    planned = {row["trial_id"] for row in build_plan(load_study(PILOT["PRESET"]))}
    stored = set(ResultStore(data).read_plan()["trial_id"])
    rows = read_results(data, budget="all")
    assert stored == planned  # the repository's copy resumes as the preset
    assert set(rows["trial_id"]) <= planned and rows["model_path"].isna().all()  # rows, no models
    assert set(rows["budget"]) <= {25_000, 50_000, 75_000, 100_000}
