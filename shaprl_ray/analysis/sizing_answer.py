"""The answer of ``shaprl size`` from what :func:`~shaprl_ray.analysis.sizing.measure` measured:
each scope's models (:mod:`~shaprl_ray.analysis.sizing_model`), its curves, the cheapest size that
reaches the targets, and the record that holds them (written as ``size.json``), with its few lines
for the command line.

The record is plain data: per scope, one curve per metric over (configurations per cell, seeds per
configuration), each point an estimate with its 95% interval, marked where it is extrapolated past
the dataset, and beside it at the subsampled sizes what the subsamples measured; the cheapest size
(fewest trials: configurations x seeds x cells) at which every target scope reaches the targets on
the estimates, the scopes that decide it, and each scope's own cheapest size; and what a cost model
needs to price it.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shaprl_ray.analysis import sizing_model
from shaprl_ray.analysis.sizing_model import Size
from shaprl_ray.analysis.sizing_options import SizingOptions
from shaprl_ray.common import seeded_rng
from shaprl_ray.errors import ShaprlError

SIZE_FILE = "size.json"
METRICS = ("tau", "top1", "informative")

MODEL = (
    "tau and top1: importance model. A study of n configurations per cell and s seeds estimates the "
    "hyperparameters' mean |SHAP| as Normal(mu + gamma * sd(n, s), (C + E/s)/n): C the configuration "
    "component, E the seed component, gamma the floor that noise gives every importance (in units of its SD), "
    "mu the importances of an unlimited study, whose ranking is the truth. Fitted to the subsamples' covariance "
    "(C (1/n - 1/N) + E (1/(ns) - 1/(NS)), finite-population) and mean offset (gamma (sd(n, s) - sd(N, S))). "
    "Assumes importances linear in configuration means and Gaussian, C, E and gamma independent of size, the same "
    "space and contexts. informative: probit Phi(b0 + b1 log n + b2 log s) of the subsamples' verdicts, weakly "
    "informative priors. Intervals: 95%, bootstrap over the subsamples with the dataset redrawn (tau, top1), "
    "Laplace (informative). Beyond the dataset's N configurations or S seeds: extrapolated."
)


@dataclass
class Point:
    """One size of one curve."""

    configs: int
    seeds: int
    trials: int
    """Configurations x seeds x cells."""
    estimate: float | None
    low: float | None
    high: float | None
    """The estimate's 95% interval."""
    extrapolated: bool
    """Beyond the dataset's configurations per cell or seeds."""
    measured: float | None = None
    """At a subsampled size: the subsamples' figure (tau, top-1 against the full dataset's own
    ranking; the share that were informative)."""
    measured_low: float | None = None
    measured_high: float | None = None
    fitted: float | None = None
    """At a subsampled size (tau, top1): the model's value of the measured figure."""
    subsamples: int = 0


@dataclass
class ScopeSizing:
    """One scope's curves and its own cheapest size."""

    scope: str
    scope_type: str
    hyperparameters: list[str]
    importance: list[float]
    """The full dataset's mean |SHAP| per hyperparameter."""
    floor: list[float]
    """Their permutation nulls' mean: what the surrogate gives a hyperparameter without effect."""
    truth: list[float]
    """The model's ``mu``: an unlimited study's importances, whose ranking is the truth."""
    floor_power: float
    """The model's ``p``: the floor falls as the noise SD to this power."""
    configuration_sd: list[float]
    """sqrt of the diagonal of C: one configuration's spread of each importance."""
    seed_sd: list[float]
    """sqrt of the diagonal of E: one seed's."""
    informative: bool | None
    """The full dataset's own verdict (None: not tested)."""
    misfit: dict[str, float]
    """Per metric (tau, top1): the mean |fitted - measured| over the subsampled sizes (the model's check)."""
    curves: dict[str, list[Point]]
    """``tau``, ``top1``, ``informative``."""
    cheapest: dict[str, int] | None
    """This scope's own cheapest size reaching the targets (configs, seeds, trials), or None."""


@dataclass
class Recommendation:
    reached: bool
    configs: int | None
    seeds: int | None
    trials: int | None
    """Configurations x seeds x cells."""
    cells: int
    """Algorithm x task x direction cells of the dataset (the trials' third factor)."""
    extrapolated: bool
    decided_by: list[str]
    """The target scopes that need that size (or, not reached, that reach no size)."""
    estimates: dict[str, dict[str, list[float | None]]]
    """Per target scope and metric: [estimate, low, high] at the recommended size."""
    why: str


@dataclass
class SizeRecord:
    """The answer of ``shaprl size`` (written as ``size.json``)."""

    dataset: str
    target: str
    data: dict[str, Any]
    """configs (N per cell), seeds (S), cells, algorithms, contexts (``task/direction``), train_steps, rows:
    what a cost model needs to price a study of the recommended size."""
    targets: dict[str, Any]
    options: dict[str, Any]
    recommendation: Recommendation
    scopes: list[ScopeSizing]
    model: str = MODEL
    timing: dict[str, float] = field(default_factory=dict)


@dataclass
class ScopeMeasurements:
    """What the fits of one scope measured."""

    name: str
    scope_type: str
    hyperparameters: list[str]
    reference: np.ndarray
    """(k,) the full dataset's mean |SHAP| per hyperparameter."""
    floor: np.ndarray
    """(k,) their permutation nulls' mean (the analysis's null refits) on the full dataset."""
    floor_se: np.ndarray
    """(k,) its standard error."""
    samples: dict[Size, np.ndarray]
    """Per subsampled size, (replicates, k) importances."""
    verdicts: list[tuple[Size, bool]]
    """Informative or not, per tested subsample, and the full dataset's (at its own size)."""


@dataclass
class Measurements:
    """Everything the fits of a sizing measured (:func:`measure`); :func:`size_from` models it."""

    dataset: str
    target: str
    configs: int
    """N: configurations per cell."""
    seeds: int
    """S: seeds per configuration."""
    cells: int
    contexts: list[str]
    """``task/direction`` of every context."""
    train_steps: list[int]
    algorithms: list[str]
    rows: int
    grid: list[int]
    """The configurations per cell subsampled."""
    scopes: list[ScopeMeasurements]
    timing: dict[str, float] = field(default_factory=dict)


def _number(value: float) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def _jeffreys(k: int, n: int) -> tuple[float, float]:
    from scipy import stats

    return float(stats.beta.ppf(0.025, k + 0.5, n - k + 0.5)), float(stats.beta.ppf(0.975, k + 0.5, n - k + 0.5))


def size_from(m: Measurements, options: SizingOptions) -> SizeRecord:
    """The models, curves and answer from what :func:`measure` measured."""
    t0 = time.perf_counter()
    N, S = m.configs, m.seeds
    seed = options.analysis.seed
    targeted = [s.name for s in m.scopes if s.name in options.targets.scopes or s.scope_type in options.targets.scopes]
    if not targeted:
        raise ShaprlError(f"no fitted scope is of the target scopes {', '.join(options.targets.scopes)}")
    max_seeds = options.max_seeds or 2 * S
    largest = max(N, math.ceil(options.extrapolate * N))
    extra = [round(N * 2 ** (j / 2)) for j in range(1, 40) if round(N * 2 ** (j / 2)) <= largest]
    display_n = sorted(set(m.grid) | set(extra) | {largest})
    display = [(n, s) for n in display_n for s in range(1, max_seeds + 1)]
    dense_n = sorted({int(n) for n in np.round(np.geomspace(min(m.grid), largest, 60))} | set(display_n))
    dense = [(n, s) for n in dense_n for s in range(1, max_seeds + 1)]
    results: list[ScopeSizing] = []
    passes: dict[str, np.ndarray] = {}
    models: dict[str, Fitted] = {}
    for sm in m.scopes:
        fitted = fit_scope(sm, m, options)
        tau, top = sizing_model.study_agreement(fitted.model, dense, fitted.normals)
        ok = (tau >= options.targets.tau) & (top >= options.targets.top1)
        if options.targets.informative is not None:
            p = fitted.probit.predict(dense, seed=seed)[:, 0] if fitted.probit else np.zeros(len(dense))
            ok &= p >= options.targets.informative
        passes[sm.name], models[sm.name] = ok, fitted
        results.append(_scope_sizing(sm, fitted, display, (N, S), m.cells, _cheapest(dense, ok, m.cells), seed))
    recommendation = _recommend(dense, passes, targeted, models, (N, S), m.cells, seed)
    timing = {**m.timing, "models": time.perf_counter() - t0}
    timing["total"] = timing["measure"] + timing["models"]
    return SizeRecord(
        dataset=m.dataset,
        target=m.target,
        data={
            "configs": N,
            "seeds": S,
            "cells": m.cells,
            "contexts": m.contexts,
            "train_steps": m.train_steps,
            "algorithms": m.algorithms,
            "rows": m.rows,
        },
        targets=asdict(options.targets),
        options={
            "seed": seed,
            "replicates": options.replicates,
            "informative_replicates": options.informative_replicates,
            "null_permutations": options.null_permutations,
            "configs": m.grid,
            "extrapolate": options.extrapolate,
            "max_seeds": max_seeds,
            "draws": options.draws,
            "studies": options.studies,
            "folds": options.analysis.folds,
            "repeats": options.analysis.repeats,
            "permutations": options.analysis.permutations,
            "alpha": options.analysis.alpha,
            "threads": options.analysis.surrogate.threads,
        },
        recommendation=recommendation,
        scopes=results,
        timing={k: round(v, 3) for k, v in timing.items()},
    )


@dataclass(frozen=True)
class Fitted:
    """A scope's models: the importance model, its bootstrap draws, the probit, and the Monte Carlo normals."""

    model: sizing_model.ImportanceModel
    draws: list[sizing_model.Draw]
    probit: sizing_model.Probit | None
    normals: np.ndarray


def fit_scope(sm: ScopeMeasurements, m: Measurements, options: SizingOptions) -> Fitted:
    """The models of one measured scope."""
    seed = options.analysis.seed
    N, S = m.configs, m.seeds
    model = sizing_model.fit(sm.reference, sm.floor, sm.samples, N, S)
    draws = sizing_model.bootstrap(sm.reference, sm.floor, sm.floor_se, sm.samples, N, S, options.draws, seed)
    normals = sizing_model.normals(seeded_rng(seed, "size-studies", sm.name), options.studies, len(sm.reference))
    probit = sizing_model.fit_probit(*zip(*sm.verdicts, strict=True)) if sm.verdicts else None
    return Fitted(model, draws, probit, normals)


def _cheapest(sizes: Sequence[Size], ok: np.ndarray, cells: int) -> dict[str, int] | None:
    """The size with the fewest trials where ``ok`` (fewer seeds first among equals), or None."""
    picks = [(n * s, s, n) for (n, s), good in zip(sizes, ok, strict=True) if good]
    if not picks:
        return None
    trials, s, n = min(picks)
    return {"configs": int(n), "seeds": int(s), "trials": int(trials * cells)}


def _interval(values: np.ndarray) -> tuple[float, float]:
    low, high = np.percentile(values, [2.5, 97.5])
    return float(low), float(high)


def _scope_sizing(
    sm: ScopeMeasurements,
    fitted: Fitted,
    display: list[Size],
    dataset: Size,
    cells: int,
    cheapest: dict[str, int] | None,
    seed: int,
) -> ScopeSizing:
    N, S = dataset
    model, normals = fitted.model, fitted.normals
    tau, top = sizing_model.study_agreement(model, display, normals)
    per_draw = [sizing_model.study_agreement(w.model, display, normals) for w in fitted.draws]
    tau_draws = np.array([p[0] for p in per_draw])
    top_draws = np.array([p[1] for p in per_draw])
    sizes_measured = sorted(sm.samples)
    fitted_tau, fitted_top = sizing_model.subsample_agreement(model, model.reference, sizes_measured, normals)
    measured: dict[str, dict[Size, tuple[float, float, float, int]]] = {"tau": {}, "top1": {}}
    for i, g in enumerate(sizes_measured):
        x = sm.samples[g]
        for metric, values, fit in (
            ("tau", sizing_model.kendall(x, model.reference), fitted_tau[i]),
            ("top1", sizing_model.top_match(x, model.reference).astype(float), fitted_top[i]),
        ):
            se = float(values.std(ddof=1) / np.sqrt(len(values)))
            measured[metric][g] = (float(values.mean()), se, float(fit), len(values))
    counts: dict[Size, list[bool]] = {}
    for g, verdict in sm.verdicts:
        counts.setdefault(g, []).append(verdict)
    informative = fitted.probit.predict(display, seed=seed) if fitted.probit else None
    curves: dict[str, list[Point]] = {metric: [] for metric in METRICS}
    for i, (n, s) in enumerate(display):
        where = {"configs": n, "seeds": s, "trials": n * s * cells}
        beyond = n > N or s > S
        for metric, point, spread in (("tau", tau[i], tau_draws[:, i]), ("top1", top[i], top_draws[:, i])):
            low, high = _interval(spread)
            p = Point(estimate=_number(point), low=low, high=high, extrapolated=beyond, **where)
            if (n, s) in measured[metric]:
                mean, se, fit, k = measured[metric][(n, s)]
                p.measured, p.measured_low, p.measured_high = mean, mean - 1.96 * se, mean + 1.96 * se
                p.fitted, p.subsamples = fit, k
            curves[metric].append(p)
        if informative is not None:
            est, low, high = informative[i]
            p = Point(estimate=float(est), low=float(low), high=float(high), extrapolated=beyond, **where)
            if (n, s) in counts:
                k, total = sum(counts[(n, s)]), len(counts[(n, s)])
                p.measured, (p.measured_low, p.measured_high) = k / total, _jeffreys(k, total)
                p.subsamples = total
            curves["informative"].append(p)
    full = counts.get(dataset)
    return ScopeSizing(
        scope=sm.name,
        scope_type=sm.scope_type,
        hyperparameters=sm.hyperparameters,
        importance=model.reference.tolist(),
        floor=model.floor.tolist(),
        truth=model.mu.tolist(),
        floor_power=model.power,
        configuration_sd=np.sqrt(np.clip(np.diag(model.C), 0, None)).tolist(),
        seed_sd=np.sqrt(np.clip(np.diag(model.E), 0, None)).tolist(),
        informative=None if not full else full[-1],
        misfit={metric: float(np.mean([abs(v[2] - v[0]) for v in measured[metric].values()])) for metric in measured},
        curves=curves,
        cheapest=cheapest,
    )


def _recommend(
    sizes: list[Size],
    passes: dict[str, np.ndarray],
    targeted: list[str],
    models: dict[str, Fitted],
    dataset: Size,
    cells: int,
    seed: int,
) -> Recommendation:
    N, S = dataset
    joint = np.logical_and.reduce([passes[name] for name in targeted])
    best = _cheapest(sizes, joint, cells)
    own = {name: _cheapest(sizes, passes[name], cells) for name in targeted}
    if best is None:
        blocking = [name for name in targeted if own[name] is None] or targeted
        largest = max(n for n, _ in sizes)
        most = max(s for _, s in sizes)
        return Recommendation(
            reached=False,
            configs=None,
            seeds=None,
            trials=None,
            cells=cells,
            extrapolated=False,
            decided_by=blocking,
            estimates={},
            why=f"no size up to {largest} configurations per cell and {most} seeds reaches the targets in "
            f"{', '.join(blocking)}",
        )
    needs = {name: v["trials"] for name, v in own.items() if v is not None}
    decided = [name for name, trials in needs.items() if trials == max(needs.values())]
    size = (best["configs"], best["seeds"])
    estimates: dict[str, dict[str, list[float | None]]] = {}
    for name in targeted:
        fitted = models[name]
        probit = fitted.probit
        tau, top = sizing_model.study_agreement(fitted.model, [size], fitted.normals)
        spread = [sizing_model.study_agreement(w.model, [size], fitted.normals) for w in fitted.draws]
        estimates[name] = {
            "tau": [float(tau[0]), *_interval(np.array([p[0][0] for p in spread]))],
            "top1": [float(top[0]), *_interval(np.array([p[1][0] for p in spread]))],
        }
        if probit is not None:
            estimates[name]["informative"] = [float(v) for v in probit.predict([size], seed=seed)[0]]
    return Recommendation(
        reached=True,
        configs=size[0],
        seeds=size[1],
        trials=best["trials"],
        cells=cells,
        extrapolated=size[0] > N or size[1] > S,
        decided_by=decided,
        estimates=estimates,
        why=f"the cheapest size at which {', '.join(targeted)} reach the targets; {', '.join(decided)} need it",
    )


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def record_dict(record: SizeRecord) -> dict[str, Any]:
    """The record as plain JSON values (NaN as None)."""
    return _plain(asdict(record))


def write_record(record: SizeRecord, path: str | os.PathLike) -> Path:
    """Write ``record`` as JSON to ``path`` (a file, or a folder that gets :data:`SIZE_FILE`)."""
    path = Path(path)
    if path.is_dir():
        path = path / SIZE_FILE
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record_dict(record), indent=1, allow_nan=False) + "\n")
    return path


def _triple(values: list[float | None] | None) -> str:
    if not values or values[0] is None:
        return "-"
    estimate, low, high = values
    return f"{estimate:.2f} [{low:.2f}, {high:.2f}]"


def describe(record: SizeRecord) -> str:
    """The record in a few lines: the data, the targets, the cheapest size and each scope's own."""
    d, t, r = record.data, record.targets, record.recommendation
    goal = f"tau >= {t['tau']:g}, top-1 >= {t['top1']:g}"
    if t["informative"] is not None:
        goal += f", P(informative) >= {t['informative']:g}"
    lines = [
        f"{record.dataset}: {d['rows']:,} rows, {d['cells']} algorithm x task x direction cells of "
        f"{d['configs']} configurations x {d['seeds']} seeds",
        f"targets ({record.target}): {goal} in {', '.join(t['scopes'])}",
    ]
    if r.reached:
        lines.append(
            f"cheapest: {r.configs} configurations x {r.seeds} seed(s) per cell = {r.trials:,} trials"
            + (" (extrapolated past the dataset)" if r.extrapolated else "")
            + f"; decided by {', '.join(r.decided_by)}"
        )
        lines.append(f"  {'scope':<24} {'tau [95%]':<20} {'top-1 [95%]':<20} {'P(informative) [95%]'}")
        for scope, e in r.estimates.items():
            lines.append(
                f"  {scope:<24} {_triple(e['tau']):<20} {_triple(e['top1']):<20} {_triple(e.get('informative'))}"
            )
    else:
        lines.append(f"not reached: {r.why}")
    own = [
        f"{s.scope} {s.cheapest['configs']}x{s.cheapest['seeds']}" if s.cheapest else f"{s.scope} none"
        for s in record.scopes
    ]
    lines.append(f"each scope's own cheapest (configurations x seeds): {', '.join(own)}")
    return "\n".join(lines)
