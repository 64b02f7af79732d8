"""``validation.md``: the validation report as a Markdown page, rendered from ``validation.json``.

Computing never calls presenting: :func:`~shaprl_ray.validation.run.run_validation` writes
``validation.json``, and the page is made from that file's contents alone (as ``shaprl report``
makes the analysis's report from ``summary.json``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from shaprl_ray.analysis.summary import ValidationReport, read_validation

REPORT_MD = "validation.md"


def write_markdown(out: str | os.PathLike) -> Path:
    """Render ``<out>/validation.json`` as ``<out>/validation.md``; return the page's path."""
    page = Path(out) / REPORT_MD
    page.write_text(render_markdown(read_validation(out)))
    return page


def _f(value: float | None, spec: str = ".4g") -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def render_markdown(report: ValidationReport) -> str:
    """The validation report as a Markdown page."""
    better = "lower" if report.lower_is_better else "higher"
    lines = [
        f"# Closed-loop validation ({report.target}, {better} is better)",
        "",
        f"Random controls from: {report.space_source}. Seeds per context: "
        + ", ".join(f"{c} {len(s)}" for c, s in report.seeds.items())
        + ". A failed trial counts as its context's worst value.",
    ]
    if report.warnings:
        lines += ["", *[f"- warning: {w}" for w in report.warnings]]
    if not report.complete:
        lines += ["", f"**Incomplete**: {len(report.missing_trials)} planned trial(s) have no row; no verdict."]
        return "\n".join(lines) + "\n"
    alpha = report.verdicts[0].alpha if report.verdicts else None  # one level for every verdict
    lines += [
        "",
        "| scope | goal | algorithm | context | predicted | measured mean | 95% CI | ok/failed | "
        "random beaten | rank | random mean | default | incumbent (recorded) |",
        "|---|---|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for e in report.selections:
        lo, hi = e.ci95
        lines.append(
            f"| {e.scope} | {e.goal} | {e.algorithm} | {e.context} | {_f(e.predicted)} | {_f(e.measured_mean)} | "
            f"[{_f(lo)}, {_f(hi)}] | {e.n_ok}/{e.n_failed} | {_f(e.share_of_random_beaten, '.0%')} of "
            f"{e.n_controls} | {_f(e.rank, '.1f')} | {_f(e.control_mean)} | {_f(e.default_mean)} | "
            f"{_f(e.incumbent_mean)} ({_f(e.incumbent_recorded)}) |"
        )
    if report.control_coverage is not None:
        lines += [
            "",
            f"Conformal intervals of the analysis ({_f(report.conformal_level, '.0%')} nominal), on the random "
            f"controls (drawn like the study's configurations, failed seeds scored as the context's worst): "
            f"{_f(report.control_coverage, '.0%')} of {report.control_n} lie inside.",
        ]
    if report.conformal_coverage is not None:
        lines += [
            "",
            f"At the selections, chosen for their predictions (where conformal promises nothing): "
            f"{_f(report.conformal_coverage, '.0%')} of {report.conformal_n} measured means lie inside.",
        ]
    lines += [
        "",
        f"Verdicts: one-sided, Holm-adjusted across the {len(report.verdicts)} verdicts at {_f(alpha, 'g')}.",
        "",
        "| scope | goal | against | contexts | statistic | test | null | p | p (Holm) | verdict |",
        "|---|---|---|---:|---:|---|---|---:|---:|---|",
    ]
    for v in report.verdicts:
        if v.as_predicted is None:
            verdict = "not testable"
        else:
            verdict = ("as predicted: " if v.as_predicted else "not shown: ") + v.hypothesis
        null = v.null + (f" ({v.permutations} draws, seed {v.permutation_seed})" if v.null == "monte carlo" else "")
        lines.append(
            f"| {v.scope} | {v.goal} | {v.comparison} | {v.contexts} | {_f(v.statistic, '.3f')} | {v.test} | "
            f"{null} | {_f(v.p_value, '.3g')} | {_f(v.p_holm, '.3g')} | {verdict} |"
        )
    rates = ", ".join(f"{k} {_f(v, '.0%')}" for k, v in sorted(report.failure_rates.items()))
    lines += ["", f"Failed trials per arm: {rates}."]
    return "\n".join(lines) + "\n"
