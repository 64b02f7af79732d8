"""The analysis pipeline: dataset -> surrogates -> validation -> SHAP -> nulls -> selections.

:func:`run_analysis` fits one surrogate per scope (the pooled data, each algorithm, each task x
direction; :mod:`~shaprl_ray.analysis.scope`), scores it by repeated grouped cross-validation
against baselines and a permutation test, explains it, tests every feature's importance against a
permutation null and writes to ``out``:

- ``summary.json``: the numbers (:class:`~shaprl_ray.analysis.summary.Summary`: surrogate scores,
  rankings with intervals and nulls, interactions, selections, failure rates, what was skipped and
  why, the methods). Wall and CPU times live only under its ``timing`` key.
- ``shap/<scope>.parquet``: per row its feature values (``x:<f>``), SHAP values (``shap:<f>``),
  base value, prediction, target and the out-of-fold squared errors of the surrogate and of the
  context means (``cv_sq_error``, ``context_sq_error``, mean over repeats: what
  :mod:`~shaprl_ray.analysis.claims` resamples); ``shap/interactions_<algorithm>.parquet`` likewise, long form.
- ``sensitivity.parquet`` and ``sensitivity/``: where the rows carry S(theta), its relation to the
  measured gap per task x direction, and a whole analysis of S(theta) as the target.
- ``testbeds.parquet`` and ``summary.json``'s ``testbeds``: where the rows come from several
  testbeds (``--pool testbed``), each task x testbed x direction's mean target and each pair of
  testbeds' paired difference (:mod:`~shaprl_ray.analysis.testbeds`).
- ``summary.json``'s ``practice``: per algorithm, what tuning buys from SB3's defaults, variance
  shares, whether it holds across tasks, which target, and conformal intervals
  (:mod:`~shaprl_ray.analysis.practice`, on the algorithm scopes' surrogates and fold models).

It renders nothing: :func:`shaprl_ray.report.page.render_report` draws ``report.html`` and
``figures/`` from these files afterwards (``shaprl analyze`` calls both).

The fits (thousands: R x K folds, the permutation test's and the nulls' refits) run as seeded
tasks of :mod:`shaprl_ray.analysis.refits`, in ``surrogate.threads`` worker processes.

The module's length is the analysis's one order of stages, from the rows to ``summary.json``,
each a short function; the statistics of each stage live in their own modules.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, replace
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from shaprl_ray.analysis.explanation import MATCHED, PATH_DEPENDENT
from shaprl_ray.analysis.learning import learning_curves, rank_agreement
from shaprl_ray.analysis.options import AnalysisOptions
from shaprl_ray.analysis.pooling import pool
from shaprl_ray.analysis.practice import StageResult, assemble
from shaprl_ray.analysis.refits import Runner, final_task, fold_task, null_task, permutation_task, practice_task
from shaprl_ray.analysis.scope import Prepared, Scope, ScopeResult, algorithms_in, finish_scope, prepare
from shaprl_ray.analysis.selection import effective_spaces, reference_ranges, space_record
from shaprl_ray.analysis.sensitivity_relation import sensitivity_relation
from shaprl_ray.analysis.summary import (
    SENSITIVITY_DIR,
    BudgetRanking,
    FailureRate,
    LearningSection,
    LrGammaGrid,
    OptionsRecord,
    PracticeSection,
    Provenance,
    SensitivitySection,
    Skipped,
    StudyDescription,
    Summary,
    SurrogateSettings,
    TargetInfo,
    write_summary,
)
from shaprl_ray.analysis.targets import TARGETS, get_target, reference_returns, target_values
from shaprl_ray.analysis.testbeds import compare_testbeds
from shaprl_ray.common import TRACKED_LIBRARIES
from shaprl_ray.errors import DatasetError, StudyError
from shaprl_ray.store.results import Datasets, describe_datasets, read_results
from shaprl_ray.vocab import CONTEXT, TABLE1, Range, library_defaults

logger = logging.getLogger(__name__)

REQUIRED = ("config_id", "trial_id", "algorithm", "task", "direction", "seed", "learning_rate", "gamma")
# Bins of the paper's Figure 4 (learning_rate x gamma of DDPG) and of the failure rates, spaced as
# Table 1 samples them (both log-uniform), so the cells hold comparable counts.
GRID_BINS = 5

#: The statistical methods, as summary.json states them.
METHODS = {
    "cv": "R x K-fold cross-validation grouped by configuration; cv_r2 = mean over repeats of the R^2 of "
    "each repeat's out-of-fold predictions, cv_r2_sd their SD; the interval and every model comparison "
    "use the per-fold R^2 with the Nadeau-Bengio correction (paired, identical folds)",
    "ceiling": "one-way ANOVA intraclass correlation 1 - MS_within / MS_total over configurations; where "
    "configurations lost seeds, each configuration with two or more weighs the same (mean seed variance against "
    "the between-configuration variance), so the configurations that lost seeds are not outweighed",
    "permutation": "hyperparameters permuted across configurations within the context cells (seeds together), "
    "refitted on the first repeat's folds, `permutations` times; p_permutation = (1 + permutation_exceed) / "
    "(permutations + 1), the permutation p, never below what its draws resolve",
    "informative": "p_permutation <= alpha and the interval's lower end cv_r2_low > 0",
    PATH_DEPENDENT: "SHAP values of a scope of one algorithm: path-dependent TreeSHAP (CatBoost's and the paper's)",
    MATCHED: "SHAP values of a scope pooling algorithms: interventional, each row against its own algorithm's rows; "
    "the algorithm's value is its rows' mean prediction minus the overall mean. It is an algorithm-first "
    "decomposition: every algorithm x hyperparameter interaction is credited to the hyperparameter",
    "mean_abs_shap": "mean |SHAP| of a feature over the rows where it exists (a hyperparameter an algorithm lacks "
    "is left out on that algorithm's rows, not averaged in as zeros)",
    "shares": "ceiling_share = cv_r2 / r2_ceiling; hp_ceiling_share = (cv_r2 - context_cv_r2) / (r2_ceiling - "
    "context_cv_r2), the share of what the context leaves to explain that the hyperparameters explain",
    "intervals": "delete-d jackknife over the R x K fold models (each fitted and explained on its training "
    "configurations, d = the held-out ones): 95% t interval (fold models - 1 degrees of freedom); rank intervals "
    "from normal draws",
    "null": "the feature permuted across configurations within the cells of the other categorical features "
    "(seeds together) and refitted, null_draws times: null_mean_abs_shap, and p_null = (1 + null_exceed) / "
    "(null_draws + 1), the permutation p (a check on the importance's scale; it cannot go below 1 / (null_draws + 1))",
    "heldout": "held-out conditional permutation importance: each of the R x K fold models predicts its held-out "
    "configurations with the feature permuted among them (within the cells of the other categorical features, seeds "
    "together); heldout_increase = the mean over the heldout_folds fold models of the increase of their held-out "
    "squared error (each configuration weighing the same); p_heldout: its one-sided t-test with the Nadeau-Bengio "
    "correction (analytic, R x K - 1 degrees of freedom); significant: Holm across the scope's features at alpha",
    "settings": "the surrogate's settings (200 rounds of depth 5, 64 borders, learning rate 0.1) were chosen on the "
    "published SHAP-RLROBO data (benchmarks/bench_surrogate_settings.py), not by a nested or held-out procedure: on "
    "that data set its CV scores carry the optimism of that choice",
    "comparisons": "p of each comparison: the Nadeau-Bengio corrected paired t-test over the folds (analytic)",
    "testbeds": "testbeds side by side: arms (task x testbed x direction) paired across testbeds by algorithm, "
    "configuration and seed; the mean paired difference over configurations with a 95% cluster bootstrap interval "
    "(configurations resampled, seeds together) and a two-sided sign-flip permutation p over configurations (exact up "
    "to 16 configurations), Holm across the pairs",
    "selection": "candidates from the effective space inside the trust region (distance to a measured "
    "configuration <= the median nearest-neighbour distance), ranked by the fold models' mean plus "
    "pessimism x their SD on the unfavourable side",
}


def load(
    dataset: Datasets,
    target: str,
    include_validation: bool = False,
    pool_keys: tuple[str, ...] = (),
    budget: int | None = None,
) -> tuple[pd.DataFrame, pd.Series, list[Skipped], list[FailureRate]]:
    """The usable rows of ``dataset`` and their target, the rows left out and why, and the failure rates.

    Usable: row kind ``study`` (and ``validation`` with ``include_validation``), status ``ok`` and
    a finite target, at ``budget`` training steps (None: each trial's final row). Raises
    :class:`DatasetError` when a required column is empty, no row has that budget (naming the
    budgets there are), or nothing usable is left.
    """
    get_target(target)
    frame = read_results(dataset, budget="final" if budget is None else budget)
    missing = [c for c in REQUIRED if c not in frame.columns or (len(frame) and frame[c].isna().all())]
    if missing:
        raise DatasetError(f"dataset {dataset} lacks column(s) {missing}")
    skipped = []
    kinds = ("study", "validation") if include_validation else ("study",)
    of_kind = frame["row_kind"].isin(kinds)
    if (~of_kind).any():
        counts = frame.loc[~of_kind, "row_kind"].value_counts().sort_index()
        what = ", ".join(f"{n} {k}" for k, n in counts.items())
        why = "validation rows enter only with --include-validation" if "validation" in counts else "row kind"
        skipped.append(Skipped(what=f"{int((~of_kind).sum())} row(s) ({what})", why=why))
    failures = failure_rates(frame[of_kind])
    keep = of_kind & (frame["status"] == "ok")
    if (of_kind & ~keep).any():
        skipped.append(Skipped(what=f"{int((of_kind & ~keep).sum())} row(s)", why="failed trials (see failure rates)"))
    frame = pool(frame[keep].reset_index(drop=True), pool_keys)  # testbeds, budgets, twin versions
    y = target_values(frame, target) if len(frame) else pd.Series(dtype=float)
    finite = np.isfinite(y.to_numpy(dtype=float))
    if (~finite).any():
        skipped.append(Skipped(what=f"{int((~finite).sum())} row(s)", why=f"target {target} is missing"))
    frame, y = frame[finite].reset_index(drop=True), y[finite].reset_index(drop=True)
    if frame.empty:
        raise DatasetError(f"dataset {dataset} has no usable rows (row_kind=study, status=ok, with a {target})")
    return frame, y, skipped, failures


def bin_edges(value_range: Range, bins: int = GRID_BINS) -> np.ndarray:
    """``bins + 1`` edges over a Table 1 range, geometric where it samples log-uniformly."""
    if value_range.log:
        return np.geomspace(value_range.low, value_range.high, bins + 1)
    return np.linspace(value_range.low, value_range.high, bins + 1)


def _bin(values: pd.Series, edges: np.ndarray) -> np.ndarray:
    return np.clip(np.digitize(values.to_numpy(dtype=float), edges) - 1, 0, len(edges) - 2)


def failure_rates(frame: pd.DataFrame) -> list[FailureRate]:
    """Failed trials per algorithm and learning-rate bin (log-spaced over Table 1's range; for an
    algorithm beyond it, over the range its trials span)."""
    out = []
    for a in algorithms_in(frame):
        rows = frame[frame["algorithm"] == a]
        learning_rate = _learning_rate_range(a, rows)
        if learning_rate is None:
            continue
        edges = bin_edges(learning_rate)
        b = _bin(rows["learning_rate"], edges)
        failed = (rows["status"] != "ok").to_numpy()
        for i in range(len(edges) - 1):
            n = int((b == i).sum())
            if n:
                out.append(
                    FailureRate(
                        algorithm=a,
                        learning_rate_low=float(edges[i]),
                        learning_rate_high=float(edges[i + 1]),
                        trials=n,
                        failed=int(failed[b == i].sum()),
                    )
                )
    return out


def _learning_rate_range(algorithm: str, rows: pd.DataFrame) -> Range | None:
    """Table 1's learning-rate range of ``algorithm``, or the one its rows span for an algorithm
    beyond Table 1 (None where they hold one value or none: there is nothing to bin)."""
    if algorithm in TABLE1:
        return TABLE1[algorithm]["learning_rate"]
    values = pd.to_numeric(rows["learning_rate"], errors="coerce").dropna()
    if values.empty or values.min() == values.max():
        return None
    return Range("loguniform", float(values.min()), float(values.max()))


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


def lr_gamma_grid(frame: pd.DataFrame, y: pd.Series, ranges: Mapping[str, Range], bins: int = GRID_BINS) -> LrGammaGrid:
    """Measured target mean (and count) per learning_rate x gamma cell; bins over ``ranges``
    (:func:`~shaprl_ray.analysis.selection.reference_ranges`: Table 1's, or a declared space)
    spaced as each is sampled (log-uniform: geometric), so cells hold comparable counts."""
    lr_edges = bin_edges(ranges["learning_rate"], bins)
    g_edges = bin_edges(ranges["gamma"], bins)
    i, j = _bin(frame["learning_rate"], lr_edges), _bin(frame["gamma"], g_edges)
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
            c: sorted({str(v) for v in frame[c].dropna()})
            for c in (*TRACKED_LIBRARIES, "twin_version", "testbed")
            if c in frame
        },
    )


def _provenance() -> Provenance:
    try:
        version: str | None = metadata.version("shaprl-ray")
    except metadata.PackageNotFoundError:
        version = None
    return Provenance(shaprl_version=version, created=time.strftime("%Y-%m-%dT%H:%M:%S%z"), command=list(sys.argv))


#: The targets the practitioner's stage compares with the analysed one (the returns come from the
#: selections' surrogates of them).
COMPARED_TARGETS = ("gap", "j_target", "transfer_ratio")


def prepare_practice(prepared: list[Prepared], frame: pd.DataFrame, options: AnalysisOptions) -> list[Skipped]:
    """Mark the algorithm scopes the practitioner's stage runs on, with what its tasks read; the
    scopes it cannot run on, and why."""
    if not options.practice.enabled:
        return []
    others: dict[str, np.ndarray] = {}
    for name in COMPARED_TARGETS:
        if name not in (options.target, "j_target"):
            try:  # over the whole frame: the transfer ratio's references are every algorithm's returns
                others[name] = target_values(frame, name).to_numpy(dtype=float)
            except DatasetError:
                continue
    skipped, ran = [], False
    for p in prepared:
        if p.scope.scope_type != "algorithm":
            continue
        extra = [c for c in p.data.features.categorical if c not in CONTEXT]
        if extra:
            why = f"its surrogate has features the games cannot set ({', '.join(extra)}); analyse one setup at a time"
            skipped.append(Skipped(what=f"practitioner's stage of {p.scope.name}", why=why))
            continue
        try:
            p.data.defaults = dict(library_defaults(p.scope.name))
        except StudyError as exc:  # a declared algorithm whose library is not installed here
            skipped.append(Skipped(what=f"practitioner's stage of {p.scope.name}", why=str(exc)))
            continue
        p.data.practice, p.data.rows, p.data.space = options.practice, p.rows, p.spaces[p.scope.name]
        p.data.other_targets = {name: values[p.scope.mask] for name, values in others.items()}
        ran = True
    if not ran and not skipped:
        why = "it runs on the algorithm scopes; none was fitted (--scopes)"
        skipped.append(Skipped(what="practitioner's stage", why=why))
    return skipped


def _practice_inputs(p: Prepared, final: dict[str, Any], folds_out: list[dict[str, Any]]) -> tuple[Any, ...]:
    """The arguments of :func:`practice_task` beyond the scope's name: the fits that exist already."""
    d = p.data
    oof = np.full((len(d.folds), len(d.y)), np.nan)
    i = 0
    for r, repeat in enumerate(d.folds):
        for _, test in repeat:
            oof[r, test] = folds_out[i]["catboost"]
            i += 1
    fold_models = [out["model"] for out in folds_out]
    mean_abs_shap = dict(zip(d.features.names, map(float, final["importance"]), strict=True))
    return final["model"], fold_models, oof, mean_abs_shap, final["returns"]


@dataclass(frozen=True)
class Fitted:
    """An algorithm scope's fits, kept for comparing budgets: its full-data and fold models' mean |SHAP|."""

    prepared: Prepared
    importance: np.ndarray
    fold_importance: list[np.ndarray]
    result: ScopeResult


#: How an algorithm scope fitted at another budget is named among the scopes (``PPO@25000``).
AT_BUDGET = "{scope}@{budget}"


def prepare_budgets(
    dataset: Datasets,
    frame: pd.DataFrame,
    options: AnalysisOptions,
    spaces: dict[str, dict[str, Range]],
    skipped: list[Skipped],
) -> tuple[list[int], list[Prepared]]:
    """The budgets the dataset's trials were measured at, and (with ``options.learning``) each
    algorithm scope prepared at every budget but the analysed one: no selections, interactions or
    practitioner's stage there, only the scores and the ranking with its intervals and nulls.

    Rows of trials with different ``train_steps`` have no common final budget: then nothing is
    prepared, and ``skipped`` says why.
    """
    steps = sorted(set(frame["train_steps"]))
    budgets = sorted(set(read_results(dataset, budget="all")["budget"])) if len(steps) == 1 else []
    if len(steps) > 1:
        skipped.append(Skipped(what="learning curves", why=f"the trials' budgets differ ({steps})"))
    analysed = options.budget if options.budget is not None else (steps[0] if steps else None)
    prepared: list[Prepared] = []
    if len(budgets) < 2 or not options.learning:
        return budgets if len(budgets) > 1 else [], prepared
    lean = replace(options, interaction_rows=0)
    for budget in budgets:
        if budget == analysed:
            continue
        rows, y, _, _ = load(dataset, options.target, options.include_validation, options.pool, budget)
        for scope in scopes_of(rows, ("algorithm",))[0]:
            name = AT_BUDGET.format(scope=scope.name, budget=budget)
            p = prepare(replace(scope, name=name), rows, y, lean, spaces)
            if isinstance(p, Skipped):
                skipped.append(p)
                continue
            p.candidates.clear()
            p.data.candidates.clear()
            p.data.returns.clear()
            p.data.interactions = False
            prepared.append(p)
    return budgets, prepared


def learning_section(
    dataset: Datasets,
    frame: pd.DataFrame,
    budgets: list[int],
    fitted: dict[str, Fitted],
    options: AnalysisOptions,
    spaces: Mapping[str, Mapping[str, Range]],
) -> LearningSection | None:
    """Learning curves over ``budgets`` and, per algorithm, its ranking at each budget against the
    final one's (:mod:`~shaprl_ray.analysis.learning`); None with fewer than two budgets."""
    if len(budgets) < 2:
        return None
    final_budget, analysed = budgets[-1], options.budget if options.budget is not None else budgets[-1]
    every = pd.concat(
        [load(dataset, options.target, options.include_validation, options.pool, b)[0] for b in budgets],
        ignore_index=True,
    )
    rankings, agreement = [], []
    for algorithm in algorithms_in(frame):
        at = {
            b: fitted.get(algorithm if b == analysed else AT_BUDGET.format(scope=algorithm, budget=b)) for b in budgets
        }
        for b, fit in at.items():
            if fit is not None:
                score = fit.result.score
                rankings.append(
                    BudgetRanking(
                        scope=algorithm,
                        budget=b,
                        n_configs=score.n_configs,
                        cv_r2=score.cv_r2,
                        cv_r2_low=score.cv_r2_low,
                        cv_r2_high=score.cv_r2_high,
                        p_permutation=score.p_permutation,
                        informative=score.informative,
                        ranking=fit.result.ranking,
                    )
                )
        final = at[final_budget]
        if final is None:
            continue
        names = list(final.prepared.data.features.names)
        hyper = [names.index(h) for h in reference_ranges(algorithm, spaces[algorithm]) if h in names]
        for b, fit in at.items():
            if fit is None or b == final_budget or len(fit.fold_importance) != len(final.fold_importance):
                continue
            d = fit.prepared.data
            held_out = float(np.mean([len(np.unique(d.groups[test])) for r in d.folds for _, test in r])) / len(
                np.unique(d.groups)
            )
            agreement.append(
                rank_agreement(
                    algorithm,
                    b,
                    final_budget,
                    [names[i] for i in hyper],
                    (fit.importance[hyper], np.stack(fit.fold_importance)[:, hyper]),
                    (final.importance[hyper], np.stack(final.fold_importance)[:, hyper]),
                    held_out,
                    alpha=options.alpha,
                )
            )
    return LearningSection(
        budgets=budgets,
        analysed_budget=analysed,
        curves=learning_curves(every, options.target),
        rankings=rankings,
        agreement=agreement,
    )


def run_analysis(dataset: Datasets, out: str | os.PathLike, options: AnalysisOptions = AnalysisOptions()) -> Summary:
    """Analyse ``dataset`` (one, or several read as one) and write the artefacts to ``out`` (see
    the module docstring).

    Returns the summary (the contents of ``summary.json``).
    """
    t0, cpu0 = time.perf_counter(), time.process_time()
    timing: dict[str, float] = {}
    target = get_target(options.target)
    frame, y, skipped, failures = load(
        dataset, options.target, options.include_validation, options.pool, options.budget
    )
    out = Path(out)
    scopes, skipped_scopes = scopes_of(frame, options.scopes)
    skipped += skipped_scopes
    spaces, space_source = effective_spaces(dataset, frame)

    prepared: list[Prepared] = []
    for scope in scopes:
        p = prepare(scope, frame, y, options, spaces)
        if isinstance(p, Skipped):
            skipped.append(p)
        else:
            prepared.append(p)
    if not prepared:
        reasons = "; ".join(sorted({s.why for s in skipped if s.what.startswith("scope ")}))
        raise DatasetError(f"no scope can be fitted and cross-validated ({reasons})")
    (out / "shap").mkdir(parents=True, exist_ok=True)  # only now: a refused analysis leaves no empty folder
    skipped += prepare_practice(prepared, frame, options)
    budgets, at_budgets = prepare_budgets(dataset, frame, options, spaces, skipped)
    orientation = {name: get_target(name).lower_is_better for name in TARGETS} | {"j_source": False}
    timing["prepare"] = time.perf_counter() - t0

    t = time.perf_counter()
    B, N = options.permutations, options.null_permutations
    everything = [*prepared, *at_budgets]
    with Runner({p.scope.name: p.data for p in everything}, options.surrogate.threads) as runner:
        # Queue everything before waiting for anything: the biggest scope's tasks first, the other
        # budgets' last.
        pending: dict[str, dict[str, Callable[[], list[Any]]]] = {}
        for p in everything:
            name, d = p.scope.name, p.data
            pending[name] = {
                "final": runner.submit("final fits", final_task, [(name,)]),
                "folds": runner.submit(
                    "cross-validation folds",
                    fold_task,
                    [(name, r, k) for r in range(len(d.folds)) for k in range(len(d.folds[r]))],
                ),
                "permutation": runner.submit("permutation test", permutation_task, [(name, b) for b in range(B)]),
                "nulls": runner.submit(
                    "importance nulls", null_task, [(name, f, b) for f in d.features.names for b in range(N)]
                ),
            }
        results: list[ScopeResult] = []
        stages: dict[str, Callable[[], list[StageResult]]] = {}
        fitted: dict[str, Fitted] = {}
        analysed = {p.scope.name for p in prepared}
        for p in everything:
            name, wait = p.scope.name, pending[p.scope.name]
            draws = wait["nulls"]()
            nulls = {f: draws[i * N : (i + 1) * N] for i, f in enumerate(p.data.features.names)}
            final, folds_out = wait["final"]()[0], wait["folds"]()
            if p.data.practice is not None:  # queued behind the fits, on the models they made
                inputs = _practice_inputs(p, final, folds_out)
                stages[name] = runner.submit(
                    "practitioner's stage", practice_task, [(name, options.target, orientation, *inputs)]
                )
            result = finish_scope(p, final, folds_out, wait["permutation"](), nulls, options, out)
            if p.scope.scope_type == "algorithm":
                fitted[name] = Fitted(p, final["importance"], [f["importance"] for f in folds_out], result)
            if name in analysed:
                results.append(result)
            timing[f"scope {name} done"] = time.perf_counter() - t
        practice: PracticeSection | None = None
        if stages:
            practice = assemble({a: wait_stage()[0] for a, wait_stage in stages.items()}, options.practice)
            timing["practitioner's stage done"] = time.perf_counter() - t
    timing["fits (wall)"] = time.perf_counter() - t
    timing.update({f"cpu: {kind}": seconds for kind, seconds in runner.cpu.items()})

    sensitivity = None
    if options.target != "sensitivity" and frame["sensitivity"].notna().any():
        t = time.perf_counter()
        sensitivity = analyse_sensitivity(dataset, frame, out, options, skipped)
        timing["sensitivity"] = time.perf_counter() - t
    testbeds = compare_testbeds(
        frame, y, options.target, out, n_boot=options.n_boot, permutations=options.permutations, seed=options.seed
    )
    references = None
    if options.target == "transfer_ratio":
        references = {f"{t}/{e}": v for (t, e), v in sorted(reference_returns(frame).items())}
    summary = Summary(
        dataset=describe_datasets(dataset),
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
            repeats=options.repeats,
            forest_repeats=options.forest_repeats,
            permutations=options.permutations,
            null_permutations=options.null_permutations,
            alpha=options.alpha,
            include_validation=options.include_validation,
            pessimism=options.pessimism,
            region_share=options.region_share,
            budget=options.budget,
        ),
        surrogates=[r.score for r in results],
        rankings={r.score.scope: r.ranking for r in results},
        interactions={r.score.scope: r.interactions for r in results if r.interactions is not None},
        lr_gamma_grid={
            a: lr_gamma_grid(frame[frame["algorithm"] == a], y[frame["algorithm"] == a], ranges)
            for a in algorithms_in(frame)
            if {"learning_rate", "gamma"} <= set(ranges := reference_ranges(a, spaces[a]))
        },
        selections=[s for r in results for s in r.selections],
        skipped=skipped,
        sensitivity=sensitivity,
        testbeds=testbeds,
        methods=METHODS,
        spaces=space_record(spaces),
        space_source=space_source,
        failures=failures,
        practice=practice,
        learning=learning_section(dataset, frame, budgets, fitted, options, spaces),
    )
    timing["analysis"] = time.perf_counter() - t0
    timing["total"] = time.perf_counter() - t0
    # The workers' clocks above leave out this process's own (preparing, each scope's statistics),
    # which runs beside them.
    timing["cpu: main process"] = time.process_time() - cpu0
    summary = summary.model_copy(update={"timing": {k: round(v, 3) for k, v in timing.items()}})
    write_summary(summary, out)
    return summary


def analyse_sensitivity(
    dataset: Datasets, frame: pd.DataFrame, out: Path, options: AnalysisOptions, skipped: list[Skipped]
) -> SensitivitySection:
    """S(theta) against the gap (:func:`sensitivity_relation`), and a whole analysis of S(theta) in
    ``out/sensitivity/``; what cannot be fitted there goes to ``skipped``."""
    section = sensitivity_relation(frame, out, seed=options.seed)
    sub = replace(
        options,
        target="sensitivity",
        scopes=tuple(k for k in options.scopes if k != "task_direction") or ("pooled",),
        practice=replace(options.practice, enabled=False),  # S(theta) is no target a practitioner tunes for
    )
    try:
        explained = run_analysis(dataset, out / SENSITIVITY_DIR, sub)
    except DatasetError as exc:
        skipped.append(Skipped(what="SHAP analysis of S(theta)", why=str(exc)))
        return section
    return section.model_copy(update={"surrogates": explained.surrogates, "rankings": explained.rankings})
