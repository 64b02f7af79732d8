"""The analysis pipeline: dataset -> surrogates -> validation -> SHAP -> selections -> report.

:func:`run_analysis` fits one surrogate per scope (the pooled data, each algorithm, each task x
direction), scores it by grouped cross-validation, explains it and writes to ``out``:

- ``summary.json``: the numbers (surrogate scores, rankings with bootstrap intervals, interactions,
  selections, what was skipped and why). Wall times live only under its ``timing`` key.
- ``shap/<scope>.parquet``: per row its feature values (``x:<f>``), SHAP values (``shap:<f>``),
  base value, prediction and target; ``shap/interactions_<algorithm>.parquet`` likewise, long form.
- ``sensitivity.parquet`` and ``sensitivity/``: where the rows carry S(theta), its relation to the
  measured gap per task x direction, and a whole analysis of S(theta) as the target (SHAP of
  which configurations make policies fragile to physics change).
- ``report.html`` and ``figures/`` (rendered by :mod:`shaprl_ray.report` from the files above).
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from shaprl_ray.common import DatasetError
from shaprl_ray.dataset import ALGORITHMS, read_results
from shaprl_ray.explanation import (
    bootstrap_importance,
    group_absent,
    interaction_table,
    shap_interactions,
    shap_values,
    subsample,
)
from shaprl_ray.surrogate import (
    SurrogateParams,
    cross_validate,
    design_matrix,
    feature_set,
    fit_catboost,
    seed_variance,
)
from shaprl_ray.targets import get_target, reference_returns, target_values

SCOPE_KINDS = ("pooled", "algorithm", "task_direction")
REQUIRED = ("config_id", "trial_id", "algorithm", "task", "direction", "seed", "learning_rate", "gamma")
# Equal-width bins of the paper's Figure 4 (learning_rate x gamma of DDPG), over Table 1's ranges.
GRID_BINS = 5
LR_RANGE, GAMMA_RANGE = (1e-4, 1e-2), (0.8, 0.999)
SENSITIVITY_DIR = "sensitivity"


@dataclass(frozen=True)
class AnalysisOptions:
    """Knobs of one analysis.

    Attributes:
        target: ``gap``, ``j_target`` or ``transfer_ratio`` (:mod:`shaprl_ray.targets`).
        seed: seed of every random choice (CatBoost, folds, bootstrap, subsample, random search).
        folds: cross-validation folds K.
        n_boot: bootstrap replicates over configurations.
        scopes: which scope kinds get a surrogate (subset of :data:`SCOPE_KINDS`).
        interaction_rows: rows per algorithm whose interaction values are computed (a seeded
            subsample when an algorithm has more; ``None`` = all).
        n_candidates: random-search candidates per algorithm when selecting.
        surrogate: CatBoost settings.
        report: whether to render the HTML report and figures.
    """

    target: str = "gap"
    seed: int = 0
    folds: int = 5
    n_boot: int = 200
    scopes: tuple[str, ...] = SCOPE_KINDS
    interaction_rows: int | None = 1000
    n_candidates: int = 4000
    surrogate: SurrogateParams = SurrogateParams()
    report: bool = True


def scope_file(scope: str) -> str:
    """File stem of a scope's artefacts (``Hopper/mj2pb`` -> ``Hopper-mj2pb``)."""
    return scope.replace("/", "-")


def load(dataset: str | os.PathLike, target: str) -> tuple[pd.DataFrame, pd.Series, list[dict[str, str]]]:
    """The usable rows of ``dataset`` and their target, plus the rows left out and why.

    Usable: kind ``study``, status ``ok`` and a finite target. Raises :class:`DatasetError` when a
    required column is missing or nothing usable is left.
    """
    get_target(target)
    frame = read_results(dataset)
    missing = [c for c in REQUIRED if c not in frame.columns or (len(frame) and frame[c].isna().all())]
    if missing:
        raise DatasetError(f"dataset {dataset} lacks column(s) {missing}")
    skipped = []
    keep = (frame["kind"] == "study") & (frame["status"] == "ok")
    if (~keep).any():
        skipped.append({"what": f"{int((~keep).sum())} row(s)", "why": "not kind=study with status=ok"})
    frame = frame[keep].reset_index(drop=True)
    y = target_values(frame, target) if len(frame) else pd.Series(dtype=float)
    finite = np.isfinite(y.to_numpy(dtype=float))
    if (~finite).any():
        skipped.append({"what": f"{int((~finite).sum())} row(s)", "why": f"target {target} is missing"})
    frame, y = frame[finite].reset_index(drop=True), y[finite].reset_index(drop=True)
    if frame.empty:
        raise DatasetError(f"dataset {dataset} has no usable rows (kind=study, status=ok, with a {target})")
    return frame, y, skipped


def scopes_of(
    frame: pd.DataFrame, kinds: tuple[str, ...]
) -> tuple[list[tuple[str, str, np.ndarray]], list[dict[str, str]]]:
    """(name, kind, row mask) of every scope to fit, and the scopes left out with the reason."""
    scopes, skipped = [], []
    algorithms = [a for a in ALGORITHMS if (frame["algorithm"] == a).any()]
    ctx = frame[["task", "direction"]].drop_duplicates().sort_values(["task", "direction"])
    if "pooled" in kinds:
        if len(algorithms) > 1:
            scopes.append(("pooled", "pooled", np.ones(len(frame), bool)))
        else:
            skipped.append(
                {
                    "what": "scope pooled",
                    "why": f"the data holds one algorithm ({algorithms[0]}); its own scope is the pooled model",
                }
            )
    if "algorithm" in kinds:
        scopes += [(a, "algorithm", (frame["algorithm"] == a).to_numpy()) for a in algorithms]
    if "task_direction" in kinds:
        if len(ctx) > 1:
            scopes += [
                (f"{t}/{d}", "task_direction", ((frame["task"] == t) & (frame["direction"] == d)).to_numpy())
                for t, d in ctx.itertuples(index=False)
            ]
        else:
            skipped.append(
                {
                    "what": "task x direction scopes",
                    "why": "the data holds one task x direction; it is the pooled scope",
                }
            )
    return scopes, skipped


def _shap_frame(
    rows: pd.DataFrame, X: pd.DataFrame, values: np.ndarray, base: float, pred: np.ndarray, y: np.ndarray
) -> pd.DataFrame:
    out = rows[["trial_id", "config_id", "algorithm", "task", "direction"]].reset_index(drop=True).copy()
    for j, f in enumerate(X.columns):
        out[f"x:{f}"] = X[f].to_numpy()
        out[f"shap:{f}"] = values[:, j]
    out["expected_value"] = base
    out["prediction"] = pred
    out["target"] = y
    return out


def lr_gamma_grid(frame: pd.DataFrame, y: pd.Series, bins: int = GRID_BINS) -> dict[str, Any]:
    """Measured target mean (and count) in equal-width learning_rate x gamma bins of Table 1's ranges."""
    lr_edges = np.linspace(*LR_RANGE, bins + 1)
    g_edges = np.linspace(*GAMMA_RANGE, bins + 1)
    i = np.clip(np.digitize(frame["learning_rate"], lr_edges) - 1, 0, bins - 1)
    j = np.clip(np.digitize(frame["gamma"], g_edges) - 1, 0, bins - 1)
    cells = pd.DataFrame({"i": i, "j": j, "y": y.to_numpy()}).groupby(["i", "j"])["y"].agg(["mean", "count"])
    mean = np.full((bins, bins), np.nan)
    count = np.zeros((bins, bins), int)
    for (a, b), row in cells.iterrows():
        mean[a, b], count[a, b] = row["mean"], row["count"]
    return {
        "learning_rate_edges": lr_edges.tolist(),
        "gamma_edges": g_edges.tolist(),
        "mean": [[None if np.isnan(v) else float(v) for v in r] for r in mean],
        "count": count.tolist(),
    }


def _versions(frame: pd.DataFrame) -> dict[str, list[str]]:
    cols = ["sb3_version", "torch_version", "gymnasium_version", "mujoco_version", "pybullet_version"]
    return {c: sorted({str(v) for v in frame[c].dropna()}) for c in cols if c in frame}


def describe_study(frame: pd.DataFrame) -> dict[str, Any]:
    """What was run: studies, provenance, budgets, counts, library versions (from the rows)."""
    return {
        "studies": sorted(frame["study"].dropna().unique().tolist()),
        "provenance": sorted({p.split(":")[0] for p in frame["provenance"].dropna()}),
        "n_rows": int(len(frame)),
        "n_configs": int(frame["config_id"].nunique()),
        "algorithms": [a for a in ALGORITHMS if (frame["algorithm"] == a).any()],
        "tasks": sorted(frame["task"].unique().tolist()),
        "directions": sorted(frame["direction"].unique().tolist()),
        "train_steps": sorted({int(v) for v in frame["train_steps"].dropna()}),
        "eval_episodes": sorted({int(v) for v in frame["eval_episodes"].dropna()}),
        "seeds_per_config": float(frame.groupby("config_id").size().mean()),
        "versions": _versions(frame),
    }


def run_analysis(
    dataset: str | os.PathLike, out: str | os.PathLike, options: AnalysisOptions = AnalysisOptions()
) -> dict[str, Any]:
    """Analyse ``dataset`` and write the artefacts to ``out`` (see the module docstring).

    Returns the summary (the contents of ``summary.json``).
    """
    from shaprl_ray.selection import select  # imports Ray Tune's search space; only needed here

    unknown = sorted(set(options.scopes) - set(SCOPE_KINDS))
    if unknown or not options.scopes:
        raise ValueError(f"unknown scope kind(s) {unknown}; valid: {', '.join(SCOPE_KINDS)}")
    t0 = time.perf_counter()
    timing: dict[str, float] = {}
    target = get_target(options.target)
    params = replace(options.surrogate, seed=options.seed)
    frame, y, skipped = load(dataset, options.target)
    out = Path(out)
    (out / "shap").mkdir(parents=True, exist_ok=True)
    scopes, skipped_scopes = scopes_of(frame, options.scopes)
    skipped += skipped_scopes

    surrogates, rankings, interactions, selections, dependence_src = [], {}, {}, [], {}
    for name, kind, mask in scopes:
        t = time.perf_counter()
        rows, ys = frame[mask].reset_index(drop=True), y[mask].to_numpy(dtype=float)
        groups = rows["config_id"].to_numpy()
        n_cfg = len(np.unique(groups))
        if n_cfg < max(options.folds, 2):
            skipped.append(
                {"what": f"scope {name}", "why": f"{n_cfg} configuration(s), fewer than the {options.folds} folds"}
            )
            continue
        features = feature_set(rows)
        X = design_matrix(rows, features)
        cv = cross_validate(X, ys, groups, features, params, folds=options.folds)
        model = fit_catboost(X, ys, features, params)
        result = shap_values(model, X, features)
        _shap_frame(rows, X, result.values, result.expected_value, result.predictions, ys).to_parquet(
            out / "shap" / f"{scope_file(name)}.parquet", index=False
        )
        names, grouped = group_absent(result)
        ranking = bootstrap_importance(names, grouped, groups, n_boot=options.n_boot, seed=options.seed)
        rankings[name] = ranking.to_dict("records")
        surrogates.append(
            {
                "scope": name,
                "kind": kind,
                "target": options.target,
                **cv.as_dict(),
                **seed_variance(ys, groups),
                "features": features.names,
                "expected_value": result.expected_value,
            }
        )
        if kind == "algorithm":
            idx = subsample(len(X), options.interaction_rows, options.seed)
            inter = shap_interactions(model, X.iloc[idx].reset_index(drop=True), features)
            interactions[name] = {
                "rows": int(len(idx)),
                "of_rows": int(len(X)),
                "pairs": interaction_table(features.names, inter).to_dict("records"),
            }
            _interaction_frame(rows.iloc[idx], features.names, inter).to_parquet(
                out / "shap" / f"interactions_{scope_file(name)}.parquet", index=False
            )
        if kind in ("pooled", "algorithm"):
            algorithms = [a for a in ALGORITHMS if (rows["algorithm"] == a).any()]
            sel = select(
                model,
                features,
                rows,
                pd.Series(ys),
                name,
                algorithms,
                target.lower_is_better,
                n_candidates=options.n_candidates,
                seed=options.seed,
            )
            selections += [s.as_dict() for s in sel]
        timing[f"scope {name}"] = time.perf_counter() - t

    if not surrogates:
        raise DatasetError("no scope has enough configurations to fit and cross-validate a surrogate")
    grids = {
        a: lr_gamma_grid(frame[frame["algorithm"] == a], y[frame["algorithm"] == a])
        for a in ALGORITHMS
        if (frame["algorithm"] == a).any()
    }
    summary: dict[str, Any] = {
        "dataset": str(dataset),
        "study": describe_study(frame),
        "target": {"name": target.name, "label": target.label, "lower_is_better": target.lower_is_better},
        "options": {
            "seed": options.seed,
            "folds": options.folds,
            "n_boot": options.n_boot,
            "scopes": list(options.scopes),
            "interaction_rows": options.interaction_rows,
            "n_candidates": options.n_candidates,
            "surrogate": params.__dict__,
        },
        "surrogates": surrogates,
        "rankings": rankings,
        "interactions": interactions,
        "lr_gamma_grid": grids,
        "selections": selections,
        "skipped": skipped,
    }
    if options.target != "sensitivity" and "sensitivity" in frame and frame["sensitivity"].notna().any():
        t = time.perf_counter()
        summary["sensitivity"] = sensitivity_relation(frame, out)
        sub = replace(
            options,
            target="sensitivity",
            scopes=tuple(k for k in options.scopes if k != "task_direction") or ("pooled",),
        )
        try:
            explained = run_analysis(dataset, out / SENSITIVITY_DIR, sub)
            summary["sensitivity"]["surrogates"] = explained["surrogates"]
            summary["sensitivity"]["rankings"] = explained["rankings"]
        except DatasetError as exc:
            skipped.append({"what": "SHAP analysis of S(theta)", "why": str(exc)})
        timing["sensitivity"] = time.perf_counter() - t
    if options.target == "transfer_ratio":
        summary["target"]["references"] = {f"{t}/{e}": v for (t, e), v in sorted(reference_returns(frame).items())}
    timing["analysis"] = time.perf_counter() - t0
    if options.report:
        from shaprl_ray.report import render_report

        write_summary(summary, out, timing)
        t = time.perf_counter()
        summary = _with_report(render_report(out), summary)
        timing["report"] = time.perf_counter() - t
    timing["total"] = time.perf_counter() - t0
    write_summary(summary, out, timing)
    return summary


def sensitivity_relation(frame: pd.DataFrame, out: Path) -> dict[str, Any]:
    """Spearman rank correlation of S(theta) with the measured gap and |gap|, per task x direction.

    Theorem 1 bounds |gap| by S(theta) times the physics distance, so a bound that bites shows as a
    positive correlation with |gap|. Writes the per-row pairs to ``out/sensitivity.parquet``.
    """
    from scipy import stats

    rows = frame[["trial_id", "algorithm", "task", "direction", "sensitivity"]].copy()
    rows["gap"] = target_values(frame, "gap")
    rows = rows[np.isfinite(rows["sensitivity"].astype(float)) & np.isfinite(rows["gap"])].reset_index(drop=True)
    rows.to_parquet(out / "sensitivity.parquet", index=False)

    def correlate(group: pd.DataFrame) -> dict[str, Any]:
        entry: dict[str, Any] = {"n": int(len(group))}
        for name, y in (("gap", group["gap"]), ("abs_gap", group["gap"].abs())):
            rho, p = (
                stats.spearmanr(group["sensitivity"], y)
                if len(group) >= 3 and group["sensitivity"].nunique() > 1
                else (np.nan, np.nan)
            )
            entry[f"spearman_{name}"], entry[f"p_{name}"] = float(rho), float(p)
        return entry

    settings = {}
    if "sensitivity_json" in frame and frame["sensitivity_json"].notna().any():
        first = json.loads(frame["sensitivity_json"].dropna().iloc[0])
        settings = {"delta": first["delta"], "episodes": first["episodes"]}
    return {
        "settings": settings,
        "pooled": correlate(rows),
        "by_context": [
            {"task": t, "direction": d, **correlate(g)} for (t, d), g in rows.groupby(["task", "direction"])
        ],
    }


def _with_report(extra: dict[str, Any], summary: dict[str, Any]) -> dict[str, Any]:
    return {**summary, **extra}


def _interaction_frame(rows: pd.DataFrame, names: list[str], inter: np.ndarray) -> pd.DataFrame:
    n, f, _ = inter.shape
    ii, jj = np.meshgrid(np.arange(f), np.arange(f), indexing="ij")
    return pd.DataFrame(
        {
            "trial_id": np.repeat(rows["trial_id"].to_numpy(), f * f),
            "feature_i": np.tile(np.array(names)[ii.ravel()], n),
            "feature_j": np.tile(np.array(names)[jj.ravel()], n),
            "value": inter.reshape(n, f * f).ravel(),
        }
    )


def write_summary(summary: dict[str, Any], out: str | os.PathLike, timing: dict[str, float] | None = None) -> Path:
    """Write ``summary.json`` (wall times, if given, under the separate ``timing`` key)."""
    path = Path(out) / "summary.json"
    data = dict(summary)
    if timing is not None:
        data["timing"] = {k: round(v, 3) for k, v in timing.items()}
    path.write_text(json.dumps(_jsonable(data), indent=2, allow_nan=False) + "\n")
    return path


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return None if not np.isfinite(value) else float(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value
