"""Sizing a study from data: how many configurations and seeds a question needs (``shaprl size``).

**Method.** The dataset (a pilot, or any study) is subsampled: ``n`` configurations of every
algorithm x task x direction cell and ``s`` seeds of each, over a grid of sizes up to the
dataset's own (N configurations per cell, S seeds), each size ``replicates`` times, seeded. Each
subsample gets only the fits its estimates need, with the analysis's own functions and settings:

- per scope (the pooled one, each algorithm's, each task x direction's), one surrogate
  (:func:`~shaprl_ray.analysis.surrogate.fit_catboost`) and its mean |SHAP| per hyperparameter
  (:func:`~shaprl_ray.analysis.explanation.shap_values`, as the analysis's final fit): the ranking;
- at every other number of configurations, with the fewest and the most seeds, on the first
  ``informative_replicates`` subsamples, and on the full dataset: the repeated cross-validation
  and the permutation test, and whether the scope is informative
  (:func:`~shaprl_ray.analysis.informative.cv_test`, the analysis's definition; where the CV
  interval's lower end is not above 0 the verdict is no without the permutations);
- on the full dataset, ``null_permutations`` null refits per hyperparameter
  (:func:`~shaprl_ray.analysis.refits.null_task`, the analysis's): the floor of the importances.

**Estimates**, per scope, as curves over (configurations per cell, seeds per configuration):

- ``tau``: Kendall's tau of a study's hyperparameter ranking against the true one, the ranking an
  unlimited study finds; ``top1``: the probability that its top hyperparameter is the true top.
  Both come from the importance model (:mod:`~shaprl_ray.analysis.sizing_model`), which the
  subsamples' rankings fit: it separates the configuration effect from the seed noise and from the
  floor that noise gives every hyperparameter's importance. Beside them, at the subsampled sizes,
  ``measured``: the subsamples' agreement with the full dataset's own ranking, and ``fitted``: the
  model's value of that same figure (its check). The measured figure is not the estimate because
  a subsample shares configurations with the dataset: it reaches 1 at the full size whatever the
  data, so a pure-noise dataset would seem to reach any target there.
- ``informative``: the probability that a study of that size is informative, from the probit model
  of the subsamples' verdicts; ``measured``: their share at each size tested.

Every estimate carries a 95% interval (bootstrap over the subsamples, the truth's uncertainty
included; the probit's Laplace approximation). Past the dataset's size (more configurations, up to
``extrapolate`` times N, or more seeds) the curves are the models' extrapolation, marked so.

**The answer**: the cheapest size (fewest trials: configurations x seeds x cells) at which every
scope named by the targets reaches them on the estimates (default: tau >= 0.8 and top-1 >= 0.8 in
each algorithm's scope), the scopes that decide it, and each scope's own cheapest size; or that no
size up to the extrapolation's limit does, and which scopes stop it.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from shaprl_ray.analysis.explanation import importance, shap_values
from shaprl_ray.analysis.informative import cv_interval, cv_test
from shaprl_ray.analysis.pipeline import load, scopes_of
from shaprl_ray.analysis.refits import Runner, ScopeData, installed, null_task, permuted_oof
from shaprl_ray.analysis.scope import Prepared, Scope, prepare
from shaprl_ray.analysis.selection import effective_spaces
from shaprl_ray.analysis.sizing_answer import Measurements, ScopeMeasurements, SizeRecord, size_from
from shaprl_ray.analysis.sizing_model import Size
from shaprl_ray.analysis.sizing_options import SizingOptions
from shaprl_ray.analysis.surrogate import fit_catboost, pool, repeated_folds
from shaprl_ray.common import seeded_rng
from shaprl_ray.errors import DatasetError, ShaprlError
from shaprl_ray.vocab import SCOPE_TYPES

#: What the dataset must hold: seeds to tell seed noise from configurations, configurations to subsample.
MIN_SEEDS = 2
MIN_CONFIGS = 10
#: The smallest subsample, in configurations per cell.
SMALLEST = 5
CELL = ("algorithm", "task", "direction")

# --- subsampling ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Layout:
    """Where each cell's configurations and each configuration's seeds are in the frame."""

    cells: list[list[np.ndarray]]
    """Per cell, per configuration, its rows (positions in the frame)."""
    configs: int
    """N: the fewest configurations of a cell."""
    seeds: int
    """S: the most common number of seeds of a configuration."""


def layout(frame: pd.DataFrame) -> Layout:
    """The dataset's cells; :class:`DatasetError` where it is too small to size from (one line)."""
    positions = pd.Series(np.arange(len(frame)))
    cells, per_cell, seeds = [], {}, []
    for key, rows in frame.groupby(list(CELL), sort=True):
        configs = [positions[idx].to_numpy() for _, idx in rows.groupby("config_id", sort=True).groups.items()]
        cells.append(configs)
        per_cell["/".join(map(str, key))] = len(configs)
        seeds += [len(c) for c in configs]
    most = max(seeds)
    if most < MIN_SEEDS:
        raise DatasetError(
            f"sizing needs at least {MIN_SEEDS} seeds of a configuration to tell seed noise from the "
            f"configuration's effect; this dataset has {most} per configuration"
        )
    small = min(per_cell, key=lambda k: per_cell[k])
    if per_cell[small] < MIN_CONFIGS:
        raise DatasetError(
            f"sizing needs at least {MIN_CONFIGS} configurations per context (algorithm x task x direction) "
            f"to subsample; {small} has {per_cell[small]}"
        )
    common = int(pd.Series(seeds).mode().max())
    return Layout(cells, per_cell[small], max(common, MIN_SEEDS))


def subsample(shape: Layout, size: Size, rng: np.random.Generator) -> np.ndarray:
    """Sorted frame positions of ``n`` configurations of every cell and ``s`` seeds of each."""
    n, s = size
    chosen = []
    for configs in shape.cells:
        for c in rng.choice(len(configs), size=min(n, len(configs)), replace=False):
            rows = configs[c]
            chosen.append(rows if len(rows) <= s else rng.choice(rows, size=s, replace=False))
    return np.sort(np.concatenate(chosen))


def config_grid(configs: int) -> list[int]:
    """N, N/sqrt 2, N/2, ... down to :data:`SMALLEST` configurations per cell, ascending."""
    values = {configs}
    j = 1
    while round(configs / 2 ** (j / 2)) >= SMALLEST:
        values.add(round(configs / 2 ** (j / 2)))
        j += 1
    return sorted(values)


# --- the tasks (run in the analysis's worker processes) ------------------------------------------


def _subset(d: ScopeData, rows: np.ndarray, folds: int, repeats: int) -> ScopeData:
    """The scope's data on ``rows`` only (positions in its own rows), as :func:`prepare` makes it
    for a dataset of those rows: the same features, cells and seed, its own folds."""
    groups = d.groups[rows]
    return replace(
        d,
        X=d.X.iloc[rows].reset_index(drop=True),
        y=d.y[rows],
        groups=groups,
        cells=d.cells[rows],
        strata={k: v[rows] for k, v in d.strata.items()},
        folds=repeated_folds(groups, folds, repeats, d.seed) if repeats else [],
    )


def ranking_task(scope: str, rows: np.ndarray) -> np.ndarray:
    """Mean |SHAP| per feature of the scope's surrogate fitted on ``rows`` (the analysis's final fit)."""
    d = _subset(installed(scope), rows, 0, 0)
    model = fit_catboost(d.X, d.y, d.features, d.params)
    return importance(shap_values(model, d.X, d.features))


def informative_task(
    scope: str, rows: np.ndarray, folds: int, repeats: int, permutations: int, alpha: float
) -> tuple[bool, float]:
    """Whether the scope's surrogate on ``rows`` is informative (the analysis's test), and its CV R^2."""
    d = _subset(installed(scope), rows, folds, repeats)
    predictions = []
    for repeat in d.folds:
        for train, test in repeat:
            model = fit_catboost(d.X.iloc[train].reset_index(drop=True), d.y[train], d.features, d.params)
            predictions.append(np.asarray(model.predict(pool(d.X.iloc[test], d.features))))
    score = cv_interval(d.y, d.folds, predictions)
    if score.cv_r2_low <= 0:  # not informative whatever the permutation test finds
        return False, score.cv_r2
    verdict = cv_test(d.y, d.folds, predictions, [permuted_oof(d, b) for b in range(permutations)], alpha)
    return verdict.informative, verdict.cv_r2


# --- the sizing ----------------------------------------------------------------------------------


def _targeted(scopes: Sequence[Scope], names: Sequence[str]) -> list[str]:
    valid = [s.name for s in scopes]
    for name in names:
        if name not in SCOPE_TYPES and name not in valid:
            raise ShaprlError(
                f"target scope {name!r} is neither a scope type ({', '.join(SCOPE_TYPES)}) nor a scope "
                f"of this dataset ({', '.join(valid)})"
            )
    picked = [s.name for s in scopes if s.name in names or s.scope_type in names]
    if not picked:
        raise ShaprlError(f"no scope of this dataset is of the target scopes {', '.join(names)}")
    return picked


def _scopes(dataset: str | os.PathLike, frame: pd.DataFrame, y: pd.Series, options: SizingOptions):
    """Each fittable scope's data, as the analysis prepares it (without the selections' candidates),
    and where each frame row is among its scope's rows (-1: not in it)."""
    a = options.analysis
    spaces, _ = effective_spaces(dataset, frame)
    scopes, _ = scopes_of(frame, a.scopes)
    _targeted(scopes, options.targets.scopes)  # a bad target scope fails before any fit
    data: dict[str, ScopeData] = {}
    local: dict[str, np.ndarray] = {}
    for scope in scopes:
        prepared = prepare(scope, frame, y, a, spaces)
        if not isinstance(prepared, Prepared):
            continue  # too few configurations for the folds: the analysis skips it too
        data[scope.name] = replace(prepared.data, candidates={}, returns={})
        position = np.full(len(frame), -1)
        position[scope.mask] = np.arange(int(scope.mask.sum()))
        local[scope.name] = position
    if not data:
        raise DatasetError("no scope has enough configurations to fit a surrogate")
    return data, local


def measure(dataset: str | os.PathLike, options: SizingOptions | None = None) -> Measurements:
    """Subsample ``dataset`` and fit what each estimate needs (the module docstring's method)."""
    t0 = time.perf_counter()
    options = options or SizingOptions()
    a = options.analysis
    frame, y, _, _ = load(dataset, a.target, a.include_validation, a.pool, a.budget)
    shape = layout(frame)
    N, S = shape.configs, shape.seeds
    data, local = _scopes(dataset, frame, y, options)
    grid = sorted(options.configs) or config_grid(N)
    seeds = sorted(options.seeds) or list(range(1, S + 1))
    if max(grid) > N or min(grid) < 2 or max(seeds) > S or min(seeds) < 1:
        raise ShaprlError(f"subsample sizes: 2 to the dataset's {N} configurations per cell, 1 to its {S} seeds")
    sizes = [(n, s) for n in grid for s in seeds if (n, s) != (N, S)]
    tested_n = set(grid[::-2])
    tested = [g for g in sizes if g[0] in tested_n and g[1] in (seeds[0], seeds[-1])]
    plan = {
        (g, r): subsample(shape, g, seeded_rng(a.seed, "size", f"{g[0]}x{g[1]}", str(r)))
        for g in sizes
        for r in range(options.replicates)
    }
    inform_keys = [(g, r) for g in tested for r in range(options.informative_replicates)]
    everything = np.arange(len(frame))
    timing = {"prepare": time.perf_counter() - t0}

    def rows_of(name: str, rows: np.ndarray) -> np.ndarray:
        p = local[name][rows]
        return p[p >= 0]

    t = time.perf_counter()
    test = a.folds, a.repeats, a.permutations, a.alpha
    names = list(data)
    with Runner(data, a.surrogate.threads) as runner:
        # everything queued before anything is awaited; the informative tests, the dearest, last
        wait_rankings = {
            n: runner.submit("rankings", ranking_task, [(n, rows_of(n, rows)) for rows in plan.values()]) for n in names
        }
        wait_references = runner.submit("rankings", ranking_task, [(n, rows_of(n, everything)) for n in names])
        wait_nulls = {
            n: runner.submit(
                "floors (null refits)",
                null_task,
                [(n, h, b) for h in data[n].features.numeric for b in range(options.null_permutations)],
            )
            for n in names
        }
        wait_tests = {
            n: runner.submit(
                "informative tests",
                informative_task,
                [(n, rows_of(n, plan[key]), *test) for key in inform_keys]
                + ([(n, rows_of(n, everything), *test)] if options.informative_replicates else []),
            )
            for n in names
        }
        rankings = {n: wait() for n, wait in wait_rankings.items()}
        references = dict(zip(names, wait_references(), strict=True))
        nulls = {n: wait() for n, wait in wait_nulls.items()}
        tests = {n: wait() for n, wait in wait_tests.items()}
    timing["fits (wall)"] = time.perf_counter() - t
    timing.update({f"cpu: {kind}": seconds for kind, seconds in runner.cpu.items()})

    scopes = []
    for n in names:
        d = data[n]
        hp = [d.features.names.index(h) for h in d.features.numeric]
        samples: dict[Size, list[np.ndarray]] = {}
        for (g, _), vector in zip(plan, rankings[n], strict=True):
            samples.setdefault(g, []).append(vector[hp])
        draws = np.array(nulls[n], float).reshape(len(hp), options.null_permutations)
        verdicts = [(g, bool(v[0])) for (g, _), v in zip(inform_keys, tests[n], strict=False)]
        if options.informative_replicates:
            verdicts.append(((N, S), bool(tests[n][-1][0])))
        scopes.append(
            ScopeMeasurements(
                name=n,
                scope_type=d.scope_type,
                hyperparameters=list(d.features.numeric),
                reference=references[n][hp],
                floor=draws.mean(axis=1),
                floor_se=draws.std(axis=1, ddof=1) / np.sqrt(draws.shape[1]),
                samples={g: np.array(v) for g, v in samples.items()},
                verdicts=verdicts,
            )
        )
    timing["measure"] = time.perf_counter() - t0
    return Measurements(
        dataset=str(dataset),
        target=a.target,
        configs=N,
        seeds=S,
        cells=len(shape.cells),
        contexts=sorted(f"{t}/{d}" for t, d in frame[["task", "direction"]].drop_duplicates().itertuples(index=False)),
        train_steps=sorted({int(v) for v in frame["train_steps"].dropna()}),
        algorithms=sorted(frame["algorithm"].unique().tolist()),
        rows=len(frame),
        grid=grid,
        scopes=scopes,
        timing=timing,
    )


def size_dataset(dataset: str | os.PathLike, options: SizingOptions | None = None) -> SizeRecord:
    """Size a study from ``dataset`` (the module docstring): :func:`measure`, then
    :func:`~shaprl_ray.analysis.sizing_answer.size_from`."""
    options = options or SizingOptions()
    return size_from(measure(dataset, options), options)
