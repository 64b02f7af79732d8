"""Closed-loop validation: the right trials, written as validation rows, and an honest verdict."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from shaprl_ray.analysis.options import AnalysisOptions
from shaprl_ray.analysis.summary import (
    OptionsRecord,
    Provenance,
    Selection,
    StudyDescription,
    Summary,
    SurrogateSettings,
    TargetInfo,
    write_summary,
)
from shaprl_ray.closed_loop import run_validation, validation_plan, validation_report
from shaprl_ray.store.results import read_results

PPO_BEST = {"learning_rate": 3e-3, "gamma": 0.9, "clip_range": 0.2, "n_steps": 128}
PPO_WORST = {"learning_rate": 1e-4, "gamma": 0.99, "clip_range": 0.3, "n_steps": 128}


def _selection(scope: str, goal: str, config: dict, contexts: dict[str, float]) -> dict:
    return {
        "scope": scope,
        "goal": goal,
        "algorithm": "PPO",
        "config": config,
        "predicted": float(np.mean(list(contexts.values()))),
        "by_context": contexts,
        "expected_value": 0.0,
        "shap": {},
        "closest": [],
    }


def summary_of(selections: list[dict], train_steps: int, eval_episodes: int) -> Summary:
    """A summary.json holding only what validate reads: the selections, the target and the budgets."""
    options = AnalysisOptions()
    return Summary(
        dataset="synthetic",
        provenance=Provenance(shaprl_version=None, created="2026-01-01T00:00:00", command=[]),
        study=StudyDescription(
            studies=["synthetic"],
            provenance=["synthetic"],
            n_rows=0,
            n_configs=0,
            algorithms=["PPO"],
            tasks=["InvertedPendulum"],
            directions=["mj2pb"],
            train_steps=[train_steps],
            eval_episodes=[eval_episodes],
            seeds_per_config=1.0,
            versions={},
        ),
        target=TargetInfo(name="gap", label="gap", lower_is_better=True),
        options=OptionsRecord(
            seed=0,
            folds=5,
            n_boot=1,
            scopes=["algorithm"],
            interaction_rows=None,
            n_candidates=1,
            surrogate=SurrogateSettings(**options.surrogate.__dict__),
        ),
        surrogates=[],
        rankings={},
        interactions={},
        lr_gamma_grid={},
        selections=[Selection(**s) for s in selections],
        skipped=[],
    )


def test_plan_has_k_seeds_per_selection_and_r_random_controls_per_context() -> None:
    sels = [
        _selection("PPO", "best", PPO_BEST, {"Hopper/mj2pb": -5.0, "Hopper/pb2mj": 1.0}),
        _selection("pooled", "worst", PPO_WORST, {"Hopper/mj2pb": 50.0}),
    ]
    rows, roles = validation_plan(sels, seeds=3, random_configs=4, train_steps=100, eval_episodes=2)
    selected = [r for r in rows if roles[r["config_id"]]["role"] == "selected"]
    random = [r for r in rows if roles[r["config_id"]]["role"] == "random"]
    assert len(selected) == 3 * 3  # (2 contexts + 1 context) x 3 seeds
    # Hopper/mj2pb: the pooled selection needs controls of all 4 algorithms; Hopper/pb2mj only PPO's.
    assert len(random) == (4 * 4 + 1 * 4) * 3
    assert {r["row_kind"] for r in rows} == {"validation"}
    assert len({r["trial_id"] for r in rows}) == len(rows)
    assert all(r["clip_range"] is None for r in rows if r["algorithm"] == "SAC")
    again, _ = validation_plan(sels, seeds=3, random_configs=4, train_steps=100, eval_episodes=2)
    assert again == rows  # deterministic: a rerun resumes the same trials


def _frame(values: dict[str, list[float]]) -> pd.DataFrame:
    rows = []
    for cid, vals in values.items():
        for v in vals:
            rows.append({"config_id": cid, "status": "ok", "gap": v, "j_source": 0.0, "j_target": -v})
    return pd.DataFrame(rows)


def test_report_says_whether_the_selection_beat_random() -> None:
    roles = {
        "sel": {
            "role": "selected",
            "scope": "PPO",
            "goal": "best",
            "algorithm": "PPO",
            "context": "Hopper/mj2pb",
            "config": PPO_BEST,
            "predicted": -3.0,
        }
    }
    roles.update(
        {f"r{i}": {"role": "random", "algorithm": "PPO", "context": "Hopper/mj2pb", "config": {}} for i in range(6)}
    )
    good = _frame({"sel": [-10.0, -9.0, -11.0], **{f"r{i}": [10.0 + i, 12.0 + i, 11.0 + i] for i in range(6)}})
    report = validation_report(good, roles, "gap")
    (entry,) = report["configurations"]
    assert entry["measured_mean"] == pytest.approx(-10.0)
    assert entry["ci95"][0] < -10.0 < entry["ci95"][1]
    assert entry["better_than_share_of_random"] == 1.0
    (verdict,) = report["verdicts"]
    assert verdict["beats_random"] is True and verdict["p_value"] < 0.01
    assert "Mann-Whitney" in verdict["test"]
    bad = _frame({"sel": [20.0, 21.0, 19.0], **{f"r{i}": [10.0 + i, 12.0 + i, 11.0 + i] for i in range(6)}})
    report = validation_report(bad, roles, "gap")
    assert report["verdicts"][0]["beats_random"] is False
    assert report["configurations"][0]["better_than_share_of_random"] == 0.0
    # For j_target higher is better, so the same trials (j_target = -gap) read the other way round.
    assert validation_report(good, roles, "j_target")["verdicts"][0]["beats_random"] is True


@pytest.mark.slow
def test_validate_trains_selections_and_controls_as_validation_rows(tmp_path: Path) -> None:
    analysis = tmp_path / "analysis"
    analysis.mkdir()
    sels = [
        _selection("PPO", "best", PPO_BEST, {"InvertedPendulum/mj2pb": -1.0}),
        _selection("PPO", "worst", PPO_WORST, {"InvertedPendulum/mj2pb": 5.0}),
    ]
    write_summary(summary_of(sels, train_steps=256, eval_episodes=2), analysis)
    out = tmp_path / "validation"
    report = run_validation(analysis, out, seeds=2, random_configs=2, progress="off")
    frame = read_results(out)
    assert len(frame) == 2 * 2 + 2 * 2  # 2 selections x 2 seeds + 2 controls x 2 seeds
    assert set(frame["row_kind"]) == {"validation"}
    assert set(frame["train_steps"]) == {256}
    assert (frame["status"] == "ok").all(), frame["error"].tolist()
    assert len(report["configurations"]) == 2 and len(report["verdicts"]) == 2
    assert all(c["n_seeds"] == 2 and c["n_controls"] == 2 for c in report["configurations"])
    assert (out / "validation.md").read_text().startswith("# Closed-loop validation")
    run_validation(analysis, out, seeds=2, random_configs=2, progress="off")  # resume: nothing new
    assert len(read_results(out)) == 8
