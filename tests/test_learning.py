"""The analysis over training: learning curves, importance at every budget, and ``--budget``.

The datasets have a known answer at each budget: at the final budget (1,000 steps) the gap follows
:func:`synthetic_results.known_gap` (learning_rate first); at the half budget it follows gamma alone,
so the half-budget ranking must disagree with the final one.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from synthetic_results import synthetic_rows

from shaprl_ray.analysis.learning import kendall_tau, rank_agreement, tau_null_p
from shaprl_ray.analysis.options import fast
from shaprl_ray.analysis.pipeline import run_analysis
from shaprl_ray.analysis.summary import RankAgreement, RankingEntry, Summary
from shaprl_ray.cli import main
from shaprl_ray.errors import DatasetError
from shaprl_ray.store.results import ResultStore

FAST = replace(fast(), scopes=("algorithm",))
HALF, FINAL = 500, 1000


def _top(ranking: list[RankingEntry]) -> str:
    return max(ranking, key=lambda e: e.mean_abs_shap or 0.0).feature


def _agreement(summary: Summary) -> RankAgreement:
    assert summary.learning is not None
    (agreement,) = [a for a in summary.learning.agreement if a.scope == "PPO"]
    return agreement


def _two_budgets(path: Path, half_like_final: bool = False) -> Path:
    """PPO on one context, 20 configurations x 2 seeds, a row at 500 and at 1,000 steps per trial."""
    final = synthetic_rows(configs=20, algorithms=("PPO",), contexts=(("Hopper", "mj2pb"),), noise=5.0)
    rng = np.random.default_rng(1)
    rows = []
    for row in final:
        half = dict(row, budget=HALF)
        if not half_like_final:  # gamma alone, and returns half of the final ones
            gap = 400.0 * (row["gamma"] - 0.8) / 0.2 + rng.normal(0, 5.0)
            half.update(j_source=row["j_target"] / 2 + gap, j_target=row["j_target"] / 2, gap=gap)
        rows += [half, dict(row, budget=FINAL)]
    ResultStore(path).write_rows(rows, name="all")
    return path


@pytest.fixture(scope="module")
def disagreeing(tmp_path_factory) -> tuple[Path, object]:
    tmp = tmp_path_factory.mktemp("learning")
    data = _two_budgets(tmp / "data")
    return data, run_analysis(data, tmp / "a", FAST)


def test_the_curves_give_each_budgets_median_and_quartiles(disagreeing) -> None:
    _, summary = disagreeing
    learning = summary.learning
    assert learning is not None and learning.budgets == [HALF, FINAL] and learning.analysed_budget == FINAL
    points = {(p.quantity, p.budget): p for p in learning.curves if p.context == "Hopper/mj2pb"}
    assert {q for q, _ in points} >= {"j_source", "j_target", "gap"}
    for budget in (HALF, FINAL):
        p = points[("j_target", budget)]
        assert p.n_configs == 20 and p.q25 <= p.median <= p.q75
    # The half budget's target returns are half the final ones, configuration by configuration.
    assert points[("j_target", HALF)].median == pytest.approx(points[("j_target", FINAL)].median / 2)


def test_the_importance_at_each_budget_finds_that_budgets_answer(disagreeing) -> None:
    _, summary = disagreeing
    by_budget = {r.budget: r for r in summary.learning.rankings if r.scope == "PPO"}
    assert set(by_budget) == {HALF, FINAL}
    top = {b: _top(r.ranking) for b, r in by_budget.items()}
    assert top == {HALF: "gamma", FINAL: "learning_rate"}
    assert all(r.cv_r2_low > 0 for r in by_budget.values())  # each budget predicted above its mean
    agreement = _agreement(summary)
    assert agreement.budget == HALF and agreement.final_budget == FINAL
    assert not agreement.top_same and not agreement.agrees


def test_an_unchanged_ranking_agrees(tmp_path: Path) -> None:
    summary = run_analysis(_two_budgets(tmp_path / "d", half_like_final=True), tmp_path / "a", FAST)
    agreement = _agreement(summary)
    assert agreement.top_same and agreement.tau == pytest.approx(1.0)
    low, high = agreement.tau_low, agreement.tau_high
    assert low is not None and high is not None and low <= 1.0 <= high


def test_budget_picks_the_rows_and_a_missing_budget_names_those_present(disagreeing, tmp_path, capsys) -> None:
    data, _ = disagreeing
    half = run_analysis(data, tmp_path / "half", replace(FAST, budget=HALF))
    assert _top(half.rankings["PPO"]) == "gamma"
    with pytest.raises(DatasetError, match=r"no row at budget 700.*500, 1000"):
        run_analysis(data, tmp_path / "x", replace(FAST, budget=700))
    assert main(["analyze", str(data), "--out", str(tmp_path / "cli"), "--budget", "700", "--scopes", "algorithm"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "500, 1000" in err[0]
    assert not (tmp_path / "cli" / "summary.json").exists()


def test_kendall_tau_and_its_exact_null() -> None:
    assert kendall_tau([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert kendall_tau([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    # 4 items: 1 of the 24 orderings has tau = 1, and 3 more have tau >= 2/3.
    assert tau_null_p(1.0, 4) == pytest.approx(1 / 24)
    assert tau_null_p(2 / 3, 4) == pytest.approx(4 / 24)
    assert tau_null_p(-1.0, 4) == pytest.approx(1.0)


def test_rank_agreement_interval_widens_with_disagreeing_folds() -> None:
    features = ["a", "b", "c", "d"]
    full = np.array([4.0, 3.0, 2.0, 1.0])
    steady = np.tile(full, (5, 1))
    shaken = np.array([full, full[::-1], full, [3.0, 4.0, 1.0, 2.0], full])
    tight = rank_agreement("PPO", 1, 2, features, (full, steady), (full, steady), held_out_share=0.2)
    loose = rank_agreement("PPO", 1, 2, features, (full, shaken), (full, steady), held_out_share=0.2)
    assert tight.tau == loose.tau == pytest.approx(1.0) and tight.tau_low == pytest.approx(1.0)
    assert loose.tau_low is not None and tight.tau_low is not None and loose.tau_low < tight.tau_low
