"""Split-conformal intervals: the finite-sample guarantee, Mondrian cells, coverage counted."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shaprl_ray.analysis.conformal import (
    calibrate,
    conformal_quantile,
    conformity_scores,
    coverage,
)


def test_quantile_rank_is_ceil_n_plus_one_times_level() -> None:
    scores = np.arange(1.0, 10.0)  # 9 scores
    assert conformal_quantile(scores, 0.9) == 9.0  # ceil(10 * 0.9) = 9
    assert conformal_quantile(scores, 0.5) == 5.0  # ceil(5) = 5
    assert conformal_quantile(scores[:8], 0.9) == math.inf  # ceil(8.1) = 9 > 8 scores
    # Row scores of 3 configurations x 2 seeds: the rank of 3 units, taken at the same share of rows.
    assert conformal_quantile(np.arange(1.0, 7.0), 0.5, n=3) == 4.0  # ceil(4 * 0.5) = 2 of 3 -> 4 of 6


def test_the_finite_sample_guarantee_holds_exactly() -> None:
    """With 19 exchangeable continuous scores and level 0.9 the 18th smallest covers a new score
    with probability exactly 18/20 (Monte Carlo over 20,000 draws)."""
    rng = np.random.default_rng(0)
    draws = rng.standard_t(3, size=(20_000, 20))
    q = np.array([conformal_quantile(d[:19], 0.9) for d in draws])
    assert np.mean(draws[:, 19] <= q) == pytest.approx(0.9, abs=0.006)


def _residual_data(configs: int = 600, seeds: int = 3, seed: int = 1):
    """Two cells whose residual scales differ tenfold; a configuration's seeds share an error."""
    rng = np.random.default_rng(seed)
    groups = np.repeat(np.arange(configs), seeds)
    cells = np.where(groups % 2 == 0, "Hopper/mj2pb", "HalfCheetah/mj2pb")
    scale = np.where(cells == "Hopper/mj2pb", 10.0, 100.0)
    shared = rng.normal(size=configs)[groups]
    y = rng.normal(size=len(groups)) * 50
    oof = y - scale * (shared + rng.normal(size=len(groups)) * 0.5)
    return y, oof, groups, cells


def test_configuration_scores_are_seed_means_of_the_residuals() -> None:
    y = np.array([1.0, 3.0, 10.0, 14.0])
    oof = np.array([[0.0, 0.0, 10.0, 10.0], [2.0, 2.0, 10.0, 12.0]])  # two CV repeats: averaged
    scores = conformity_scores(y, oof, np.array([0, 0, 1, 1]), np.array(["a", "a", "b", "b"]), "config")
    assert scores["score"].tolist() == [1.0, 1.5]
    rows = conformity_scores(y, oof, np.array([0, 0, 1, 1]), np.array(["a", "a", "b", "b"]), "row")
    assert rows["score"].tolist() == [0.0, 2.0, 0.0, 3.0]


@pytest.mark.parametrize("unit", ["config", "row"])
def test_mondrian_intervals_cover_every_cell_on_held_out_configurations(unit: str) -> None:
    y, oof, groups, cells = _residual_data()
    cal = calibrate(y, oof, groups, cells, level=0.9, unit=unit)
    assert cal.configs == {"HalfCheetah/mj2pb": 300, "Hopper/mj2pb": 300}
    assert cal.half_width["HalfCheetah/mj2pb"] == pytest.approx(10 * cal.half_width["Hopper/mj2pb"], rel=0.25)
    low, high = cal.interval(5.0, "Hopper/mj2pb")
    assert high - 5.0 == 5.0 - low == cal.half_width["Hopper/mj2pb"]
    assert cal.interval(0.0, "Walker2d/pb2mj")[1] == cal.pooled  # an unseen cell: the pooled width
    # Calibrated on half the configurations, the widths cover the other half's at the level, cell by cell.
    half = groups % 4 < 2
    cal = calibrate(y[half], oof[half], groups[half], cells[half], level=0.9, unit=unit)
    fresh = conformity_scores(y[~half], oof[~half], groups[~half], cells[~half], unit)
    inside = fresh["score"].to_numpy() <= fresh["cell"].map(cal.half_width).to_numpy()
    assert len(fresh) == (300 if unit == "config" else 900)
    for cell in cal.half_width:
        assert inside[fresh["cell"].to_numpy() == cell].mean() == pytest.approx(0.9, abs=0.05)


def test_one_width_for_all_cells_would_miss_the_noisy_one() -> None:
    """What the cells buy: the pooled width covers the quiet cell always and the noisy one too rarely."""
    y, oof, groups, cells = _residual_data()
    cal = calibrate(y, oof, groups, cells, level=0.9)
    scores = conformity_scores(y, oof, groups, cells, "config")
    noisy = scores[scores["cell"] == "HalfCheetah/mj2pb"]["score"]
    quiet = scores[scores["cell"] == "Hopper/mj2pb"]["score"]
    assert (quiet <= cal.pooled).mean() == 1.0
    assert (noisy <= cal.pooled).mean() < 0.85


def test_coverage_counts_measured_values_inside_their_intervals() -> None:
    assert coverage([1.0, 5.0, 9.0], [0.0, 6.0, 8.0], [2.0, 7.0, 9.0]) == pytest.approx(2 / 3)
    assert math.isnan(coverage([], [], []))
