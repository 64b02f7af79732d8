"""Selection: the best and the worst configuration according to a surrogate, over the whole space.

The surrogate is optimised by random search over the Table 1 space (:func:`draw`, seeded), not
only over the sampled configurations: a configuration's predicted value is the surrogate's mean
prediction over the task x direction contexts of the data, so the answer is a configuration to use
everywhere (the paper's Pattern 4). Each selection is checked against the data through the measured
configurations nearest to it in every context (the paper's Table 2), nearest in Table 1 coordinates
scaled to [0, 1] (log scale where Table 1 samples log-uniformly, list position for list-valued
hyperparameters, :meth:`~shaprl_ray.vocab.Range.unit`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd
from catboost import CatBoostRegressor

from shaprl_ray.analysis.explanation import ShapResult, group_absent, shap_values
from shaprl_ray.analysis.summary import ClosestMeasured, Selection
from shaprl_ray.analysis.surrogate import FeatureSet, design_matrix
from shaprl_ray.common import to_python
from shaprl_ray.vocab import CONTEXT, GOALS, POOL_KEYS, TABLE1, Range, python_config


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


def contexts(frame: pd.DataFrame) -> pd.DataFrame:
    """The distinct (task, direction) pairs of ``frame``, sorted; with each pooled setup key
    (testbed, budget, twin version) the rows differ in, so a prediction averages over those too."""
    columns = [*CONTEXT, *(k for k in POOL_KEYS if k in frame and frame[k].nunique() > 1)]
    return frame[columns].drop_duplicates().sort_values(columns).reset_index(drop=True)


def candidates(algorithm: str, n: int, seed: int) -> pd.DataFrame:
    """``n`` configurations of ``algorithm`` drawn from the whole Table 1 space."""
    return draw(TABLE1[algorithm], n, np.random.default_rng(seed))


def _expand(configs: pd.DataFrame, algorithm: str, ctx: pd.DataFrame) -> pd.DataFrame:
    # Every configuration in every context, context fastest: row i*len(ctx)+k.
    rep = configs.loc[configs.index.repeat(len(ctx))].reset_index(drop=True)
    tiled = pd.concat([ctx] * len(configs), ignore_index=True)
    return pd.concat([rep, tiled], axis=1).assign(algorithm=algorithm)


def _frame_for(rows: pd.DataFrame, features: FeatureSet) -> pd.DataFrame:
    for h in features.numeric:
        if h not in rows:
            rows[h] = np.nan
    return design_matrix(rows, features)


def predict_configs(
    model: CatBoostRegressor, features: FeatureSet, configs: pd.DataFrame, algorithm: str, ctx: pd.DataFrame
) -> np.ndarray:
    """Mean prediction over the contexts ``ctx`` of every configuration in ``configs``."""
    X = _frame_for(_expand(configs, algorithm, ctx), features)
    return np.asarray(model.predict(X)).reshape(len(configs), len(ctx)).mean(axis=1)


def closest_measured(
    frame: pd.DataFrame, y: pd.Series, algorithm: str, config: Mapping[str, Any]
) -> list[ClosestMeasured]:
    """Per context, the measured configuration of ``algorithm`` nearest to ``config``.

    :param frame: the measured rows.
    :param y: the target per row of ``frame``; each configuration is summarised by its seed mean.
    """
    space = TABLE1[algorithm]
    rows = frame[frame["algorithm"] == algorithm].assign(_y=y[frame["algorithm"] == algorithm])
    if rows.empty:
        return []
    per_config = rows.groupby("config_id", sort=True).agg(
        {**{c: "first" for c in CONTEXT}, **{h: "first" for h in space}, "_y": "mean", "seed": "count"}
    )
    target = np.array([space[h].unit(config[h]) for h in space])
    coords = np.column_stack([[space[h].unit(v) for v in per_config[h]] for h in space])
    per_config["_distance"] = np.sqrt(((coords - target) ** 2).sum(axis=1))
    out = []
    for (task, direction), g in per_config.groupby(list(CONTEXT), sort=True):
        best = g.sort_values(["_distance"], kind="stable").iloc[0]
        out.append(
            ClosestMeasured(
                task=task,
                direction=direction,
                config_id=best.name,
                config={h: to_python(best[h]) for h in space},
                distance=float(best["_distance"]),
                measured=float(best["_y"]),
                n_seeds=int(best["seed"]),
            )
        )
    return out


def explain_config(
    model: CatBoostRegressor, features: FeatureSet, config: dict[str, Any], algorithm: str, ctx: pd.DataFrame
) -> tuple[float, dict[str, float | None]]:
    """(base value, mean SHAP per feature over the contexts) of one configuration.

    SHAP values are linear in the model output, so the mean over contexts explains the mean prediction.
    """
    X = _frame_for(_expand(pd.DataFrame([config]), algorithm, ctx), features)
    result: ShapResult = shap_values(model, X, features)
    names, values = group_absent(result)
    return result.expected_value, {
        n: float(v) for n, v in zip(names, values.mean(axis=0), strict=False) if n in _shown(names, config, features)
    }


def _shown(names: list[str], config: Mapping[str, Any], features: FeatureSet) -> set[str]:
    # Absent hyperparameters carry zero after grouping; leave them out of the breakdown.
    return {n for n in names if n not in features.numeric or n in config}


def select(
    model: CatBoostRegressor,
    features: FeatureSet,
    frame: pd.DataFrame,
    y: pd.Series,
    scope: str,
    algorithms: list[str],
    lower_is_better: bool,
    n_candidates: int = 4000,
    seed: int = 0,
) -> list[Selection]:
    """The best and the worst configuration of ``model`` among ``algorithms``.

    :param frame: the rows the model was fitted on (their contexts and measured configurations).
    :param y: the target per row of ``frame``.
    :param scope: name of the model's scope, recorded in the selections.
    :param lower_is_better: whether the best configuration minimises the target.
    :param n_candidates: random-search candidates per algorithm.
    """
    ctx = contexts(frame)
    pool_ = []
    for i, algorithm in enumerate(algorithms):
        configs = candidates(algorithm, n_candidates, seed + i)
        pool_.append((algorithm, configs, predict_configs(model, features, configs, algorithm, ctx)))
    out = []
    for goal in GOALS:
        pick_min = (goal == "best") == lower_is_better
        algorithm, configs, pred = min(pool_, key=lambda t: t[2].min() if pick_min else -t[2].max())
        k = int(np.argmin(pred) if pick_min else np.argmax(pred))
        config = python_config(configs.iloc[k].to_dict())
        base, shap_ = explain_config(model, features, config, algorithm, ctx)
        X = _frame_for(_expand(pd.DataFrame([config]), algorithm, ctx), features)
        by_ctx = pd.Series(np.asarray(model.predict(X))).groupby([ctx["task"], ctx["direction"]], sort=True).mean()
        out.append(
            Selection(
                scope=scope,
                goal=goal,
                algorithm=algorithm,
                config=config,
                predicted=float(pred[k]),
                by_context={f"{t}/{d}": float(p) for (t, d), p in by_ctx.items()},
                expected_value=base,
                shap=shap_,
                closest=closest_measured(frame, y, algorithm, config),
            )
        )
    return out
