"""Selection: the best and the worst configuration, without extrapolating and without false precision.

Candidates are drawn from each algorithm's **effective space** (:func:`effective_spaces`: Table 1
as the study's ``[space.*]`` tables narrowed it, the space a study declared for an algorithm
beyond Table 1, or the measured ranges of a dataset that has no study file) and kept only inside a
**trust region** (:func:`trust_region`): no farther from a measured configuration, in Table 1's
unit coordinates (:meth:`~shaprl_ray.vocab.Range.unit`; a declared algorithm's: its own space's),
than measured configurations typically are from each other (the median nearest-neighbour
distance). Trees extrapolate flat, so a candidate far from every measurement is the last leaf's
value, not a prediction.

A candidate's value is the fold models' ensemble (the R x K cross-validation models): each
predicts the mean over the task x direction contexts of the data, and the candidates are ranked
**pessimistically**, by the ensemble mean plus ``pessimism`` times its SD on the unfavourable side.
The selection reports the **near-optimal region** (:func:`region`: the ranges of the top-ranked
candidates and which hyperparameters they constrain at all), the fold models' predictions, the
predicted source and target returns (a low gap of a policy that learned nothing shows as a low
``J_source``) and, per context, the measured configuration nearest to it (the paper's Table 2).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
from catboost import CatBoostRegressor
from scipy.spatial import cKDTree

from shaprl_ray.analysis.explanation import shap_values
from shaprl_ray.analysis.summary import ClosestMeasured, RegionRange, Selection, SpaceRange
from shaprl_ray.analysis.surrogate import FeatureSet, design_matrix, pool
from shaprl_ray.common import to_python
from shaprl_ray.errors import DatasetError
from shaprl_ray.store.results import ResultStore, dataset_paths
from shaprl_ray.vocab import (
    CONTEXT,
    GOALS,
    HYPERPARAMETERS,
    INTEGER_HYPERPARAMETERS,
    POOL_KEYS,
    TABLE1,
    Range,
    ordered_algorithms,
    python_config,
)

#: The kind of range Table 1 samples each hyperparameter with (the same for every algorithm that has it).
TABLE1_KINDS = {h: r.kind for ranges in TABLE1.values() for h, r in ranges.items()}

#: Near-optimal regions narrower than this share of the effective range (unit coordinates) count as constraining.
CONSTRAINED_WIDTH = 0.5
MIN_REGION = 10
#: The goal of the first screen's recommendation: the best of the candidates that learn in the source engine.
ROBUST = "robust"
#: The source-return percentile (among the measured configurations, per context) a robust candidate must reach.
SOURCE_FLOOR = 0.5


def effective_spaces(dataset: Any, frame: pd.DataFrame) -> tuple[dict[str, dict[str, Range]], str]:
    """Each algorithm's space the data was sampled from, and where it was read.

    ``study.toml`` (a study folder, or several, each with its own): Table 1 narrowed by its
    ``[space.<ALGO>]`` tables, and for an
    algorithm beyond the paper's four the space its table declares. Otherwise (an imported
    dataset, a file of rows, an algorithm the study file does not name): the measured values
    (their range, or the list values measured), of Table 1's hyperparameters for the paper's four
    and of the columns its rows hold values in for any other.
    """
    algorithms = ordered_algorithms(frame["algorithm"])
    texts = [_study_text(d) for d in dataset_paths(dataset)]
    studied = all(t is not None for t in texts)
    declared: dict[str, Any] = {}
    for text in texts:  # several datasets: an algorithm's space is the first study file's that has one
        for a, table in (tomllib.loads(text).get("space", {}) if text is not None else {}).items():
            declared.setdefault(a, table)
    spaces: dict[str, dict[str, Range]] = {}
    for a in algorithms:
        table = declared.get(a, {})
        if studied and a in TABLE1:
            spaces[a] = {h: r.narrow(table[h], f"space.{a}.{h}") if h in table else r for h, r in TABLE1[a].items()}
        elif table:
            where = f"space.{a}"
            spaces[a] = {h: Range.declared(v, f"{where}.{h}", h in INTEGER_HYPERPARAMETERS) for h, v in table.items()}
        else:
            spaces[a] = _observed(frame[frame["algorithm"] == a], a)
    return spaces, "study.toml" if studied else "observed"


def _study_text(dataset: Any) -> str | None:
    """The study file of a study folder; None for any other dataset."""
    try:
        return ResultStore(dataset).read_study_file()
    except (OSError, ValueError):
        return None


def _observed(rows: pd.DataFrame, algorithm: str) -> dict[str, Range]:
    """The measured values of ``algorithm``'s rows as a space, each range of the kind Table 1
    samples that hyperparameter with (an algorithm beyond it: the columns its rows hold values in)."""
    names = TABLE1[algorithm] if algorithm in TABLE1 else [h for h in HYPERPARAMETERS if rows[h].notna().any()]
    space = {}
    for h in names:
        values = pd.to_numeric(rows[h], errors="coerce").dropna()
        if values.empty:
            raise DatasetError(f"no {algorithm} row holds a value of {h}")
        kind = TABLE1_KINDS[h]
        if kind == "choice":
            space[h] = Range.choice(sorted({int(v) for v in values}))
        elif values.min() == values.max():
            space[h] = Range.choice([float(values.min())])
        else:
            space[h] = Range(kind, float(values.min()), float(values.max()))
    return space


def reference_ranges(algorithm: str, space: Mapping[str, Range]) -> Mapping[str, Range]:
    """The ranges whose unit coordinates measure distances between configurations: Table 1's for
    the paper's four (a narrowed space keeps the paper's scale), for any other its own space."""
    return TABLE1.get(algorithm, space)


def space_record(spaces: Mapping[str, Mapping[str, Range]]) -> dict[str, dict[str, SpaceRange]]:
    """The effective spaces as ``summary.json`` records them."""
    return {
        a: {h: SpaceRange(kind=r.kind, low=r.low, high=r.high, values=list(r.values)) for h, r in ranges.items()}
        for a, ranges in spaces.items()
    }


def draw(ranges: Mapping[str, Range], n: int, rng: np.random.Generator) -> pd.DataFrame:
    """``n`` configurations from ``ranges``, hyperparameter after hyperparameter.

    The same draws as Ray Tune's samplers make for the plan (a test keeps them equal), without
    importing Tune into the analysis.
    """
    columns = {}
    for name, r in ranges.items():
        if r.kind == "choice":
            columns[name] = np.asarray(r.values)[rng.choice(np.arange(len(r.values)), size=n)]
        elif r.log:
            columns[name] = np.exp(rng.uniform(np.log(r.low), np.log(r.high), size=n))
        else:
            columns[name] = rng.uniform(r.low, r.high, size=n)
    return pd.DataFrame(columns)


def unit_coordinates(configs: pd.DataFrame, ranges: Mapping[str, Range]) -> np.ndarray:
    """(configs, hyperparameters) coordinates in [0, 1] of ``ranges`` (:meth:`Range.unit`, over
    :func:`reference_ranges`), vectorised."""
    out = []
    for h, r in ranges.items():
        v = pd.to_numeric(configs[h]).to_numpy(dtype=float)
        if r.kind == "choice":
            nearest = np.abs(v[:, None] - np.asarray(r.values)[None, :]).argmin(axis=1)
            out.append(nearest / max(len(r.values) - 1, 1))
        elif r.log:
            out.append((np.log(v) - math.log(r.low)) / (math.log(r.high) - math.log(r.low)))
        else:
            out.append((v - r.low) / (r.high - r.low))
    return np.column_stack(out)


def measured_configs(
    frame: pd.DataFrame, y: np.ndarray, algorithm: str, hyperparameters: Iterable[str]
) -> pd.DataFrame:
    """One row per measured configuration of ``algorithm``: its context, ``hyperparameters`` (its
    space's), seed means of the target, of ``j_source`` and of ``j_target``, and its seed count."""
    rows = frame[frame["algorithm"] == algorithm].assign(_y=y[(frame["algorithm"] == algorithm).to_numpy()])
    agg = {**{c: "first" for c in CONTEXT}, **{h: "first" for h in hyperparameters}}
    agg.update({"_y": "mean", "j_source": "mean", "j_target": "mean", "seed": "count"})
    return rows.groupby("config_id", sort=True).agg(agg)


def trust_region(
    candidates: pd.DataFrame, measured: pd.DataFrame, ranges: Mapping[str, Range]
) -> tuple[np.ndarray, float]:
    """Which candidates lie within the trust region of the measured configurations, and its radius.

    :return: (mask over candidates, radius): the radius is the median distance from a measured
        configuration to its nearest measured neighbour (unit coordinates, all contexts together).
    """
    points = np.unique(unit_coordinates(measured, ranges), axis=0)
    if len(points) < 2:
        return np.ones(len(candidates), bool), float("inf")
    tree = cKDTree(points)
    radius = float(np.median(tree.query(points, k=2)[0][:, 1]))
    distance = tree.query(unit_coordinates(candidates, ranges), k=1)[0]
    return distance <= radius, radius


def contexts(frame: pd.DataFrame) -> pd.DataFrame:
    """The distinct (task, direction) pairs of ``frame``, sorted; with each pooled setup key
    (testbed, budget, twin version) the rows differ in, so a prediction averages over those too."""
    columns = [*CONTEXT, *(k for k in POOL_KEYS if k in frame and frame[k].nunique() > 1)]
    return frame[columns].drop_duplicates().sort_values(columns).reset_index(drop=True)


def by_context(ctx: pd.DataFrame, values: np.ndarray) -> dict[str, float | None]:
    """``values`` (one per row of ``ctx``) as ``{"task/direction": mean}``, averaged over pooled setups."""
    means = pd.Series(np.asarray(values, dtype=float)).groupby([ctx["task"], ctx["direction"]], sort=True).mean()
    return {f"{t}/{d}": float(v) for (t, d), v in means.items()}


def expand(configs: pd.DataFrame, algorithm: str, ctx: pd.DataFrame, features: FeatureSet) -> pd.DataFrame:
    """The design matrix of every configuration in every context, context fastest: row i*len(ctx)+k."""
    rep = configs.loc[configs.index.repeat(len(ctx))].reset_index(drop=True)
    tiled = pd.concat([ctx] * len(configs), ignore_index=True)
    rows = pd.concat([rep, tiled], axis=1).assign(algorithm=algorithm)
    for h in features.numeric:
        if h not in rows:
            rows[h] = np.nan
    return design_matrix(rows, features)


def region(
    candidates: pd.DataFrame, order: np.ndarray, space: Mapping[str, Range], share: float, ranges: Mapping[str, Range]
) -> list[RegionRange]:
    """Per hyperparameter, the range of the top-ranked ``share`` of ``candidates`` (at least
    :data:`MIN_REGION`) and whether it constrains it (narrower than :data:`CONSTRAINED_WIDTH` of
    the effective range in unit coordinates, or fewer of a list's values)."""
    k = min(len(order), max(MIN_REGION, math.ceil(share * len(order))))
    top = candidates.iloc[order[:k]]
    unit = unit_coordinates(top, ranges)
    bounds = pd.DataFrame({h: [space[h].low, space[h].high] for h in ranges})
    full = unit_coordinates(bounds, ranges)
    out = []
    for i, (h, r) in enumerate(space.items()):
        values = top[h].to_numpy(dtype=float)
        span = full[1, i] - full[0, i]
        width = float((unit[:, i].max() - unit[:, i].min()) / span) if span > 0 else 0.0
        if r.kind == "choice":
            kept = sorted({to_python(python_config({h: v})[h]) for v in values})
            constrained = len(kept) < len(r.values)
        else:
            kept = []
            constrained = width < CONSTRAINED_WIDTH
        out.append(
            RegionRange(
                hyperparameter=h,
                low=float(values.min()),
                high=float(values.max()),
                values=kept,
                width=width,
                constrained=constrained,
            )
        )
    return out


def closest_measured(
    measured: pd.DataFrame, ranges: Mapping[str, Range], config: Mapping[str, Any]
) -> list[ClosestMeasured]:
    """Per context, the measured configuration nearest to ``config`` (unit coordinates of ``ranges``)."""
    if measured.empty:
        return []
    target = unit_coordinates(pd.DataFrame([config]), ranges)[0]
    distance = np.sqrt(((unit_coordinates(measured, ranges) - target) ** 2).sum(axis=1))
    per_config = measured.assign(_distance=distance)
    out = []
    for (task, direction), g in per_config.groupby(list(CONTEXT), sort=True):
        best = g.sort_values(["_distance"], kind="stable").iloc[0]
        out.append(
            ClosestMeasured(
                task=task,
                direction=direction,
                config_id=best.name,
                config={h: to_python(best[h]) for h in ranges},
                distance=float(best["_distance"]),
                measured=float(best["_y"]),
                j_source=to_python(best["j_source"]),
                j_target=to_python(best["j_target"]),
                n_seeds=int(best["seed"]),
            )
        )
    return out


def _score(mean: np.ndarray, sd: np.ndarray, minimise: bool, pessimism: float) -> np.ndarray:
    """Lower is better: the mean with ``pessimism`` SDs added on the side that hurts the goal."""
    return mean + pessimism * sd if minimise else -(mean - pessimism * sd)


def select(
    *,
    scope: str,
    model: CatBoostRegressor,
    features: FeatureSet,
    X: pd.DataFrame,
    frame: pd.DataFrame,
    y: np.ndarray,
    pool_: Sequence[tuple[str, pd.DataFrame, np.ndarray]],
    ctx: pd.DataFrame,
    spaces: Mapping[str, Mapping[str, Range]],
    radius: Mapping[str, float],
    lower_is_better: bool,
    pessimism: float,
    region_share: float,
    returns: Mapping[str, CatBoostRegressor],
) -> list[Selection]:
    """The best and the worst configuration of a scope (see the module docstring).

    :param model: the full-data surrogate (its SHAP waterfall and prediction are reported).
    :param X: the scope's design matrix; ``frame``, ``y``: its rows and target.
    :param pool_: per algorithm (name, candidates inside the trust region, fold-model predictions
        of shape (fold models, candidates, contexts)).
    :param returns: full-data surrogates of ``j_source`` and ``j_target`` on the same features.
    """
    if not pool_:
        return []
    stats = {a: (preds.mean(axis=2).mean(axis=0), preds.mean(axis=2).std(axis=0, ddof=1)) for a, _, preds in pool_}

    def chosen(goal: str, algorithm: str, k: int, score: np.ndarray, floor: float | None = None) -> Selection:
        configs, preds = next((c, p) for a, c, p in pool_ if a == algorithm)
        mean, sd = stats[algorithm]
        minimise = (goal != "worst") == lower_is_better
        order = np.argsort(score, kind="stable")
        config = python_config(configs.iloc[k].to_dict())
        Xc = expand(pd.DataFrame([config]), algorithm, ctx, features)
        explained = shap_values(model, Xc, features, background=X)
        ranges = reference_ranges(algorithm, spaces[algorithm])
        measured = measured_configs(frame, y, algorithm, ranges)
        j = {name: np.asarray(m.predict(pool(Xc, features))) for name, m in returns.items()}
        return Selection(
            scope=scope,
            goal=goal,
            algorithm=algorithm,
            config=config,
            predicted=float(mean[k]),
            predicted_sd=float(sd[k]),
            pessimistic=float(mean[k] + (pessimism if minimise else -pessimism) * sd[k]),
            fold_predictions=preds[:, k, :].mean(axis=1).tolist(),
            full_model_predicted=float(explained.predictions.mean()),
            by_context=by_context(ctx, preds[:, k, :].mean(axis=0)),
            expected_value=explained.expected_value,
            shap={n: float(v) for n, v in zip(explained.features, explained.values.mean(axis=0), strict=True)},
            candidates=int(np.isfinite(score).sum()),
            trust_radius=radius[algorithm],
            region=region(configs, order[: int(np.isfinite(score).sum())], spaces[algorithm], region_share, ranges),
            j_source=float(j["j_source"].mean()) if "j_source" in j else None,
            j_target=float(j["j_target"].mean()) if "j_target" in j else None,
            j_source_by_context=by_context(ctx, j["j_source"]) if "j_source" in j else {},
            j_target_by_context=by_context(ctx, j["j_target"]) if "j_target" in j else {},
            j_source_percentile=_percentile(frame, ctx, j.get("j_source")),
            source_floor=floor,
            closest=closest_measured(measured, ranges, config),
        )

    def pick(scores: dict[str, np.ndarray]) -> tuple[str, int] | None:
        best = min(
            ((float(sc.min()), a, int(np.argmin(sc))) for a, sc in scores.items() if np.isfinite(sc).any()),
            default=None,
        )
        return None if best is None else (best[1], best[2])

    out = []
    for goal in GOALS:
        minimise = (goal == "best") == lower_is_better
        scores = {a: _score(*stats[a], minimise, pessimism) for a, _, _ in pool_}
        algorithm, k = pick(scores) or (pool_[0][0], 0)
        out.append(chosen(goal, algorithm, k, scores[algorithm]))
    if "j_source" in returns:
        # The best of the candidates that learn in their own engine: at or above the median measured
        # configuration's source return in the contexts, on average (a small gap of a policy that
        # learned nothing transfers because there is nothing to lose).
        robust = {}
        for a, configs, _ in pool_:
            Xa = expand(configs, a, ctx, features)
            source = np.asarray(returns["j_source"].predict(pool(Xa, features))).reshape(len(configs), len(ctx))
            score = _score(*stats[a], lower_is_better, pessimism)
            robust[a] = np.where(source_percentiles(frame, ctx, source) >= SOURCE_FLOOR, score, np.inf)
        if (found := pick(robust)) is not None:
            out.append(chosen(ROBUST, found[0], found[1], robust[found[0]], SOURCE_FLOOR))
    return out


def source_percentiles(frame: pd.DataFrame, ctx: pd.DataFrame, predicted: np.ndarray) -> np.ndarray:
    """Per candidate, the mean over contexts of the share of the measured configurations (seed means)
    whose ``j_source`` lies below its predicted one; ``predicted`` is (candidates, contexts)."""
    shares = []
    for c, (task, direction) in enumerate(ctx[list(CONTEXT)].itertuples(index=False)):
        rows = frame[(frame["task"] == task) & (frame["direction"] == direction)]
        means = np.sort(rows.groupby("config_id")["j_source"].mean().dropna().to_numpy(dtype=float))
        if len(means):
            shares.append(np.searchsorted(means, predicted[:, c], side="left") / len(means))
    return np.mean(shares, axis=0) if shares else np.zeros(len(predicted))


def _percentile(frame: pd.DataFrame, ctx: pd.DataFrame, predicted: np.ndarray | None) -> float | None:
    """Mean over contexts of the share of the scope's measured configurations (seed means) whose
    ``j_source`` lies below the predicted one: near 0, the selection barely learns in its own engine."""
    if predicted is None:
        return None
    shares = []
    for (task, direction), p in zip(ctx[list(CONTEXT)].itertuples(index=False), predicted, strict=True):
        rows = frame[(frame["task"] == task) & (frame["direction"] == direction)]
        means = rows.groupby("config_id")["j_source"].mean().dropna()
        if len(means):
            shares.append(float((means < p).mean()))
    return float(np.mean(shares)) if shares else None
