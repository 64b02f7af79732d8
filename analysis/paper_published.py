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
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from shaprl_ray.analysis.multiple_testing import holm_adjusted
from shaprl_ray.analysis.options import AnalysisOptions
from shaprl_ray.analysis.pipeline import load
from shaprl_ray.analysis.pipeline import run_analysis as analyse
from shaprl_ray.analysis.summary import RankingEntry, Summary, scope_file
from shaprl_ray.errors import ShaprlError
from shaprl_ray.report.findings import permutation_p
from shaprl_ray.report.markdown import readme_tables
from shaprl_ray.report.page import render_report
from shaprl_ray.store.importers import import_shap_rlrobo
from shaprl_ray.vocab import ALGORITHMS, HYPERPARAMETERS

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
DEFAULT_DATA = HERE.parent.parent / "shared" / "data" / "shap-rlrobo"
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


#: Bootstrap resamples of the configurations behind each claim's interval and p.
CLAIM_DRAWS = 999


@dataclass(frozen=True)
class Direction:
    """Spearman's rho between a feature's value and its SHAP value in a scope (the sign of its
    effect), with its bootstrap over configurations."""

    rho: float
    low: float
    high: float
    """The 95% percentile interval over ``CLAIM_DRAWS`` resamples of the configurations."""
    se: float
    draws: np.ndarray

    def p(self, sign: int) -> float:
        """One-sided bootstrap p of the claimed sign: resamples on the other side of 0, (1 + k) / (B + 1)."""
        return float((1 + int((self.draws * sign <= 0).sum())) / (len(self.draws) + 1))

    def detectable(self) -> float:
        """The smallest |rho| a two-sided test at 0.05 would find with 80% power: (1.96 + 0.84) SE."""
        return 2.8 * self.se


def _direction(out: Path, scope: str, feature: str) -> Direction | None:
    """:class:`Direction` of ``feature`` in ``scope`` (None where its SHAP values are missing)."""
    path = out / "shap" / f"{scope_file(scope)}.parquet"
    if not path.is_file():
        return None
    frame = pd.read_parquet(path, columns=["config_id", f"x:{feature}", f"shap:{feature}"]).dropna()
    if len(frame) < 3 or frame[f"x:{feature}"].nunique() < 2:
        return None
    x, v = frame[f"x:{feature}"].to_numpy(), frame[f"shap:{feature}"].to_numpy()
    rho = float(stats.spearmanr(x, v)[0])
    labels, config = np.unique(frame["config_id"].to_numpy(), return_inverse=True)
    rows_of = [np.flatnonzero(config == c) for c in range(len(labels))]
    rng = np.random.default_rng(0)
    draws = np.empty(CLAIM_DRAWS)
    for b in range(CLAIM_DRAWS):
        idx = np.concatenate([rows_of[c] for c in rng.integers(0, len(labels), len(labels))])
        draws[b] = stats.spearmanr(x[idx], v[idx])[0]
    draws = np.nan_to_num(draws)
    low, high = np.percentile(draws, [2.5, 97.5])
    return Direction(rho, float(low), float(high), float(draws.std(ddof=1)), draws)


def _ranked(summary: Summary, scope: str) -> list[RankingEntry]:
    return [r for r in summary.rankings.get(scope, []) if r.feature in HYPERPARAMETERS]


def _entry_of(summary: Summary, scope: str, feature: str) -> RankingEntry | None:
    return next((r for r in summary.rankings.get(scope, []) if r.feature == feature), None)


Row = tuple[str, str, str, str]


@dataclass
class Claim:
    """A claim whose verdict waits for Holm's adjustment across the claims (:func:`patterns`)."""

    pattern: str
    claim: str
    here: str
    p: float
    """One-sided bootstrap p of the claimed sign."""
    detectable: float
    """The smallest |rho| the bootstrap could have told from 0 (80% power)."""
    matters: bool
    """Whether the feature is significant on held-out configurations."""


def pattern1(summary: Summary, out: Path, claims: list[Claim]) -> list[Row]:
    """Main impacts: each claimed direction (into ``claims``), the claimed orders (with their rank
    intervals), the 'ambiguous' hyperparameters."""
    rows: list[Row] = []
    for algorithm, feature, sign, claim in PATTERN1:
        entry, d = _entry_of(summary, algorithm, feature), _direction(out, algorithm, feature)
        if entry is None or d is None:
            continue
        here = (
            f"mean abs SHAP {_sig(entry.mean_abs_shap)} (null {_sig(entry.null_mean_abs_shap)}, held-out p "
            f"{_p(entry.p_heldout)}), rho(value, SHAP) {d.rho:+.2f} [{d.low:+.2f}, {d.high:+.2f}]"
        )
        claims.append(
            Claim("1", f"{algorithm}: {feature}: {claim}", here, d.p(sign), d.detectable(), bool(entry.significant))
        )
    if ppo := _ranked(summary, "PPO"):
        top = ppo[0]
        # first surely: no other hyperparameter's rank interval reaches its own
        sure = all(
            o.rank_ci_low is not None and top.rank_ci_high is not None and o.rank_ci_low > top.rank_ci_high
            for o in ppo[1:]
        )
        verdict = ("holds" if sure else "first, not surely") if top.feature == "learning_rate" else "does not hold"
        here = f"first: {top.feature}, rank interval [{_f(top.rank_ci_low, 0)}, {_f(top.rank_ci_high, 0)}]"
        rows.append(("1", "PPO: learning rate is most influential", here, verdict))
    if sac := [r.feature for r in _ranked(summary, "SAC")]:
        verdict = "holds" if sac[0] == "gamma" and sac.index("learning_rate") == 2 else "does not hold"
        rows.append(("1", "SAC: gamma most critical, learning rate third", f"order: {', '.join(sac)}", verdict))
    gains = {
        a: s.hp_gain_r2 for a in ALGORITHMS if (s := summary.surrogate(a)) is not None and s.hp_gain_r2 is not None
    }
    if gains:
        verdict = "holds" if min(gains, key=lambda a: gains[a]) == "A2C" else "does not hold"
        claim = "A2C has the lowest hyperparameter sensitivity (R^2 the hyperparameters add, scale-free)"
        rows.append(("1", claim, ", ".join(f"{a} {_f(g)}" for a, g in gains.items()), verdict))
    for algorithm, feature in [(a, f) for a in ("A2C", "SAC") for f in ("gae_lambda", "vf_coef", "tau", "ent_coef")]:
        if (entry := _entry_of(summary, algorithm, feature)) is not None:
            here = (
                f"mean abs SHAP {_sig(entry.mean_abs_shap)} vs null {_sig(entry.null_mean_abs_shap)}, "
                f"held-out p {_p(entry.p_heldout)}"
            )
            verdict = (
                "an effect"
                if entry.significant
                else f"not shown (held-out p {_p(entry.p_heldout)}; an increase of "
                f"{_sig(None if entry.heldout_se is None else 2.8 * entry.heldout_se)} would have been found)"
            )
            rows.append(("1", f"{algorithm}: {feature} has a 'bidirectional' / 'ambiguous' effect", here, verdict))
    return rows


def pattern2(summary: Summary) -> list[Row]:
    """Interactions: where each claimed pair ranks among the hyperparameter pairs (no null: descriptive)."""
    rows: list[Row] = []
    for algorithm, a, b in PATTERN2:
        inter = summary.interactions.get(algorithm)
        if inter is None:
            continue
        pairs = sorted(
            (p for p in inter.pairs if p.feature_i in HYPERPARAMETERS and p.feature_j in HYPERPARAMETERS),
            key=lambda p: -(p.mean_abs or 0),
        )
        rank = next((i for i, p in enumerate(pairs) if {p.feature_i, p.feature_j} == {a, b}), None)
        if rank is None:
            continue
        here = (
            f"mean abs interaction {_sig(pairs[rank].mean_abs)}, rank {rank + 1} of {len(pairs)} hyperparameter pairs"
        )
        rows.append(("2", f"{algorithm}: {a} x {b} is a strong interaction", here, "descriptive (no null)"))
    return rows


def pattern3(summary: Summary, out: Path) -> list[Row]:
    """Task and direction: which context the hyperparameters explain most, and whether both directions agree."""
    contexts = [s for s in summary.surrogates if s.scope_type == "task_direction"]
    if not contexts:
        return []
    ordered = sorted(contexts, key=lambda s: -(s.hp_gain_r2 if s.hp_gain_r2 is not None else -np.inf))
    here = ", ".join(f"{s.scope} {_f(s.hp_gain_r2)}{'' if s.informative else ' (not informative)'}" for s in ordered)
    verdict = ("holds" if ordered[0].scope.startswith("HalfCheetah/") else "does not hold") + (
        " (point estimates; R^2 gains carry no interval here)"
    )
    claim = "HalfCheetah is the most sensitive to hyperparameters, InvertedPendulum stable (R^2 they add)"
    rows: list[Row] = [("3", claim, here, verdict)]
    tasks = sorted({s.scope.split("/")[0] for s in contexts})
    for feature in ("learning_rate", "gamma"):
        signs = {task: [_direction(out, f"{task}/{d}", feature) for d in ("mj2pb", "pb2mj")] for task in tasks}
        pairs = {task: (a, b) for task, (a, b) in signs.items() if a is not None and b is not None}
        here = "rho(value, SHAP) mj2pb/pb2mj [95% intervals]: " + ", ".join(
            f"{t} {a.rho:+.2f} [{a.low:+.2f}, {a.high:+.2f}]/{b.rho:+.2f} [{b.low:+.2f}, {b.high:+.2f}]"
            for t, (a, b) in pairs.items()
        )
        disagree = [t for t, (a, b) in pairs.items() if (a.low > 0 and b.high < 0) or (a.high < 0 and b.low > 0)]
        same = all(np.sign(a.rho) == np.sign(b.rho) for a, b in pairs.values())
        if disagree:
            verdict = f"does not hold in {', '.join(disagree)} (intervals on opposite sides)"
        else:
            verdict = "holds (same sign)" if same else "not contradicted (no pair of intervals on opposite sides)"
        rows.append(("3", f"both directions show similar {feature} patterns", here, verdict))
    return rows


def pattern4(summary: Summary) -> list[Row]:
    """Selection: the pooled best and worst against the paper's A2C and SAC, and what their regions pin down."""
    rows: list[Row] = []
    claims = (("best", "A2C", "high learning rate, low gamma"), ("worst", "SAC", "high gamma, low learning rate"))
    for goal, algorithm, claim in claims:
        sel = next((s for s in summary.selections if s.scope == "pooled" and s.goal == goal), None)
        if sel is None:
            continue
        region = {r.hyperparameter: r for r in sel.region}
        ranges = "; ".join(
            f"{h} {_g(r.low)}-{_g(r.high)}{'' if r.constrained else ' (not pinned)'}"
            for h, r in region.items()
            if h in ("learning_rate", "gamma")
        )
        here = (
            f"{sel.algorithm}, predicted {_f(sel.predicted, 1)} (fold SD {_f(sel.predicted_sd, 1)}); {ranges}; "
            f"source-return percentile {_f(sel.j_source_percentile, 2)}"
        )
        lr, gamma = region.get("learning_rate"), region.get("gamma")
        # The geometric middle of Table 1's ranges: 1e-3 for the learning rate, ~0.894 for gamma.
        if lr is None or gamma is None:
            shape = False
        elif goal == "best":
            shape = lr.constrained and lr.low >= 1e-3 and gamma.constrained and gamma.high <= 0.894
        else:
            shape = lr.constrained and lr.high <= 1e-3 and gamma.constrained and gamma.low >= 0.894
        verdict = ("same algorithm" if sel.algorithm == algorithm else "another algorithm") + (
            ", same shape" if shape else ", not that shape"
        )
        rows.append(("4", f"{goal}: {algorithm}, {claim}", here, verdict))
    return rows


def patterns(summary: Summary, out: Path) -> list[str]:
    """Each of the paper's claims (gap target) against the numbers; the direction claims with their
    bootstrap intervals and Holm-adjusted p across them."""
    claims: list[Claim] = []
    rows = [*pattern1(summary, out, claims), *pattern2(summary), *pattern3(summary, out), *pattern4(summary)]
    adjusted = holm_adjusted([c.p for c in claims])
    alpha = summary.options.alpha
    decided: list[Row] = []
    for c, p in zip(claims, adjusted, strict=True):
        assert p is not None
        if not c.matters:
            verdict = f"not shown: not significant on held-out configurations (|rho| >= {c.detectable:.2f} detectable)"
        elif p <= alpha:
            verdict = f"holds (Holm p {_p(p)})"
        elif c.p > 0.5:
            verdict = f"does not hold (sign; Holm p of the claimed sign {_p(p)})"
        else:
            verdict = f"not shown (Holm p {_p(p)}; |rho| >= {c.detectable:.2f} detectable)"
        decided.append((c.pattern, c.claim, c.here, verdict))
    return [
        f"Direction claims: rho with its 95% interval over {CLAIM_DRAWS} bootstrap resamples of the configurations; "
        f"the p of the claimed sign is the share of resamples on the other side, Holm-adjusted across the "
        f"{len(claims)} direction claims; a claim not shown names the smallest |rho| it could have detected.",
        "",
        "| pattern | the paper says | here | verdict |",
        "|---|---|---|---|",
        *(f"| {' | '.join(r)} |" for r in [*decided, *rows]),
    ]


def practice_section(summary: Summary) -> list[str]:
    """The practitioner's questions from the summary's ``practice``: the tunability table per
    algorithm with its intervals, the leave-one-task-out scores and Kendall's W, the conformal coverage."""
    practice = summary.practice
    if practice is None:
        return ["The practitioner's stage did not run (`--no-practice`, or no algorithm scope)."]
    settings = practice.settings
    return [
        f"From each algorithm's surrogate and its first repeat's {summary.options.folds} fold models (the intervals: "
        f"their delete-d jackknife); {settings.candidates} random-search candidates per coalition of the "
        f"tunability game; conformal intervals at {settings.level:.0%} from the out-of-fold residuals, their "
        "coverage on held-out configuration folds; Kendall's W and the cross-context rho against "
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
                md += ["### Do the paper's four patterns survive?", "", *patterns(summary, where), ""]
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
