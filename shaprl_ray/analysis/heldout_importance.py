"""Held-out conditional permutation importance, tested across configurations.

Each fold model of the repeated cross-validation predicts its held-out configurations twice: as
measured, and with one feature permuted across those configurations within the cells of the other
categorical features (seeds together). The increase of the squared error is the feature's held-out
importance on a configuration; its mean over the held-out configurations, the fold model's.

Where the feature carries no information on the target given the other features (and the study
drew the hyperparameters independently), its permuted values are as likely as its own, so the
increase has mean 0 on every fold. The folds' increases are correlated, though: their models share
most of their training configurations, and so any chance association of the feature with the
target. :func:`heldout_test` therefore tests the mean over the R x K fold models with the
Nadeau-Bengio corrected one-sided t-test (R x K - 1 degrees of freedom), as the cross-validation
compares its models: an analytic p, with no tail model fitted to a few refits.
``benchmarks/bench_calibration.py`` measures its false-positive rate on noise features.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from shaprl_ray.analysis.surrogate import corrected_se
from shaprl_ray.common import seeded_rng


def permute_within(cell: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A permutation of positions that moves each only among the positions of its own ``cell``."""
    order = np.arange(len(cell))
    for c in np.unique(cell):
        idx = np.flatnonzero(cell == c)
        order[idx] = idx[rng.permutation(len(idx))]
    return order


def permuted_increase(
    predict: Callable[[pd.DataFrame], np.ndarray],
    X: pd.DataFrame,
    y: np.ndarray,
    groups: np.ndarray,
    strata: dict[str, np.ndarray],
    features: Sequence[str],
    seed: int,
    *names: str,
) -> np.ndarray:
    """(features, rows): the increase of each held-out row's squared error when one feature is permuted.

    :param predict: the fold model, as a function of design-matrix rows.
    :param X: the fold's held-out rows (design matrix); ``y`` their target.
    :param groups: each row's configuration: a configuration's seeds move together.
    :param strata: per feature, each row's cell of the other categorical features (it is permuted within).
    :param names: what makes the permutations' random streams this fold's own.
    """
    y = np.asarray(y, dtype=float)
    base = (y - np.asarray(predict(X), dtype=float)) ** 2
    _, first, inverse = np.unique(np.asarray(groups), return_index=True, return_inverse=True)
    out = np.empty((len(features), len(y)))
    for j, f in enumerate(features):
        order = permute_within(np.asarray(strata[f])[first], seeded_rng(seed, "held-out importance", f, *names))
        permuted = X.copy()
        permuted[f] = X[f].to_numpy()[first[order][inverse.reshape(-1)]]
        out[j] = (y - np.asarray(predict(permuted), dtype=float)) ** 2 - base
    return out


@dataclass(frozen=True)
class HeldoutTest:
    """A feature's held-out importance over the fold models."""

    increase: float
    """Mean over the fold models of the increase of their held-out squared error (target units squared)."""
    se: float
    """Its Nadeau-Bengio standard error."""
    p: float
    """One-sided p of the corrected t-test that the mean increase is 0."""
    folds: int
    """Fold models (the test's units)."""


def heldout_test(folds: Sequence[tuple[np.ndarray, np.ndarray]], train_rows: Sequence[int]) -> list[HeldoutTest]:
    """Per feature, the one-sided corrected t-test of the fold models' mean :func:`permuted_increase`.

    :param folds: per fold model, (its held-out rows' configurations as positions, their (features,
        rows) increase); each configuration weighs the same, whatever its number of seeds.
    :param train_rows: per fold model, its training rows (the correction's test share).
    """
    per_fold = []
    shares = []
    for (configuration, values), n_train in zip(folds, train_rows, strict=True):
        _, codes, counts = np.unique(configuration, return_inverse=True, return_counts=True)
        codes = codes.reshape(-1)
        per_config = np.stack([np.bincount(codes, weights=v) / counts for v in values])
        per_fold.append(per_config.mean(axis=1))
        shares.append(len(configuration) / n_train)
    table, share = np.stack(per_fold), float(np.mean(shares))
    tests = []
    for column in table.T:
        mean, se = float(column.mean()), corrected_se(column, share)
        if not np.isfinite(se) or se <= 1e-12 * max(1.0, abs(mean)):
            p, se = 1.0, 0.0  # a feature the models ignore: permuting it changes nothing
        else:
            p = float(stats.t.sf(mean / se, df=len(column) - 1))
        tests.append(HeldoutTest(increase=mean, se=float(se), p=p, folds=len(column)))
    return tests
