"""Selection: the best and the worst configuration, without extrapolating and without false precision.

Candidates are drawn from each algorithm's **effective space** (:func:`effective_spaces`: Table 1
as the study's ``[space.*]`` tables narrowed it, or the measured ranges of a dataset that has no
study file) and kept only inside a **trust region** (:func:`trust_region`): no farther from a
measured configuration, in Table 1's unit coordinates (:meth:`~shaprl_ray.vocab.Range.unit`),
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
from collections.abc import Mapping, Sequence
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
from shaprl_ray.store.results import ResultStore
from shaprl_ray.vocab import CONTEXT, GOALS, POOL_KEYS, TABLE1, Range, python_config

#: Near-optimal regions narrower than this share of the effective range (unit coordinates) count as constraining.
CONSTRAINED_WIDTH = 0.5
MIN_REGION = 10
#: The goal of the first screen's recommendation: the best of the candidates that learn in the source engine.
ROBUST = "robust"
#: The source-return percentile (among the measured configurations, per context) a robust candidate must reach.
SOURCE_FLOOR = 0.5


def effective_spaces(dataset: Any, frame: pd.DataFrame) -> tuple[dict[str, dict[str, Range]], str]:
    """Each algorithm's space the data was sampled from, and where it was read.

    ``study.toml`` (a study folder): Table 1 narrowed by its ``[space.<ALGO>]`` tables. Otherwise
    (an imported dataset, a file of rows): Table 1 narrowed to the measured values (their range,
    or the list values measured).
    """
    algorithms = [a for a in TABLE1 if a in set(frame["algorithm"])]
    text = None
    try:
        text = ResultStore(dataset).read_study_file()
    except (OSError, ValueError):
        text = None
    if text is not None:
        narrowed = tomllib.loads(text).get("space", {})
        return {
            a: {
                h: r.narrow(narrowed[a][h], f"space.{a}.{h}") if h in narrowed.get(a, {}) else r
                for h, r in TABLE1[a].items()
            }
            for a in algorithms
        }, "study.toml"
    spaces: dict[str, dict[str, Range]] = {}
    for a in algorithms:
        rows = frame[frame["algorithm"] == a]
        spaces[a] = {}
        for h, r in TABLE1[a].items():
            values = pd.to_numeric(rows[h], errors="coerce").dropna()
            if values.empty:
                raise DatasetError(f"no {a} row holds a value of {h}")
            if r.kind == "choice":
                spaces[a][h] = Range.choice(sorted({int(v) for v in values}))
            elif values.min() == values.max():
                spaces[a][h] = Range.choice([float(values.min())])
            else:
                spaces[a][h] = Range(r.kind, float(values.min()), float(values.max()))
    return spaces, "observed"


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


def unit_coordinates(configs: pd.DataFrame, algorithm: str) -> np.ndarray:
    """(configs, hyperparameters) coordinates in [0, 1] of Table 1 (:meth:`Range.unit`), vectorised."""
    out = []
    for h, r in TABLE1[algorithm].items():
        v = pd.to_numeric(configs[h]).to_numpy(dtype=float)
        if r.kind == "choice":
            nearest = np.abs(v[:, None] - np.asarray(r.values)[None, :]).argmin(axis=1)
            out.append(nearest / max(len(r.values) - 1, 1))
        elif r.log:
            out.append((np.log(v) - math.log(r.low)) / (math.log(r.high) - math.log(r.low)))
        else:
            out.append((v - r.low) / (r.high - r.low))
    return np.column_stack(out)


def measured_configs(frame: pd.DataFrame, y: np.ndarray, algorithm: str) -> pd.DataFrame:
    """One row per measured configuration of ``algorithm``: its context, hyperparameters, seed
    means of the target, of ``j_source`` and of ``j_target``, and its seed count."""
    rows = frame[frame["algorithm"] == algorithm].assign(_y=y[(frame["algorithm"] == algorithm).to_numpy()])
    agg = {**{c: "first" for c in CONTEXT}, **{h: "first" for h in TABLE1[algorithm]}}
    agg.update({"_y": "mean", "j_source": "mean", "j_target": "mean", "seed": "count"})
    return rows.groupby("config_id", sort=True).agg(agg)


def trust_region(candidates: pd.DataFrame, measured: pd.DataFrame, algorithm: str) -> tuple[np.ndarray, float]:
    """Which candidates lie within the trust region of the measured configurations, and its radius.

    :return: (mask over candidates, radius): the radius is the median distance from a measured
        configuration to its nearest measured neighbour (unit coordinates, all contexts together).
    """
    points = np.unique(unit_coordinates(measured, algorithm), axis=0)
    if len(points) < 2:
        return np.ones(len(candidates), bool), float("inf")
    tree = cKDTree(points)
    radius = float(np.median(tree.query(points, k=2)[0][:, 1]))
    distance = tree.query(unit_coordinates(candidates, algorithm), k=1)[0]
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
    candidates: pd.DataFrame, order: np.ndarray, space: Mapping[str, Range], share: float, algorithm: str
) -> list[RegionRange]:
    """Per hyperparameter, the range of the top-ranked ``share`` of ``candidates`` (at least
    :data:`MIN_REGION`) and whether it constrains it (narrower than :data:`CONSTRAINED_WIDTH` of
    the effective range in unit coordinates, or fewer of a list's values)."""
    k = min(len(order), max(MIN_REGION, math.ceil(share * len(order))))
    top = candidates.iloc[order[:k]]
    unit = unit_coordinates(top, algorithm)
    bounds = pd.DataFrame({h: [space[h].low, space[h].high] for h in TABLE1[algorithm]})
    full = unit_coordinates(bounds, algorithm)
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


def closest_measured(measured: pd.DataFrame, algorithm: str, config: Mapping[str, Any]) -> list[ClosestMeasured]:
    """Per context, the measured configuration nearest to ``config`` (unit coordinates)."""
    if measured.empty:
        return []
    target = unit_coordinates(pd.DataFrame([config]), algorithm)[0]
    distance = np.sqrt(((unit_coordinates(measured, algorithm) - target) ** 2).sum(axis=1))
    per_config = measured.assign(_distance=distance)
    out = []
    for (task, direction), g in per_config.groupby(list(CONTEXT), sort=True):
        best = g.sort_values(["_distance"], kind="stable").iloc[0]
        out.append(
            ClosestMeasured(
                task=task,
                direction=direction,
                config_id=best.name,
                config={h: to_python(best[h]) for h in TABLE1[algorithm]},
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
        measured = measured_configs(frame, y, algorithm)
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
            region=region(configs, order[: int(np.isfinite(score).sum())], spaces[algorithm], region_share, algorithm),
            j_source=float(j["j_source"].mean()) if "j_source" in j else None,
            j_target=float(j["j_target"].mean()) if "j_target" in j else None,
            j_source_by_context=by_context(ctx, j["j_source"]) if "j_source" in j else {},
            j_target_by_context=by_context(ctx, j["j_target"]) if "j_target" in j else {},
            j_source_percentile=_percentile(frame, ctx, j.get("j_source")),
            source_floor=floor,
            closest=closest_measured(measured, algorithm, config),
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
