"""The analysis pipeline: dataset -> surrogates -> validation -> SHAP -> selections -> report.

:func:`run_analysis` fits one surrogate per scope (the pooled data, each algorithm, each task x
direction), scores it by grouped cross-validation, explains it and writes to ``out``:

- ``summary.json``: the numbers (:class:`~shaprl_ray.analysis.summary.Summary`: surrogate scores,
  rankings with bootstrap intervals, interactions, selections, what was skipped and why). Wall
  times live only under its ``timing`` key.
- ``shap/<scope>.parquet``: per row its feature values (``x:<f>``), SHAP values (``shap:<f>``),
  base value, prediction and target; ``shap/interactions_<algorithm>.parquet`` likewise, long form.
- ``sensitivity.parquet`` and ``sensitivity/``: where the rows carry S(theta), its relation to the
  measured gap per task x direction, and a whole analysis of S(theta) as the target (SHAP of
  which configurations make policies fragile to physics change).
- ``report.html`` and ``figures/`` (rendered by :mod:`shaprl_ray.analysis.report` from the summary).
"""

from __future__ import annotations

import logging
import os
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd

from shaprl_ray.analysis.explanation import (
    bootstrap_importance,
    group_absent,
    interaction_table,
    shap_interactions,
    shap_values,
    subsample,
)
from shaprl_ray.analysis.options import AnalysisOptions
from shaprl_ray.analysis.pooling import pool
from shaprl_ray.analysis.selection import select
from shaprl_ray.analysis.sensitivity import sensitivity_relation
from shaprl_ray.analysis.summary import (
    Interactions,
    LrGammaGrid,
    OptionsRecord,
    Provenance,
    RankingEntry,
    Selection,
    SensitivitySection,
    Skipped,
    StudyDescription,
    Summary,
    SurrogateScore,
    SurrogateSettings,
    TargetInfo,
    write_summary,
)
from shaprl_ray.analysis.surrogate import cross_validate, design_matrix, feature_set, fit_catboost, seed_variance
from shaprl_ray.analysis.targets import get_target, reference_returns, target_values
from shaprl_ray.common import TRACKED_LIBRARIES
from shaprl_ray.errors import DatasetError
from shaprl_ray.store.results import read_results
from shaprl_ray.vocab import ALGORITHMS, TABLE1

logger = logging.getLogger(__name__)

REQUIRED = ("config_id", "trial_id", "algorithm", "task", "direction", "seed", "learning_rate", "gamma")
# Equal-width bins of the paper's Figure 4 (learning_rate x gamma of DDPG), over Table 1's ranges.
GRID_BINS = 5
SENSITIVITY_DIR = "sensitivity"


def scope_file(scope: str) -> str:
    """File stem of a scope's artefacts (``Hopper/mj2pb`` -> ``Hopper-mj2pb``)."""
    return scope.replace("/", "-")


def algorithms_in(frame: pd.DataFrame) -> list[str]:
    """The algorithms present in ``frame``, in the paper's order."""
    present = set(frame["algorithm"])
    return [a for a in ALGORITHMS if a in present]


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


def load(
    dataset: str | os.PathLike, target: str, pool_keys: tuple[str, ...] = ()
) -> tuple[pd.DataFrame, pd.Series, list[Skipped]]:
    """The usable rows of ``dataset`` and their target, plus the rows left out and why.

    Usable: row kind ``study``, status ``ok`` and a finite target. Raises :class:`DatasetError`
    when a required column is empty or nothing usable is left.
    """
    get_target(target)
    frame = read_results(dataset)
    missing = [c for c in REQUIRED if c not in frame.columns or (len(frame) and frame[c].isna().all())]
    if missing:
        raise DatasetError(f"dataset {dataset} lacks column(s) {missing}")
    skipped = []
    keep = (frame["row_kind"] == "study") & (frame["status"] == "ok")
    if (~keep).any():
        skipped.append(Skipped(what=f"{int((~keep).sum())} row(s)", why="not row_kind=study with status=ok"))
    frame = pool(frame[keep].reset_index(drop=True), pool_keys)  # testbeds, budgets, twin versions
    y = target_values(frame, target) if len(frame) else pd.Series(dtype=float)
    finite = np.isfinite(y.to_numpy(dtype=float))
    if (~finite).any():
        skipped.append(Skipped(what=f"{int((~finite).sum())} row(s)", why=f"target {target} is missing"))
    frame, y = frame[finite].reset_index(drop=True), y[finite].reset_index(drop=True)
    if frame.empty:
        raise DatasetError(f"dataset {dataset} has no usable rows (row_kind=study, status=ok, with a {target})")
    return frame, y, skipped


def scopes_of(frame: pd.DataFrame, scope_types: tuple[str, ...]) -> tuple[list[Scope], list[Skipped]]:
    """Every scope to fit, and the scopes left out with the reason."""
    scopes, skipped = [], []
    algorithms = algorithms_in(frame)
    ctx = frame[["task", "direction"]].drop_duplicates().sort_values(["task", "direction"])
    if "pooled" in scope_types:
        if len(algorithms) > 1:
            scopes.append(Scope("pooled", "pooled", np.ones(len(frame), bool)))
        else:
            why = f"the data holds one algorithm ({algorithms[0]}); its own scope is the pooled model"
            skipped.append(Skipped(what="scope pooled", why=why))
    if "algorithm" in scope_types:
        scopes += [Scope(a, "algorithm", (frame["algorithm"] == a).to_numpy()) for a in algorithms]
    if "task_direction" in scope_types:
        if len(ctx) > 1:
            scopes += [
                Scope(f"{t}/{d}", "task_direction", ((frame["task"] == t) & (frame["direction"] == d)).to_numpy())
                for t, d in ctx.itertuples(index=False)
            ]
        else:
            why = "the data holds one task x direction; it is the pooled scope"
            skipped.append(Skipped(what="task x direction scopes", why=why))
    return scopes, skipped


def fit_scope(
    scope: Scope, frame: pd.DataFrame, y: pd.Series, options: AnalysisOptions, out: Path
) -> ScopeResult | Skipped:
    """Fit, cross-validate and explain one scope's surrogate; select from it (pooled and algorithms).

    Writes the scope's SHAP values (and interaction values, for an algorithm) under ``out/shap/``.
    Returns what it could not do as a :class:`Skipped` instead (too few configurations for the folds).
    """
    params = replace(options.surrogate, seed=options.seed)
    rows, ys = frame[scope.mask].reset_index(drop=True), y[scope.mask].to_numpy(dtype=float)
    groups = rows["config_id"].to_numpy()
    n_cfg = len(np.unique(groups))
    if n_cfg < max(options.folds, 2):
        return Skipped(
            what=f"scope {scope.name}", why=f"{n_cfg} configuration(s), fewer than the {options.folds} folds"
        )
    # 1. the surrogate and its out-of-fold evidence
    features = feature_set(rows)
    X = design_matrix(rows, features)
    cv = cross_validate(X, ys, groups, features, params, folds=options.folds)
    model = fit_catboost(X, ys, features, params)
    # 2. SHAP values, with the absent hyperparameters' credit given to the algorithm, and their intervals
    result = shap_values(model, X, features)
    _shap_frame(rows, X, result.values, result.expected_value, result.predictions, ys).to_parquet(
        out / "shap" / f"{scope_file(scope.name)}.parquet", index=False
    )
    names, grouped = group_absent(result)
    ranking = bootstrap_importance(names, grouped, groups, n_boot=options.n_boot, seed=options.seed)
    score = SurrogateScore.model_validate(
        {
            "scope": scope.name,
            "scope_type": scope.scope_type,
            "target": options.target,
            **cv.as_dict(),
            **seed_variance(ys, groups),
            "features": features.names,
            "expected_value": result.expected_value,
        }
    )
    # 3. interactions of each algorithm's hyperparameters (the paper's Pattern 2)
    interactions = None
    if scope.scope_type == "algorithm":
        idx = subsample(len(X), options.interaction_rows, options.seed)
        inter = shap_interactions(model, X.iloc[idx].reset_index(drop=True), features)
        pairs = interaction_table(features.names, inter).to_dict("records")
        interactions = Interactions.model_validate({"rows": len(idx), "of_rows": len(X), "pairs": pairs})
        _interaction_frame(rows.iloc[idx], features.names, inter).to_parquet(
            out / "shap" / f"interactions_{scope_file(scope.name)}.parquet", index=False
        )
    # 4. the best and the worst configuration (the paper's Pattern 4)
    selections: list[Selection] = []
    if scope.scope_type in ("pooled", "algorithm"):
        target = get_target(options.target)
        selections = select(
            model,
            features,
            rows,
            pd.Series(ys),
            scope.name,
            algorithms_in(rows),
            target.lower_is_better,
            n_candidates=options.n_candidates,
            seed=options.seed,
        )
    entries = [RankingEntry.model_validate(r) for r in ranking.to_dict("records")]
    return ScopeResult(score, entries, interactions, selections)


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


def lr_gamma_grid(frame: pd.DataFrame, y: pd.Series, algorithm: str, bins: int = GRID_BINS) -> LrGammaGrid:
    """Measured target mean (and count) in equal-width learning_rate x gamma bins of Table 1's ranges."""
    lr, gamma = TABLE1[algorithm]["learning_rate"], TABLE1[algorithm]["gamma"]
    lr_edges = np.linspace(lr.low, lr.high, bins + 1)
    g_edges = np.linspace(gamma.low, gamma.high, bins + 1)
    i = np.clip(np.digitize(frame["learning_rate"], lr_edges) - 1, 0, bins - 1)
    j = np.clip(np.digitize(frame["gamma"], g_edges) - 1, 0, bins - 1)
    cells = pd.DataFrame({"i": i, "j": j, "y": y.to_numpy()}).groupby(["i", "j"])["y"].agg(["mean", "count"])
    mean = np.full((bins, bins), np.nan)
    count = np.zeros((bins, bins), int)
    for (a, b), row in cells.iterrows():
        mean[a, b], count[a, b] = row["mean"], row["count"]
    return LrGammaGrid(
        learning_rate_edges=lr_edges.tolist(),
        gamma_edges=g_edges.tolist(),
        mean=mean.tolist(),
        count=count.tolist(),
    )


def describe_study(frame: pd.DataFrame) -> StudyDescription:
    """What was run: studies, provenance, budgets, counts, library versions (from the rows)."""
    return StudyDescription(
        studies=sorted(frame["study"].dropna().unique().tolist()),
        provenance=sorted({p.split(":")[0] for p in frame["provenance"].dropna()}),
        n_rows=len(frame),
        n_configs=frame["config_id"].nunique(),
        algorithms=algorithms_in(frame),
        tasks=sorted(frame["task"].unique().tolist()),
        directions=sorted(frame["direction"].unique().tolist()),
        train_steps=sorted({int(v) for v in frame["train_steps"].dropna()}),
        eval_episodes=sorted({int(v) for v in frame["eval_episodes"].dropna()}),
        seeds_per_config=float(frame.groupby("config_id").size().mean()),
        versions={
            c: sorted({str(v) for v in frame[c].dropna()}) for c in (*TRACKED_LIBRARIES, "twin_version") if c in frame
        },
    )


def _provenance() -> Provenance:
    try:
        version: str | None = metadata.version("shaprl-ray")
    except metadata.PackageNotFoundError:
        version = None
    return Provenance(shaprl_version=version, created=time.strftime("%Y-%m-%dT%H:%M:%S%z"), command=list(sys.argv))


def run_analysis(
    dataset: str | os.PathLike, out: str | os.PathLike, options: AnalysisOptions = AnalysisOptions()
) -> Summary:
    """Analyse ``dataset`` and write the artefacts to ``out`` (see the module docstring).

    Returns the summary (the contents of ``summary.json``).
    """
    t0 = time.perf_counter()
    timing: dict[str, float] = {}
    target = get_target(options.target)
    frame, y, skipped = load(dataset, options.target, options.pool)
    out = Path(out)
    (out / "shap").mkdir(parents=True, exist_ok=True)
    scopes, skipped_scopes = scopes_of(frame, options.scopes)
    skipped += skipped_scopes

    results: list[ScopeResult] = []
    for scope in scopes:
        t = time.perf_counter()
        result = fit_scope(scope, frame, y, options, out)
        if isinstance(result, Skipped):
            skipped.append(result)
            continue
        results.append(result)
        timing[f"scope {scope.name}"] = time.perf_counter() - t
        logger.debug("scope %s fitted in %.1f s", scope.name, timing[f"scope {scope.name}"])
    if not results:
        raise DatasetError("no scope has enough configurations to fit and cross-validate a surrogate")

    sensitivity = None
    if options.target != "sensitivity" and frame["sensitivity"].notna().any():
        t = time.perf_counter()
        sensitivity = analyse_sensitivity(dataset, frame, out, options, skipped)
        timing["sensitivity"] = time.perf_counter() - t
    references = None
    if options.target == "transfer_ratio":
        references = {f"{t}/{e}": v for (t, e), v in sorted(reference_returns(frame).items())}
    summary = Summary(
        dataset=str(dataset),
        provenance=_provenance(),
        study=describe_study(frame),
        target=TargetInfo(
            name=target.name, label=target.label, lower_is_better=target.lower_is_better, references=references
        ),
        options=OptionsRecord(
            seed=options.seed,
            folds=options.folds,
            n_boot=options.n_boot,
            scopes=list(options.scopes),
            interaction_rows=options.interaction_rows,
            n_candidates=options.n_candidates,
            surrogate=SurrogateSettings(**asdict(replace(options.surrogate, seed=options.seed))),
        ),
        surrogates=[r.score for r in results],
        rankings={r.score.scope: r.ranking for r in results},
        interactions={r.score.scope: r.interactions for r in results if r.interactions is not None},
        lr_gamma_grid={
            a: lr_gamma_grid(frame[frame["algorithm"] == a], y[frame["algorithm"] == a], a)
            for a in algorithms_in(frame)
        },
        selections=[s for r in results for s in r.selections],
        skipped=skipped,
        sensitivity=sensitivity,
    )
    timing["analysis"] = time.perf_counter() - t0
    if options.report:
        from shaprl_ray.analysis.report import render_report  # matplotlib, seaborn and shap's plots

        t = time.perf_counter()
        summary = summary.model_copy(update={"figures": render_report(summary, out)})
        timing["report"] = time.perf_counter() - t
    timing["total"] = time.perf_counter() - t0
    summary = summary.model_copy(update={"timing": {k: round(v, 3) for k, v in timing.items()}})
    write_summary(summary, out)
    return summary


def analyse_sensitivity(
    dataset: str | os.PathLike, frame: pd.DataFrame, out: Path, options: AnalysisOptions, skipped: list[Skipped]
) -> SensitivitySection:
    """S(theta) against the gap (:func:`sensitivity_relation`), and a whole analysis of S(theta) in
    ``out/sensitivity/``; what cannot be fitted there goes to ``skipped``."""
    section = sensitivity_relation(frame, out)
    sub = replace(
        options,
        target="sensitivity",
        scopes=tuple(k for k in options.scopes if k != "task_direction") or ("pooled",),
    )
    try:
        explained = run_analysis(dataset, out / SENSITIVITY_DIR, sub)
    except DatasetError as exc:
        skipped.append(Skipped(what="SHAP analysis of S(theta)", why=str(exc)))
        return section
    return section.model_copy(update={"surrogates": explained.surrogates, "rankings": explained.rankings})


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
