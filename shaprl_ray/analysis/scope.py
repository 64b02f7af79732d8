"""One scope's surrogate, from its rows to its statistics.

A scope is the rows one surrogate is fitted on (:class:`Scope`: the pooled data, an algorithm, or
a task x direction). :func:`prepare` builds what its fits read (design matrix, repeated grouped
folds, the permutation strata, the selection candidates inside the trust region);
:func:`finish_scope` turns the fits' results into its statistics: the cross-validated scores
against the baselines and the permutation test, the ranking of mean |SHAP| with jackknife
intervals against each feature's permutation null (Holm), the interaction values and the
selections, and writes its SHAP values to ``shap/<scope>.parquet``.
:mod:`~shaprl_ray.analysis.pipeline` runs the fits in between and joins the scopes into the summary.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from shaprl_ray.analysis.explanation import (
    interaction_table,
    jackknife_intervals,
    null_test,
    shap_method,
)
from shaprl_ray.analysis.heldout_importance import heldout_test
from shaprl_ray.analysis.informative import cv_test
from shaprl_ray.analysis.multiple_testing import holm_rejections
from shaprl_ray.analysis.options import AnalysisOptions
from shaprl_ray.analysis.refits import ScopeData
from shaprl_ray.analysis.selection import (
    contexts,
    draw,
    expand,
    measured_configs,
    reference_ranges,
    select,
    trust_region,
)
from shaprl_ray.analysis.summary import (
    ComparisonRecord,
    Interactions,
    RankingEntry,
    Selection,
    Skipped,
    SurrogateScore,
    scope_file,
)
from shaprl_ray.analysis.surrogate import (
    cell_means,
    compare,
    design_matrix,
    feature_set,
    is_constant,
    r2,
    repeated_folds,
    seed_variance,
)
from shaprl_ray.analysis.targets import get_target
from shaprl_ray.common import seeded_rng
from shaprl_ray.vocab import Range, ordered_algorithms


def algorithms_in(frame: pd.DataFrame) -> list[str]:
    """The algorithms present in ``frame``: the paper's four in its order, then a study's own."""
    return ordered_algorithms(frame["algorithm"])


@dataclass(frozen=True)
class Scope:
    """The rows one surrogate is fitted on."""

    name: str
    """``pooled``, an algorithm, or ``task/direction``."""
    scope_type: str
    """One of :data:`~shaprl_ray.vocab.SCOPE_TYPES`."""
    mask: np.ndarray = field(repr=False)
    """Which rows of the analysed frame belong to it."""


@dataclass
class ScopeResult:
    """What fitting one scope produced (its SHAP values are on disk)."""

    score: SurrogateScore
    ranking: list[RankingEntry]
    interactions: Interactions | None
    selections: list[Selection]


def _cells(rows: pd.DataFrame, columns: list[str]) -> np.ndarray:
    """Each row's cell of ``columns`` as one label ('' for no columns)."""
    if not columns:
        return np.full(len(rows), "", dtype=object)
    label = rows[columns[0]].astype(str)
    for c in columns[1:]:
        label = label + "/" + rows[c].astype(str)
    return label.to_numpy(dtype=object)


@dataclass
class Prepared:
    """A scope ready for its tasks: its rows, data, and the selection candidates per algorithm."""

    scope: Scope
    rows: pd.DataFrame
    data: ScopeData
    candidates: dict[str, pd.DataFrame] = field(default_factory=dict)
    """Per algorithm, the candidate configurations inside the trust region."""
    radius: dict[str, float] = field(default_factory=dict)
    spaces: dict[str, dict[str, Range]] = field(default_factory=dict)
    ctx: pd.DataFrame | None = None


def prepare(
    scope: Scope, frame: pd.DataFrame, y: pd.Series, options: AnalysisOptions, spaces: dict[str, dict[str, Range]]
) -> Prepared | Skipped:
    """The scope's design matrix, folds, permutation strata and selection candidates.

    Returns a :class:`Skipped` instead when it has too few configurations for the folds, or when
    its target is one value on every row (a task that saturates): the surrogate would predict that
    value, and there is nothing to explain.
    """
    rows, ys = frame[scope.mask].reset_index(drop=True), y[scope.mask].to_numpy(dtype=float)
    groups = rows["config_id"].to_numpy()
    n_cfg = len(np.unique(groups))
    if n_cfg < max(options.folds, 2):
        return Skipped(
            what=f"scope {scope.name}", why=f"{n_cfg} configuration(s), fewer than the {options.folds} folds"
        )
    if is_constant(ys):
        why = f"its {options.target} is {ys[0]:.4g} on every row: a constant, predicted as such, nothing to explain"
        return Skipped(what=f"scope {scope.name}", why=why)
    features = feature_set(rows)
    X = design_matrix(rows, features)
    categorical = list(features.categorical)
    strata = {h: _cells(X, categorical) for h in features.numeric}
    strata.update({c: _cells(X, [o for o in categorical if o != c]) for c in categorical})
    data = ScopeData(
        name=scope.name,
        scope_type=scope.scope_type,
        X=X,
        y=ys,
        groups=groups,
        features=features,
        cells=_cells(X, categorical),
        strata=strata,
        folds=repeated_folds(groups, options.folds, options.repeats, options.seed),
        params=replace(options.surrogate, seed=options.seed),
        forest_repeats=options.forest_repeats,
        seed=options.seed,
        interaction_rows=options.interaction_rows,
    )
    prepared = Prepared(scope, rows, data, spaces=spaces)
    if scope.scope_type in ("pooled", "algorithm"):
        prepared.ctx = contexts(rows)
        for a in algorithms_in(rows):
            drawn = draw(spaces[a], options.n_candidates, seeded_rng(options.seed, "candidates", a))
            ranges = reference_ranges(a, spaces[a])
            inside, radius = trust_region(drawn, measured_configs(rows, ys, a, ranges), ranges)
            prepared.candidates[a] = drawn[inside].reset_index(drop=True)
            prepared.radius[a] = radius
            data.candidates[a] = expand(prepared.candidates[a], a, prepared.ctx, features)
        data.returns = {
            c: pd.to_numeric(rows[c], errors="coerce").to_numpy(dtype=float) for c in ("j_source", "j_target")
        }
    return prepared


def _scores(
    p: Prepared, folds_out: list[dict[str, Any]], permuted: list[np.ndarray], options: AnalysisOptions
) -> tuple[dict, dict[str, np.ndarray]]:
    """Cross-validated scores, baselines, comparisons and the permutation test of one scope, and per
    row the out-of-fold squared errors of the surrogate and of the context means (mean over repeats:
    ``1 - their sum / SS_total`` is ``cv_r2`` and ``context_cv_r2``, so a resample of the
    configurations rescores both without a refit)."""
    d = p.data
    y = d.y
    cells = d.cells
    cv = cv_test(y, d.folds, [out["catboost"] for out in folds_out], permuted, options.alpha)
    per_fold: dict[str, list[float]] = {"constant": [], "context": [], "rf_same": [], "paper_rf": []}
    by_repeat: dict[str, list[float]] = {k: [] for k in per_fold}
    context_error = np.zeros(len(y))
    i = 0
    for r, repeat in enumerate(d.folds):
        oof = {k: np.full(len(y), np.nan) for k in per_fold}
        for train, test in repeat:
            out = folds_out[i]
            i += 1
            preds = {
                "constant": np.full(len(test), y[train].mean()),
                "context": cell_means(cells, y, train, test),
            }
            if "rf_same" in out:
                preds.update(rf_same=out["rf_same"], paper_rf=out["paper_rf"])
            for k, v in preds.items():
                oof[k][test] = v
                per_fold[k].append(r2(y[test], v))
        context_error += (y - oof["context"]) ** 2 / len(d.folds)
        for k in per_fold:
            if r < d.forest_repeats or k not in ("rf_same", "paper_rf"):
                by_repeat[k].append(r2(y, oof[k]))
    share, cat = cv.test_share, cv.per_fold
    n_forest = d.forest_repeats * len(d.folds[0])
    comparisons = {
        "context": compare("context", cat, np.array(per_fold["context"]), share, options.alpha),
        "rf_same": compare("rf_same", cat[:n_forest], np.array(per_fold["rf_same"]), share, options.alpha),
        "paper_rf": compare("paper_rf", cat[:n_forest], np.array(per_fold["paper_rf"]), share, options.alpha),
    }
    context = float(np.mean(by_repeat["context"]))
    errors = {"cv_sq_error": ((y - cv.oof) ** 2).mean(axis=0), "context_sq_error": context_error}
    return {
        "repeats": len(d.folds),
        "cv_r2": cv.cv_r2,
        "cv_r2_sd": cv.cv_r2_sd,
        "cv_r2_low": cv.cv_r2_low,
        "cv_r2_high": cv.cv_r2_high,
        "cv_mae": float(np.mean(np.abs(y - cv.oof).mean(axis=1))),
        "constant_cv_r2": float(np.mean(by_repeat["constant"])),
        "context_cv_r2": context,
        "hp_gain_r2": cv.cv_r2 - context,
        "rf_same_cv_r2": float(np.mean(by_repeat["rf_same"])),
        "paper_rf_cv_r2": float(np.mean(by_repeat["paper_rf"])),
        "comparisons": {
            k: ComparisonRecord(**{f: getattr(c, f) for f in ("diff", "se", "p", "verdict", "folds")})
            for k, c in comparisons.items()
        },
        "p_permutation": cv.p_permutation,
        "permutation_null_mean": float(cv.null.mean()) if len(cv.null) else None,
        "permutation_exceed": cv.exceed,
        "permutations": len(cv.null),
        "informative": cv.informative,
    }, errors


def _ranking(
    p: Prepared,
    final: dict[str, Any],
    folds_out: list[dict[str, Any]],
    nulls: dict[str, list[float]],
    options: AnalysisOptions,
) -> list[RankingEntry]:
    """The scope's features by mean |SHAP|, with jackknife intervals and their permutation nulls."""
    d = p.data
    names = d.features.names
    held_out = float(np.mean([len(np.unique(d.groups[test])) for repeat in d.folds for _, test in repeat])) / len(
        np.unique(d.groups)
    )
    table = jackknife_intervals(
        final["importance"],
        np.stack([f["importance"] for f in folds_out]),
        held_out,
        n_draws=options.n_boot,
        seed=options.seed,
    )
    table.insert(0, "feature", names)
    tests = [null_test(float(table["mean_abs_shap"][j]), np.array(nulls[f])) for j, f in enumerate(names)]
    table["null_mean_abs_shap"] = [t.null_mean for t in tests]
    table["null_sd"] = [t.null_sd for t in tests]
    table["p_null"] = [t.p for t in tests]
    table["null_exceed"] = [t.exceed for t in tests]
    table["null_draws"] = [len(nulls[f]) for f in names]
    held = heldout_test(
        [(d.configuration[out["test"]], out["heldout"]) for out in folds_out],
        [len(d.y) - len(out["test"]) for out in folds_out],
    )
    table["heldout_increase"] = [t.increase for t in held]
    table["heldout_se"] = [t.se for t in held]
    table["p_heldout"] = [t.p for t in held]
    table["heldout_folds"] = [t.folds for t in held]
    table["significant"] = holm_rejections(np.array([t.p for t in held]), options.alpha)
    table = table.sort_values(["rank", "feature"]).reset_index(drop=True)
    return [RankingEntry.model_validate(r) for r in table.to_dict("records")]


def _paper_rf(scope_type: str) -> str:
    return {
        "algorithm": "Pattern 1 (SHAPImpactExplainer): RandomForest(100) on the algorithm's 4 hyperparameters",
        "pooled": "Pattern 4 (SHAPConfigAnalyzer): RandomForest(200, max_depth=10) on seed means, "
        "algorithm + 9 hyperparameters",
        "task_direction": "Pattern 3 (SHAPTransferExplainer): RandomForest(100, max_depth=10, min_samples_split=5), "
        "algorithm + 9 hyperparameters, NaN filled",
    }[scope_type]


def finish_scope(
    p: Prepared,
    final: dict[str, Any],
    folds_out: list[dict[str, Any]],
    permuted: list[np.ndarray],
    nulls: dict[str, list[float]],
    options: AnalysisOptions,
    out: Path,
) -> ScopeResult:
    """Assemble one scope's scores, ranking, interactions and selections; write its SHAP values."""
    d = p.data
    result = final["shap"]
    scores, errors = _scores(p, folds_out, permuted, options)
    frame = _shap_frame(p.rows, d.X, result.values, result.expected_value, result.predictions, d.y)
    frame.assign(**errors).to_parquet(out / "shap" / f"{scope_file(p.scope.name)}.parquet", index=False)
    score = SurrogateScore.model_validate(
        {
            "scope": p.scope.name,
            "scope_type": p.scope.scope_type,
            "target": options.target,
            "n_rows": len(d.y),
            "n_configs": len(np.unique(d.groups)),
            "folds": options.folds,
            **scores,
            **seed_variance(d.y, d.groups),
            "paper_rf": _paper_rf(p.scope.scope_type),
            "features": d.features.names,
            "expected_value": result.expected_value,
            "shap_method": shap_method(d.features),
        }
    )
    ceiling = score.r2_ceiling
    if ceiling is not None and ceiling > 0 and score.cv_r2 is not None:
        score = score.model_copy(update={"ceiling_share": score.cv_r2 / ceiling})
    context = score.context_cv_r2
    if ceiling is not None and context is not None and score.cv_r2 is not None and ceiling > context:
        score = score.model_copy(update={"hp_ceiling_share": (score.cv_r2 - context) / (ceiling - context)})
    interactions = None
    if "interactions" in final:
        idx, inter = final["interaction_rows"], final["interactions"]
        pairs = interaction_table(d.features.names, inter).to_dict("records")
        interactions = Interactions.model_validate({"rows": len(idx), "of_rows": len(d.X), "pairs": pairs})
        _interaction_frame(p.rows.iloc[idx], d.features.names, inter).to_parquet(
            out / "shap" / f"interactions_{scope_file(p.scope.name)}.parquet", index=False
        )
    selections: list[Selection] = []
    if p.candidates and p.ctx is not None:
        n_ctx = len(p.ctx)
        pool_ = [
            (a, configs, np.stack([f["candidates"][a].reshape(len(configs), n_ctx) for f in folds_out]))
            for a, configs in p.candidates.items()
            if len(configs)
        ]
        selections = select(
            scope=p.scope.name,
            model=final["model"],
            features=d.features,
            X=d.X,
            frame=p.rows,
            y=d.y,
            pool_=pool_,
            ctx=p.ctx,
            spaces=p.spaces,
            radius=p.radius,
            lower_is_better=get_target(options.target).lower_is_better,
            pessimism=options.pessimism,
            region_share=options.region_share,
            returns=final["returns"],
        )
    ranking = _ranking(p, final, folds_out, nulls, options)
    return ScopeResult(score, ranking, interactions, selections)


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
