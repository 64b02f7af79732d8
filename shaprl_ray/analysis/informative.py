"""Whether a scope's surrogate is informative: its cross-validated R^2, that R^2's interval, and its
permutation test, decided in one place for the analysis and for the sizing of a study.

A scope is **informative** when both hold:

- its hyperparameters carry signal beyond the context: the R^2 of the first repeat's out-of-fold
  predictions beats the same cross-validation refitted with the hyperparameters permuted across
  configurations within the context cells (``p_permutation <= alpha``; the permutation p
  ``(1 + exceed) / (permutations + 1)``, :func:`~shaprl_ray.analysis.explanation.permutation_p`:
  19 permutations resolve p = 0.05 and no less);
- it predicts held-out configurations better than their mean: the lower end of the 95% interval of
  ``cv_r2`` is above 0 (the per-fold R^2 with the Nadeau-Bengio correction, t with folds x repeats
  - 1 degrees of freedom).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

from shaprl_ray.analysis.explanation import permutation_p
from shaprl_ray.analysis.surrogate import corrected_se, r2

Folds = Sequence[Sequence[tuple[np.ndarray, np.ndarray]]]


@dataclass(frozen=True)
class CvTest:
    """The cross-validated score of one surrogate and the verdict on it."""

    oof: np.ndarray
    """(repeats, rows) out-of-fold predictions."""
    per_fold: np.ndarray
    """R^2 on each fold's test rows, repeat after repeat."""
    test_share: float
    """Mean test rows over training rows of a fold (the Nadeau-Bengio correction's)."""
    cv_r2: float
    """Mean over repeats of the R^2 of a repeat's out-of-fold predictions."""
    cv_r2_sd: float | None
    """SD of that R^2 over the repeats (None for one repeat)."""
    cv_r2_low: float
    cv_r2_high: float
    """The 95% interval of ``cv_r2``."""
    p_permutation: float | None
    """None with fewer than two permuted refits."""
    null: np.ndarray
    """R^2 of each permuted refit's out-of-fold predictions (first repeat's folds)."""
    exceed: int
    """Permuted refits whose R^2 reached the first repeat's."""
    informative: bool


def cv_interval(y: np.ndarray, folds: Folds, predictions: Sequence[np.ndarray]) -> CvTest:
    """The cross-validated R^2 and its interval, without the permutation test (``informative`` False).

    :param folds: the repeats of (train rows, test rows) splits.
    :param predictions: each fold's predictions of its test rows, repeat after repeat, folds within.
    """
    oof = np.full((len(folds), len(y)), np.nan)
    per_fold, shares = [], []
    i = 0
    for r, repeat in enumerate(folds):
        for train, test in repeat:
            oof[r, test] = predictions[i]
            per_fold.append(r2(y[test], oof[r, test]))
            shares.append(len(test) / len(train))
            i += 1
    by_repeat = [r2(y, row) for row in oof]
    cat, share = np.array(per_fold), float(np.mean(shares))
    half = stats.t.ppf(0.975, df=len(cat) - 1) * corrected_se(cat, share)
    cv_r2 = float(np.mean(by_repeat))
    return CvTest(
        oof=oof,
        per_fold=cat,
        test_share=share,
        cv_r2=cv_r2,
        cv_r2_sd=float(np.std(by_repeat, ddof=1)) if len(folds) > 1 else None,
        cv_r2_low=cv_r2 - half,
        cv_r2_high=cv_r2 + half,
        p_permutation=None,
        null=np.empty(0),
        exceed=0,
        informative=False,
    )


def cv_test(
    y: np.ndarray, folds: Folds, predictions: Sequence[np.ndarray], permuted: Sequence[np.ndarray], alpha: float
) -> CvTest:
    """:func:`cv_interval` and the permutation test, and whether the scope is informative (the module docstring).

    :param permuted: per permuted refit, its out-of-fold predictions on the first repeat's folds.
    :param alpha: level of the permutation test.
    """
    score = cv_interval(y, folds, predictions)
    observed = r2(y, score.oof[0])
    null = np.array([r2(y, oof) for oof in permuted])
    exceed = int((null >= observed).sum())
    p = permutation_p(exceed, len(null)) if len(null) > 1 else None
    informative = p is not None and p <= alpha and score.cv_r2_low > 0
    return replace(score, p_permutation=p, null=null, exceed=exceed, informative=informative)
