"""Learning curves: a study's checkpoints give each trial a row per budget, the final one unchanged."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from shaprl_ray.errors import DatasetError, StudyError
from shaprl_ray.store.results import ResultStore, read_results
from shaprl_ray.study.plan import plan_row
from shaprl_ray.study.study import load_study, parse_study, resumed_study
from shaprl_ray.training.trial import run_trial

PPO = {"learning_rate": 3e-4, "gamma": 0.99, "clip_range": 0.2, "n_steps": 128}
SAC = {"learning_rate": 3e-4, "gamma": 0.99, "tau": 0.005, "ent_coef": 0.1}


def test_the_default_checkpoints_are_quarters_of_the_budget() -> None:
    assert load_study("paper").budgets == (25_000, 50_000, 75_000, 100_000)
    assert load_study("smoke").budgets == (64, 128, 192, 256)
    assert load_study("paper-original").budgets == (100_000,)  # its script's own schedule
    study = parse_study({"preset": "smoke", "checkpoints": [100, 0.5]})
    assert study.budgets == (100, 128, 256)  # steps and fractions, the final budget always last


@pytest.mark.parametrize(
    "checkpoints, message",
    [
        ([0.5, 0.25], "checkpoints: must increase"),
        ([128, 64], "checkpoints: must increase"),
        ([0.5, 128], "checkpoints: must increase"),  # 0.5 of 256 is 128
        ([0.0, 1.0], r"a fraction must lie in \(0, 1\]"),
        ([1.5], r"a fraction must lie in \(0, 1\]"),
        ([300], r"300 steps lies outside \[1, train_steps = 256\]"),
        ([0], r"0 steps lies outside"),
        ([], "checkpoints: expected a non-empty list"),
        ("0.5", "checkpoints: expected a non-empty list"),
        ([True], "checkpoints: expected"),
    ],
)
def test_checkpoints_outside_the_budget_or_out_of_order_are_refused(checkpoints, message) -> None:
    with pytest.raises(StudyError, match=message):
        parse_study({"preset": "smoke", "checkpoints": checkpoints})


def test_the_paper_protocol_keeps_its_own_evaluation_schedule() -> None:
    with pytest.raises(StudyError, match="checkpoints: the paper protocol"):
        parse_study({"preset": "paper-original", "checkpoints": [0.5, 1.0]})
    # The fixed protocol's default checkpoints are not the paper protocol's: a study that names none gets none.
    assert parse_study({"protocol": "paper", "testbed": "pybullet-gym"}).budgets == (100_000,)


def test_checkpoints_round_trip_through_the_stored_study() -> None:
    import tomllib

    study = parse_study({"preset": "smoke", "checkpoints": [64, 0.75]})
    assert parse_study(tomllib.loads(study.to_toml()), default_name="other") == study


def test_a_folder_made_before_checkpoints_resumes_with_its_final_budget_only() -> None:
    study = load_study("smoke")
    legacy = "\n".join(line for line in study.to_toml().splitlines() if not line.startswith("checkpoints"))
    resumed = resumed_study(legacy, study, "/out")
    assert resumed.budgets == (study.train_steps,) and resumed.checkpoints == (1.0,)
    assert resumed_study(study.to_toml(), study, "/out") == study  # a folder that has them keeps them
    other = parse_study({"preset": "smoke", "checkpoints": [0.5]}, default_name="smoke")
    with pytest.raises(StudyError, match="holds a different study \\(checkpoints"):
        resumed_study(study.to_toml(), other, "/out")


@pytest.mark.slow
@pytest.mark.parametrize("algorithm, config", [("PPO", PPO), ("SAC", SAC)])
def test_a_trials_final_row_is_the_same_with_or_without_checkpoints(algorithm, config) -> None:
    row = plan_row("t", algorithm, "Hopper", "mj2pb", config, 7, 300, 2)
    (plain,) = run_trial(row)
    *curve, final = run_trial(row, checkpoints=(100, 200))
    measured = ["j_source", "j_source_std", "j_target", "j_target_std", "ep_len_source", "ep_len_target", "gap"]
    assert {k: final[k] for k in measured} == {k: plain[k] for k in measured}
    assert [r["budget"] for r in [*curve, final]] == [100, 200, 300] and final["budget"] == final["train_steps"]
    assert all(r["status"] == "ok" and math.isfinite(r["gap"]) for r in curve)
    # Each checkpoint measured its own policy: the one at 100 steps is not the final one.
    assert curve[0]["j_source"] != final["j_source"]
    assert 0 < curve[0]["cpu_s"] < curve[1]["cpu_s"] < final["cpu_s"]
    assert curve[0]["wall_s"] < curve[1]["wall_s"] < final["wall_s"]


def _rows(budgets: tuple[int, ...], trial_id: str = "t-c000-s0") -> list[dict]:
    base = plan_row("t", "PPO", "Hopper", "mj2pb", PPO, 1, budgets[-1], 2, config_id="t-c000", trial_suffix="s0")
    assert base["trial_id"] == trial_id
    return [
        {
            **base,
            "budget": b,
            "testbed": "twin",
            "status": "ok",
            "provenance": "shaprl-ray",
            "j_source": b / 10,
            "j_target": 1.0,
            "gap": b / 10 - 1.0,
        }
        for b in budgets
    ]


def test_a_trial_file_holds_a_row_per_budget_and_reads_at_any(tmp_path: Path) -> None:
    store = ResultStore(tmp_path)
    rows = _rows((100, 200, 300))
    store.write_trial(rows)
    assert store.row_status(rows[0]["trial_id"]) == "ok" and len(store.inventory()) == 1
    assert list(read_results(tmp_path)["budget"]) == [300]  # the final rows by default
    assert list(read_results(tmp_path, budget="all")["budget"]) == [100, 200, 300]
    assert list(read_results(tmp_path, budget=200)["gap"]) == [19.0]
    with pytest.raises(DatasetError, match=r"no row at budget 250; its rows' budgets \(steps\): 100, 200, 300"):
        read_results(tmp_path, budget=250)
    with pytest.raises(ValueError, match="the last row must be the final one"):
        store.write_trial(rows[:2])


def test_the_final_row_decides_a_trials_status(tmp_path: Path) -> None:
    from shaprl_ray.store.schema import failed_row

    store = ResultStore(tmp_path)
    *curve, final = _rows((100, 200))
    store.write_trial([*curve, failed_row(final, "FloatingPointError: diverged")])
    assert store.row_status(final["trial_id"]) == "failed" and store.statuses() == {final["trial_id"]: "failed"}
    assert list(read_results(tmp_path, budget=100)["status"]) == ["ok"]  # the policy at 100 steps was measured
