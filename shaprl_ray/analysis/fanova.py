"""Variance shares of the surrogate (functional ANOVA), and how they compare with the other importances.

**fANOVA** (Hutter, Hoos & Leyton-Brown 2014; van Rijn & Hutter 2018): over the distribution the
space is sampled from (Table 1: log-uniform, uniform, a uniform choice), ``f(theta)`` in one
context splits into orthogonal parts, a constant, one main effect per hyperparameter, one part per
pair and the rest; each part's variance over the total is its *share*. The *total* share of a
hyperparameter (Sobol's total index) adds every part it takes part in: ``E[Var(f | the others)] / Var(f)``.
Unlike mean |SHAP|, no background distribution is chosen: the measure is the sampling distribution.

:func:`fanova` evaluates the surrogate on the product grid of each range's equal-probability
midpoints (:func:`~shaprl_ray.analysis.surface.quantile_grid`; a choice's listed values) and
decomposes that grid function exactly: the midpoint rule for the integrals, the same points for
every part. A tree ensemble is a step function whose steps the grid resolves to ``1 / points`` of
each range. The decomposition over all contexts (``context="all"``) is the within-context one:
each part's variance summed over the contexts, over the summed total.

:func:`permutation_importance` is the third view: how much a fold model's held-out squared error
grows when one feature is permuted across the held-out configurations (seeds together, within
strata). :func:`compare_importances` lines the three up by rank and names where they disagree.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from shaprl_ray.analysis.heldout_importance import permute_within
from shaprl_ray.analysis.surface import ALL_CONTEXTS, Predict, by_context, context_names, quantile_grid
from shaprl_ray.common import seeded_rng
from shaprl_ray.vocab import Range


@dataclass(frozen=True)
class PairShare:
    a: str
    b: str
    share: float


@dataclass(frozen=True)
class Fanova:
    """The variance decomposition of one algorithm's surrogate in one context (or within all)."""

    algorithm: str
    context: str
    variance: float
    """Total variance of ``f`` over the space (target units squared; for ``all``, the mean over contexts)."""
    main: dict[str, float]
    """Share of the variance of each hyperparameter's main effect."""
    pairs: list[PairShare]
    """Share of each pair's interaction effect (beyond the two main effects)."""
    total: dict[str, float]
    """Total-effect share of each hyperparameter (its main effect and every interaction it is in)."""
    points: int
    """Grid points per continuous range."""

    @property
    def higher_order(self) -> float:
        """The share left to interactions of three or more hyperparameters."""
        return 1.0 - sum(self.main.values()) - sum(p.share for p in self.pairs) if self.variance > 0 else 0.0


def fanova(
    predict: Predict,
    algorithm: str,
    space: Mapping[str, Range],
    contexts: pd.DataFrame,
    points: int = 16,
) -> list[Fanova]:
    """The fANOVA of ``algorithm``'s surrogate in every context, then within all of them.

    :param points: grid points per continuous range (a choice takes its listed values); the
        surrogate is evaluated on ``points^d`` configurations per context.
    """
    names = list(space)
    grids = [quantile_grid(space[n], points) for n in names]
    mesh = np.meshgrid(*grids, indexing="ij")
    configs = pd.DataFrame({n: m.ravel() for n, m in zip(names, mesh, strict=True)})
    pred = by_context(predict, configs, algorithm, contexts)
    tensor = pred.reshape(*mesh[0].shape, len(contexts))
    parts = [_decompose(tensor[..., k]) for k in range(len(contexts))]
    out = []
    for name, (variance, main, pairs, total) in zip(context_names(contexts), parts, strict=True):
        out.append(_record(algorithm, name, names, variance, main, pairs, total, points))
    variance = float(np.mean([p[0] for p in parts]))
    main = np.mean([p[1] for p in parts], axis=0)
    pairs = {k: float(np.mean([p[2][k] for p in parts])) for k in parts[0][2]}
    total = np.mean([p[3] for p in parts], axis=0)
    out.append(_record(algorithm, ALL_CONTEXTS, names, variance, main, pairs, total, points))
    return out


def _decompose(f: np.ndarray) -> tuple[float, np.ndarray, dict[tuple[int, int], float], np.ndarray]:
    """(variance, main-effect variances, pair-effect variances, total-effect variances) of a grid function."""
    d = f.ndim
    f0 = f.mean()
    main_effects = [f.mean(axis=tuple(j for j in range(d) if j != i)) - f0 for i in range(d)]
    main = np.array([np.mean(m**2) for m in main_effects])
    pairs = {}
    for i, j in itertools.combinations(range(d), 2):
        joint = f.mean(axis=tuple(k for k in range(d) if k not in (i, j))) - f0
        pairs[(i, j)] = float(np.mean((joint - main_effects[i][:, None] - main_effects[j][None, :]) ** 2))
    total = np.array([f.var(axis=i).mean() for i in range(d)])
    return float(f.var()), main, pairs, total


def _record(
    algorithm: str,
    context: str,
    names: list[str],
    variance: float,
    main: np.ndarray,
    pairs: dict[tuple[int, int], float],
    total: np.ndarray,
    points: int,
) -> Fanova:
    def share(v: float) -> float:
        return float(v / variance) if variance > 0 else 0.0

    return Fanova(
        algorithm=algorithm,
        context=context,
        variance=variance,
        main={n: share(v) for n, v in zip(names, main, strict=True)},
        pairs=[PairShare(names[i], names[j], share(v)) for (i, j), v in pairs.items()],
        total={n: share(v) for n, v in zip(names, total, strict=True)},
        points=points,
    )


def permutation_importance(
    folds: Sequence[tuple[Predict, np.ndarray]],
    rows: pd.DataFrame,
    y: np.ndarray,
    features: Sequence[str],
    groups: np.ndarray,
    strata: np.ndarray | None = None,
    repeats: int = 3,
    seed: int = 0,
) -> dict[str, float]:
    """Mean increase of the held-out squared error when one feature is permuted (target units squared).

    :param folds: (fold model, indices of its held-out rows) per fold.
    :param rows: the rows in the dataset's columns (what :data:`Predict` takes).
    :param y: the target per row.
    :param features: the columns to permute, one at a time.
    :param groups: configuration per row: a configuration's seeds move together.
    :param strata: per row, the cell its configuration may be permuted within (None: one cell).
    :param repeats: permutations per fold and feature.
    """
    y = np.asarray(y, dtype=float)
    strata = np.zeros(len(rows), int) if strata is None else np.asarray(strata)
    increase: dict[str, list[float]] = {f: [] for f in features}
    for k, (predict, test) in enumerate(folds):
        held = rows.iloc[test].reset_index(drop=True)
        base = np.mean((y[test] - np.asarray(predict(held), dtype=float)) ** 2)
        _, first, inverse = np.unique(np.asarray(groups)[test], return_index=True, return_inverse=True)
        cell = strata[test][first]
        for f in features:
            for r in range(repeats):
                rng = seeded_rng(seed, "permutation importance", str(k), f, str(r))
                order = permute_within(cell, rng)
                permuted = held.copy()
                permuted[f] = held[f].to_numpy()[first[order][inverse]]
                loss = np.mean((y[test] - np.asarray(predict(permuted), dtype=float)) ** 2)
                increase[f].append(loss - base)
    return {f: float(np.mean(v)) for f, v in increase.items()}


@dataclass(frozen=True)
class ImportanceAgreement:
    """Several importance measures of the same features, by rank (1 = most important)."""

    features: list[str]
    ranks: dict[str, list[int]]
    """Per measure, the rank of each of ``features``."""
    spearman: dict[str, float]
    """``"a~b"`` -> Spearman's rho between measures a and b (NaN where a measure is constant)."""
    top: dict[str, str]
    """Per measure, its most important feature."""
    disagreements: list[str]
    """Features whose ranks differ by two or more between some two measures."""

    @property
    def agree_on_top(self) -> bool:
        return len(set(self.top.values())) == 1


def compare_importances(measures: Mapping[str, Mapping[str, float]]) -> ImportanceAgreement:
    """Rank the features common to every measure and say where the measures disagree."""
    names = list(measures)
    features = [f for f in measures[names[0]] if all(f in measures[m] for m in names)]
    ranks = {}
    for m in names:
        values = np.array([measures[m][f] for f in features], dtype=float)
        ranks[m] = [int(r) for r in stats.rankdata(-values, method="min")]
    spearman = {}
    for a, b in itertools.combinations(names, 2):
        va = [measures[a][f] for f in features]
        vb = [measures[b][f] for f in features]
        constant = len(set(va)) < 2 or len(set(vb)) < 2
        spearman[f"{a}~{b}"] = float("nan") if constant else float(stats.spearmanr(va, vb).statistic)
    top = {m: features[int(np.argmin(ranks[m]))] for m in names}
    spread = [max(ranks[m][i] for m in names) - min(ranks[m][i] for m in names) for i in range(len(features))]
    return ImportanceAgreement(
        features=features,
        ranks=ranks,
        spearman=spearman,
        top=top,
        disagreements=[f for f, s in zip(features, spread, strict=True) if s >= 2],
    )
