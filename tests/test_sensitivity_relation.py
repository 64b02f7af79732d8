"""S(theta) against |gap| per context: the confounding by J_source is removed, and the p-values are Holm's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from shaprl_ray.analysis.multiple_testing import holm_adjusted
from shaprl_ray.analysis.sensitivity_relation import partial_spearman, sensitivity_relation


def _n(value: float | None) -> float:
    assert value is not None
    return value


def _rows(task: str, s_of, n: int = 150, seed: int = 0) -> list[dict]:
    """Rows of one context: J_source spread tenfold, |gap| grows with it, S = s_of(j_source, gap, rng)."""
    rng = np.random.default_rng(seed)
    j_source = rng.uniform(100, 1000, size=n)
    gap = 0.5 * j_source * rng.lognormal(0, 0.3, size=n)
    s = s_of(j_source, gap, rng)
    return [
        {
            "trial_id": f"{task}-{i}",
            "algorithm": "PPO",
            "task": task,
            "direction": "mj2pb",
            "sensitivity": s[i],
            "sensitivity_se": 0.1 * s[i],
            "sensitivity_json": '{"delta": 0.05, "episodes": 5}',
            "j_source": j_source[i],
            "j_target": j_source[i] - gap[i],
            "gap": gap[i],
        }
        for i in range(n)
    ]


def test_a_relation_through_j_source_only_is_not_taken_for_one_with_the_gap(tmp_path: Path) -> None:
    # Hopper: S grows with J_source but knows nothing else of the gap. Walker2d: S follows the gap itself.
    confounded = _rows("Hopper", lambda j, gap, rng: 0.1 * j * rng.lognormal(0, 0.3, size=len(j)))
    real = _rows("Walker2d", lambda j, gap, rng: 0.2 * gap * rng.lognormal(0, 0.05, size=len(j)), seed=1)
    section = sensitivity_relation(pd.DataFrame(confounded + real), tmp_path, seed=0)
    by = {c.task: c for c in section.by_context}
    assert _n(by["Hopper"].spearman_abs_gap) > 0.5 and _n(by["Hopper"].p_abs_gap_holm) < 0.01  # the raw rho is fooled
    assert abs(_n(by["Hopper"].partial_spearman_abs_gap)) < 0.2 and _n(by["Hopper"].p_partial_holm) > 0.05
    assert abs(_n(by["Hopper"].elasticity_spearman)) < 0.2 and _n(by["Hopper"].p_elasticity_holm) > 0.05
    assert _n(by["Walker2d"].partial_spearman_abs_gap) > 0.8 and _n(by["Walker2d"].p_partial_holm) < 1e-6
    assert _n(by["Walker2d"].elasticity_spearman) > 0.8 and _n(by["Walker2d"].p_elasticity_holm) <= 2 / 1000
    assert section.permutations == 999 and section.permutation_seed == 0
    assert by["Hopper"].n_below_2se == 0
    ps = [c.p_partial for c in section.by_context]
    assert [c.p_partial_holm for c in section.by_context] == pytest.approx(holm_adjusted(ps))
    assert (tmp_path / "sensitivity.parquet").is_file()


def test_the_elasticity_test_is_not_fooled_by_the_shared_denominator(tmp_path: Path) -> None:
    """S and |gap| independent of each other and of J_source: S/|J| and |gap|/|J| still rank
    together through 1/|J| (a ratio correlation); the permutation null keeps the denominator."""
    rng = np.random.default_rng(3)
    rows = _rows("Hopper", lambda j, gap, rng: rng.lognormal(3, 0.3, size=len(j)))
    for row in rows:  # a gap that knows nothing of J_source
        row["gap"] = float(rng.uniform(50, 100))
        row["j_target"] = row["j_source"] - row["gap"]
    (context,) = sensitivity_relation(pd.DataFrame(rows), tmp_path).by_context
    assert _n(context.elasticity_spearman) > 0.5  # the spurious ratio correlation
    assert _n(context.p_elasticity) > 0.05  # ... which the null reproduces
    assert abs(_n(context.partial_spearman_abs_gap)) < 0.2


def test_partial_spearman_matches_its_definition() -> None:
    rng = np.random.default_rng(2)
    z = rng.normal(size=200)
    x, y = z + rng.normal(size=200), z + rng.normal(size=200)
    r, p = partial_spearman(x, y, z)
    assert abs(r) < 0.15 and p > 0.05
    r, p = partial_spearman(x, x + 0.1 * rng.normal(size=200), z)
    assert r > 0.9 and p < 1e-10
