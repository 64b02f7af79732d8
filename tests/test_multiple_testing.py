"""Holm's procedure: one adjustment, and the rejections read off it."""

from __future__ import annotations

import itertools
import math

import numpy as np

from shaprl_ray.analysis.multiple_testing import holm_adjusted, holm_rejections


def _step_down(p: np.ndarray, alpha: float) -> np.ndarray:
    """The textbook procedure, written independently: reject the k-th smallest (from 0) while
    it is at most alpha / (m - k), and stop at the first that is not."""
    reject = np.zeros(len(p), bool)
    for k, i in enumerate(np.argsort(p, kind="stable")):
        if p[i] > alpha / (len(p) - k):
            break
        reject[i] = True
    return reject


def test_rejections_are_the_step_down_procedures() -> None:
    assert holm_rejections([0.001, 0.03, 0.04], 0.05).tolist() == [True, False, False]  # 0.03 > 0.05 / 2
    assert holm_rejections([0.001, 0.012, 0.02], 0.05).tolist() == [True, True, True]
    assert holm_rejections([0.04, 0.001], 0.05).tolist() == [True, True]  # the order of the family does not matter
    rng = np.random.default_rng(0)
    for _ in range(500):
        m = int(rng.integers(1, 12))
        p = rng.uniform(0, 0.1, m) ** rng.uniform(1, 3)
        assert holm_rejections(p, 0.05).tolist() == _step_down(p, 0.05).tolist(), p


def test_an_adjusted_p_value_and_its_verdict_agree() -> None:
    rng = np.random.default_rng(1)
    p = rng.uniform(0, 0.05, 20)
    adjusted = holm_adjusted(p)
    finite = [a for a in adjusted if a is not None]
    assert len(finite) == 20 and all(q >= raw for q, raw in zip(finite, p, strict=True)) and max(finite) <= 1
    order = np.argsort(p)
    assert all(finite[i] <= finite[j] for i, j in itertools.pairwise(order))  # monotone in p
    assert holm_rejections(p, 0.05).tolist() == [q <= 0.05 for q in finite]


def test_untestable_hypotheses_are_never_rejected_and_do_not_count() -> None:
    # Two tests in the family, not four: 2 x 0.02 = 0.04 <= 0.05, so both are rejected.
    p = [0.03, None, math.nan, 0.02]
    assert holm_adjusted(p) == [0.04, None, None, 0.04]
    assert holm_rejections(p, 0.05).tolist() == [True, False, False, True]
    assert holm_rejections([], 0.05).tolist() == []
