"""The informative verdict that the analysis and the sizing share (``analysis/informative.py``)."""

from __future__ import annotations

import numpy as np

from shaprl_ray.analysis.informative import cv_interval, cv_test
from shaprl_ray.analysis.surrogate import r2, repeated_folds

RNG = np.random.default_rng(0)
GROUPS = np.repeat(np.arange(40), 2)
FOLDS = repeated_folds(GROUPS, 5, 3, seed=0)
Y = np.repeat(RNG.normal(size=40), 2) + RNG.normal(scale=0.3, size=80)


def _predictions(values: np.ndarray) -> list[np.ndarray]:
    return [values[test] for repeat in FOLDS for _, test in repeat]


def test_a_surrogate_that_predicts_held_out_configurations_is_informative() -> None:
    good = Y + RNG.normal(scale=0.1, size=80)
    permuted = [RNG.permutation(good) for _ in range(19)]
    verdict = cv_test(Y, FOLDS, _predictions(good), permuted, alpha=0.05)
    assert verdict.informative and verdict.cv_r2_low > 0
    # no permuted refit comes near: the permutation p is the least 19 draws resolve, 1/20, and no less
    assert verdict.p_permutation == 1 / 20
    assert np.isclose(verdict.cv_r2, r2(Y, good))  # every repeat's out-of-fold predictions are `good`
    assert verdict.oof.shape == (3, 80) and len(verdict.per_fold) == 15 and verdict.exceed == 0


def test_noise_is_not_informative_and_neither_is_a_score_whose_interval_reaches_zero() -> None:
    noise = RNG.normal(size=80)
    verdict = cv_test(Y, FOLDS, _predictions(noise), [RNG.normal(size=80) for _ in range(19)], alpha=0.05)
    assert not verdict.informative and verdict.cv_r2 < 0
    # beating the permutations is not enough: the interval must clear zero too
    weak = 0.05 * Y + RNG.normal(scale=0.02, size=80)
    score = cv_interval(Y, FOLDS, _predictions(weak))
    verdict = cv_test(Y, FOLDS, _predictions(weak), [np.full(80, Y.mean()) + 1.0 for _ in range(19)], alpha=0.05)
    assert score.cv_r2_low <= 0 and verdict.p_permutation is not None and verdict.p_permutation <= 0.05
    assert not verdict.informative and not score.informative
