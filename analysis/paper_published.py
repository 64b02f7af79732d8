"""The paper's own published results, imported and analysed: the figures and numbers the README quotes.

    python analysis/paper_published.py [--data ../shared/data/shap-rlrobo] [--out runs/paper-published]

Reads the SHAP-RLROBO per-seed CSVs (9,600 rows), imports them into our dataset schema, analyses
them for the paper's target (the gap) and for the transfer ratio with the default options, and
writes ``analysis/results/paper_published.md``: whether each surrogate can be trusted (repeated grouped CV
against its baselines, the paper's own surrogates scored out of sample among them, the
permutation test, the seed ceiling), the rankings against their permutation nulls, the selected
configurations with their near-optimal regions, and whether the paper's four patterns survive, each
claim checked against the numbers. Reports and figures go under ``--out``. Every number in the
markdown comes from the ``summary.json`` (and ``shap/*.parquet``) of that run; rerun this script
to regenerate it.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from shaprl_ray.analysis.claims import (
    BOOTSTRAP,
    Agreement,
    Claim,
    Direction,
    Effect,
    InteractionRank,
    Rank,
    Selected,
    Sensitivity,
    judge_claims,
)
from shaprl_ray.analysis.options import AnalysisOptions
from shaprl_ray.analysis.pipeline import load
from shaprl_ray.analysis.pipeline import run_analysis as analyse
from shaprl_ray.analysis.summary import ClaimRecord, RankingEntry, Summary, write_summary
from shaprl_ray.errors import ShaprlError
from shaprl_ray.report.findings import permutation_p
from shaprl_ray.report.markdown import readme_tables
from shaprl_ray.report.page import render_report
from shaprl_ray.store.importers import import_shap_rlrobo, published_data
from shaprl_ray.vocab import ALGORITHMS, HYPERPARAMETERS, TASKS

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
DEFAULT_DATA = published_data(HERE.parent)
TARGETS = ("gap", "transfer_ratio")

# The paper's Pattern 1 (section 5), claim by claim: (algorithm, hyperparameter, sign of its effect
# on the gap as its value grows: -1 lowers the gap, +1 raises it).
PATTERN1 = [
    ("PPO", "learning_rate", -1, "higher values promote better generalization"),
    ("PPO", "gamma", +1, "higher gamma leads to overfitting"),
    ("PPO", "clip_range", +1, "larger clip ranges ... elevated Shapley values"),
    ("A2C", "learning_rate", -1, "higher learning rates ... improve generalizability"),
    ("A2C", "gamma", +1, "lower gamma improve[s] generalizability"),
    ("DDPG", "learning_rate", -1, "lower learning rates hurt generalizability"),
    ("DDPG", "gamma", +1, "lower gamma improves it"),
    ("SAC", "gamma", +1, "gamma is most critical, with lower values reducing gaps"),
]
# The paper's Pattern 2 interactions (its Figure 3 values).
PATTERN2 = [
    ("DDPG", "learning_rate", "gamma"),
    ("PPO", "learning_rate", "clip_range"),
    ("SAC", "learning_rate", "ent_coef"),
    ("SAC", "gamma", "ent_coef"),
]


def _f(v: float | None, digits: int = 3) -> str:
    """A score to ``digits`` decimals; n/a where it could not be measured."""
    return "n/a" if v is None else f"{v:.{digits}f}"


def _sig(v: float | None) -> str:
    """A value to 3 significant digits; n/a where it could not be measured."""
    return "n/a" if v is None else f"{v:.3g}"


def _p(v: float | None) -> str:
    """An analytic p-value (a t-test's), to 2 significant digits."""
    return "n/a" if v is None else (f"{v:.2g}" if v >= 1e-4 else "<1e-4")


def _g(v: float) -> str:
    """A hyperparameter value: integers as integers, the rest to 3 significant digits."""
    return f"{int(v):,}" if float(v).is_integer() else f"{v:.3g}"


def in_sample_ceilings(dataset: Path, target: str, summary: Summary) -> dict[str, float]:
    """The ceiling as shaprl-ray 0.1 computed it, ``1 - SS_within / SS_total``, per scope (for comparison)."""
    frame, y, _, _ = load(dataset, target)
    out = {}
    for s in summary.surrogates:
        if s.scope_type == "pooled":
            mask = np.ones(len(frame), bool)
        elif s.scope_type == "algorithm":
            mask = (frame["algorithm"] == s.scope).to_numpy()
        else:
            task, direction = s.scope.split("/")
            mask = ((frame["task"] == task) & (frame["direction"] == direction)).to_numpy()
        v, g = pd.Series(y[mask].to_numpy()), frame.loc[mask, "config_id"].to_numpy()
        within = float(((v - v.groupby(g).transform("mean")) ** 2).sum())
        out[s.scope] = 1 - within / float(((v - v.mean()) ** 2).sum())
    return out


def scores_table(summary: Summary, old_ceiling: dict[str, float]) -> list[str]:
    lines = [
        "| scope | rows | CatBoost CV R^2 (SD over repeats) | 95% low | permutation p | seed ceiling (0.1's in-sample) "
        "| share of ceiling (the hyperparameters' own) | context mean R^2 | hyperparameters add | RF, same features "
        "| the paper's surrogate "
        "| CatBoost vs the paper's | informative |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for s in summary.surrogates:
        versus = s.comparisons.get("paper_rf")
        lines.append(
            f"| {s.scope} | {s.n_rows} | {_f(s.cv_r2)} ({_f(s.cv_r2_sd)}) | {_f(s.cv_r2_low)} "
            f"| {permutation_p(s.p_permutation, s.permutation_exceed, s.permutations)} "
            f"| {_f(s.r2_ceiling)} ({_f(old_ceiling.get(s.scope))}) "
            f"| {_f(s.ceiling_share, 2)} ({_f(s.hp_ceiling_share, 2)}) | {_f(s.context_cv_r2)} "
            f"| {_f(s.hp_gain_r2)} | {_f(s.rf_same_cv_r2)} | {_f(s.paper_rf_cv_r2)} "
            f"| {versus.verdict if versus else 'n/a'} ({_f(versus.diff if versus else None)}) "
            f"| {'yes' if s.informative else 'NO'} |"
        )
    return lines


def headline(summary: Summary) -> list[str]:
    """The findings in words, every number from the summary: ceilings, the paper's surrogates, the nulls."""
    scores = summary.surrogates
    by_type = {t: [s for s in scores if s.scope_type == t] for t in ("pooled", "algorithm", "task_direction")}
    paper = ", ".join(f"{s.scope} {_f(s.paper_rf_cv_r2)}" for s in by_type["algorithm"])
    pooled = by_type["pooled"][0] if by_type["pooled"] else None
    verdicts = [s.comparisons["paper_rf"].verdict for s in scores if "paper_rf" in s.comparisons]
    shares = [s.ceiling_share for s in scores if s.ceiling_share is not None and s.informative]
    own = [s.hp_ceiling_share for s in scores if s.hp_ceiling_share is not None and s.informative]
    trusted = [s.scope for s in scores if not s.informative]
    noise = [
        f"{scope} {r.feature}"
        for scope, ranking in summary.rankings.items()
        if "/" not in scope
        for r in ranking
        if r.significant is False and r.feature in HYPERPARAMETERS
    ]
    ceilings = ", ".join(f"{s.scope} {_f(s.r2_ceiling)}" for s in scores[:5])
    lines = [
        f"- **The paper's own surrogates, scored out of sample** on the same grouped folds: its per-algorithm "
        f"forests (Pattern 1: four hyperparameters, no task or direction) reach a CV R^2 of {paper}"
        + (f"; its Pattern-4 forest on seed means, {_f(pooled.paper_rf_cv_r2)} pooled" if pooled else "")
        + f". CatBoost with the task and direction is better in {verdicts.count('better')} of {len(verdicts)} "
        f"scopes, comparable in {verdicts.count('comparable')}, worse in {verdicts.count('worse')}.",
        f"- **Seed ceiling** (intraclass correlation): {ceilings}; "
        + (
            f"the informative surrogates reach {_f(min(shares), 2)} to {_f(max(shares), 2)} of it, the "
            f"context means included; the hyperparameters alone, {_f(min(own), 2)} to {_f(max(own), 2)} of what "
            "the context means leave to explain."
            if shares
            else "no surrogate is informative."
        ),
        "- **Not informative** (the permutation test or the interval's lower end): "
        + (", ".join(trusted) if trusted else "none")
        + ".",
        "- **Hyperparameters whose permutation costs no significant accuracy on held-out configurations** "
        "(pooled and per algorithm, Holm): " + (", ".join(noise) if noise else "none") + ".",
    ]
    return lines


def _entry(r: RankingEntry) -> str:
    mark = "" if r.significant else " (n.s.)"
    return (
        f"{r.feature} {_sig(r.mean_abs_shap)} [{_sig(r.ci_low)}, {_sig(r.ci_high)}] "
        f"vs null {_sig(r.null_mean_abs_shap)} (p {permutation_p(r.p_null, r.null_exceed, r.null_draws)}), "
        f"held-out p {_p(r.p_heldout)}{mark}"
    )


def rankings_table(summary: Summary) -> list[str]:
    lines = [
        "| scope | feature: mean abs SHAP [95% CI] vs its permutation null (p, exceedances of refits), held-out "
        "permutation importance's p over configurations (n.s.: not significant, Holm) |",
        "|---|---|",
    ]
    for scope, ranking in summary.rankings.items():
        if "/" in scope:
            continue
        lines.append(f"| {scope} | {'; '.join(_entry(r) for r in ranking)} |")
    return lines


def selections_table(summary: Summary) -> list[str]:
    lines = [
        "| scope | goal | algorithm | configuration | predicted (fold SD) | pins down | J_source, J_target "
        "(source percentile) | nearest measured |",
        "|---|---|---|---|---:|---|---|---:|",
    ]
    for s in summary.selections:
        config = ", ".join(f"{k}={_g(v)}" for k, v in s.config.items())
        measured = [c.measured for c in s.closest if c.measured is not None]
        mean = sum(measured) / len(measured) if measured else None
        pinned = ", ".join(
            f"{r.hyperparameter} {_g(r.low)}-{_g(r.high)}" if not r.values else f"{r.hyperparameter} {r.values}"
            for r in s.region
            if r.constrained
        )
        lines.append(
            f"| {s.scope} | {s.goal} | {s.algorithm} | {config} | {_f(s.predicted, 2)} ({_f(s.predicted_sd, 2)}) "
            f"| {pinned or 'nothing'} | {_sig(s.j_source)}, {_sig(s.j_target)} ({_f(s.j_source_percentile, 2)}) "
            f"| {_f(mean, 2)} |"
        )
    return lines


def paper_claims(summary: Summary) -> list[Claim]:
    """The paper's patterns (gap target), claim by claim, as :mod:`~shaprl_ray.analysis.claims` judges
    them; the task claims over the tasks whose both directions ``summary`` analysed."""
    claims: list[Claim] = [Direction("1", f"{a}: {f}: {text}", a, f, sign) for a, f, sign, text in PATTERN1]
    claims += [
        Rank("1", "PPO: learning rate is most influential", "PPO", "learning_rate"),
        Rank("1", "SAC: gamma is most critical", "SAC", "gamma"),
        Rank("1", "SAC: learning rate third", "SAC", "learning_rate", 3, 3),
        Sensitivity(
            "1",
            "A2C has the lowest hyperparameter sensitivity (R^2 the hyperparameters add)",
            {a: (a,) for a in ALGORITHMS},
            "A2C",
            highest=False,
        ),
    ]
    claims += [
        Effect("1", f"{a}: {f} has a 'bidirectional' / 'ambiguous' effect", a, f)
        for a in ("A2C", "SAC")
        for f in ("gae_lambda", "vf_coef", "tau", "ent_coef")
    ]
    claims += [
        InteractionRank("2", f"{a}: {i} x {j} is a strong interaction (top half of the pairs)", a, (i, j), 1, 3)
        for a, i, j in PATTERN2
    ]
    scopes = {s.scope for s in summary.surrogates}
    tasks = {t: (f"{t}/mj2pb", f"{t}/pb2mj") for t in TASKS if {f"{t}/mj2pb", f"{t}/pb2mj"} <= scopes}
    claims += [
        Sensitivity("3", "HalfCheetah is the most sensitive to hyperparameters", tasks, "HalfCheetah"),
        Sensitivity("3", "InvertedPendulum is the most stable (least sensitive)", tasks, "InvertedPendulum", False),
    ]
    claims += [
        Agreement("3", f"{t}: both directions show similar {f} patterns", pair, f)
        for f in ("learning_rate", "gamma")
        for t, pair in tasks.items()
    ]
    claims += [
        Selected("4", "best: A2C (high learning rate, low gamma)", "best", "A2C"),
        Selected("4", "worst: SAC (high gamma, low learning rate)", "worst", "SAC"),
    ]
    return claims


def _claim_p(c: ClaimRecord) -> str:
    if c.method == BOOTSTRAP and c.kind != "direction":
        return f"p {permutation_p(c.p, c.exceed, c.draws)}"
    if c.kind == "direction":
        boot, held = c.parts.get("p_bootstrap"), c.parts.get("p_heldout")
        return f"p {_p(c.p)} (sign: {permutation_p(boot, c.exceed, c.draws)}; held-out {_p(held)})"
    return f"p {_p(c.p)}"


def _shape(summary: Summary, goal: str) -> str:
    """The pooled selection's learning rate and gamma region for ``goal`` (the paper's 'shape')."""
    sel = next((s for s in summary.selections if s.scope == "pooled" and s.goal == goal), None)
    if sel is None:
        return ""
    ranges = "; ".join(
        f"{r.hyperparameter} {_g(r.low)}-{_g(r.high)}{'' if r.constrained else ' (not pinned)'}"
        for r in sel.region
        if r.hyperparameter in ("learning_rate", "gamma")
    )
    return f"; pooled pick {sel.algorithm}: {ranges}; source-return percentile {_f(sel.j_source_percentile, 2)}"


def claims_table(summary: Summary) -> list[str]:
    """Each claim of the summary's ``claims`` with its interval, p and Holm-adjusted p, and its verdict."""
    section = summary.claims
    if section is None:
        return ["No claims were judged."]
    lines = [
        f"Each claim's statistic is positive when it holds; its 95% interval comes from {section.draws} bootstrap "
        "resamples of the configurations (all seeds of one together; no refits), its p is the share of resamples at "
        "or below 0, (1 + k) / (B + 1). A direction claim also needs its hyperparameter to matter on held-out "
        "configurations (the larger of the two p); an effect claim is the held-out permutation test (t over the fold "
        "models), a selection claim the fold models' jackknife. One Holm adjustment runs across all "
        f"{len(section.claims)} claims at {section.alpha}. A claim not shown names the smallest value of its "
        "statistic it would have found (80% power at the first Holm threshold, "
        f"{section.alpha}/{len(section.claims)}).",
        "",
        "| pattern | the paper says | statistic: estimate [95% interval] | here | verdict |",
        "|---|---|---|---|---|",
    ]
    for c in section.claims:
        interval = f"{_sig(c.estimate)} [{_sig(c.low)}, {_sig(c.high)}]"
        if c.rank_low is not None:
            interval += f", rank [{_f(c.rank_low, 0)}, {_f(c.rank_high, 0)}]"
        parts = ", ".join(f"{k} {_sig(v)}" for k, v in c.parts.items() if not k.startswith("p_"))
        if c.kind == "selection":
            parts += _shape(summary, c.goal)
        held = f"Holm p {_p(c.p_adjusted)}"
        verdict = {
            "holds": f"holds ({held})",
            "does not hold": f"does not hold (interval at or below 0; {held})",
        }.get(c.verdict, f"not shown ({held}; {_sig(c.detectable)} would have been found)")
        lines.append(
            f"| {c.pattern} | {c.claim} | {c.statistic}: {interval} | {parts}{'; ' if parts else ''}{_claim_p(c)} "
            f"| {verdict} |"
        )
    return lines


def practice_section(summary: Summary) -> list[str]:
    """The practitioner's questions from the summary's ``practice``: the tunability table per
    algorithm with its intervals, the leave-one-task-out scores and Kendall's W, the conformal widths."""
    practice = summary.practice
    if practice is None:
        return ["The practitioner's stage did not run (`--no-practice`, or no algorithm scope)."]
    settings = practice.settings
    return [
        f"From each algorithm's surrogate and its {summary.options.repeats} x {summary.options.folds} fold models; "
        f"{settings.candidates} random-search candidates per coalition of the tunability game, cross-fitted (each "
        "fold model picks, the next of its repeat scores; the gains: their mean, the intervals: their delete-d "
        "jackknife with t quantiles); 'at defaults': SB3's default, or the nearest point of Table 1 where it lies "
        f"outside, as its note says; conformal intervals at {settings.level:.0%} from the out-of-fold residuals "
        "(their coverage is `shaprl validate`'s to measure, on its random-control arms); Kendall's W and the "
        "cross-context rho against "
        f"{settings.permutations} permutations.",
        "",
        *readme_tables(practice, summary.target.label),
    ]


def stage_times(summary: Summary) -> str:
    """The wall time at which each stage of the analysis finished, and its CPU time (from ``timing``)."""
    done = ", ".join(f"{k.removesuffix(' done')} {v:.0f} s" for k, v in summary.timing.items() if k.endswith(" done"))
    cpu = ", ".join(f"{k.removeprefix('cpu: ')} {v:.0f} s" for k, v in summary.timing.items() if k.startswith("cpu: "))
    rest = ", ".join(
        f"{k} {summary.timing[k]:.0f} s" for k in ("prepare", "fits (wall)", "sensitivity") if k in summary.timing
    )
    return f"Wall clock at the end of each scope: {done}. CPU by kind of work: {cpu}. Stages: {rest}."


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    p.add_argument("--data", default=str(DEFAULT_DATA), help="the published data set (holds exp3/)")
    p.add_argument("--out", default="runs/paper-published", help="where the dataset and analyses go")
    p.add_argument("--markdown", default=str(RESULTS / "paper_published.md"), help="the numbers, as markdown")
    args = p.parse_args(argv)
    out = Path(args.out)
    options = AnalysisOptions()
    try:
        if not (out / "dataset" / "results").is_dir():
            import_shap_rlrobo(args.data, out / "dataset")
        md = [
            "# The paper's published results, analysed by shaprl-ray",
            "",
            "Generated by `python analysis/paper_published.py` from the SHAP-RLROBO per-seed results "
            "(9,600 trained policies: 4 algorithms x 4 tasks x 2 directions x 100 configurations x 3 seeds), "
            f"with the default analysis: {options.repeats} x {options.folds}-fold cross-validation grouped by "
            f"configuration, {options.permutations} permutations of the CV score, {options.null_permutations} null "
            f"refits per feature, tests at {options.alpha}. Reports: `{out}/analysis-<target>/report.html`.",
            "",
        ]
        for target in TARGETS:
            start = time.perf_counter()
            where = out / f"analysis-{target}"
            summary = analyse(out / "dataset", where, AnalysisOptions(target=target))
            if target == "gap":
                summary = summary.model_copy(update={"claims": judge_claims(summary, where, paper_claims(summary))})
                write_summary(summary, where)
            render_report(summary, where)
            wall = time.perf_counter() - start
            md += [
                f"## Target: {summary.target.label}",
                "",
                f"{summary.study.n_rows} rows, {summary.study.n_configs} configurations; analysis took "
                f"{wall:.0f} s on this machine ({summary.options.surrogate.threads} worker processes).",
                "",
                *headline(summary),
                "",
                "### Can the surrogates be trusted?",
                "",
                *scores_table(summary, in_sample_ceilings(out / "dataset", target, summary)),
                "",
                "### Rankings against their nulls (pooled and per algorithm)",
                "",
                *rankings_table(summary),
                "",
                "### Selected configurations",
                "",
                *selections_table(summary),
                "",
                "### What tuning buys, whether it holds across tasks, how far off (the practitioner's questions)",
                "",
                *practice_section(summary),
                "",
            ]
            if target == "gap":
                md += ["### Do the paper's four patterns survive?", "", *claims_table(summary), ""]
            print(f"{target}: {len(summary.surrogates)} surrogates in {wall:.0f} s -> {where}/report.html")
            print(f"{target}: {stage_times(summary)}", flush=True)
    except ShaprlError as exc:
        print(f"paper_published.py: error: {exc}", file=sys.stderr)
        return 2
    Path(args.markdown).write_text("\n".join(md) + "\n")
    print(f"numbers: {args.markdown}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
