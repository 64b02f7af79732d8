"""The practitioner's answers as Markdown tables: ``practice.md`` beside the report, and the README's.

:func:`readme_tables` gives the headline tables of ``summary.json``'s ``practice`` section: what
tuning buys per algorithm (beside ``shaprl validate``'s measured SB3 defaults where it trained them,
:func:`at_defaults`), whether it holds across tasks, and how far off the conformal intervals
are, with their coverage where ``shaprl validate`` measured it (:func:`coverage_words`); numbers in
:func:`~shaprl_ray.report.findings.g`'s digits, as on the page.
"""

from __future__ import annotations

import numpy as np

from shaprl_ray.analysis.summary import Estimate, PracticeSection, ValidationReport
from shaprl_ray.analysis.surface import ALL_CONTEXTS
from shaprl_ray.report.findings import g

#: The Markdown tables :func:`~shaprl_ray.report.page.render_practice` writes beside the report.
PRACTICE_MARKDOWN = "practice.md"


def _with_p(value: float | None, p: float | None) -> str:
    """``value (p p)``, or ``n/a`` where too few contexts or configurations left it undefined."""
    if value is None or not np.isfinite(value):
        return "n/a"
    return f"{value:.2f}" + ("" if p is None or not np.isfinite(p) else f" (p {p:.3f})")


def _ci(e: Estimate) -> str:
    return g(e.value) if e.low is None else f"{g(e.value)} [{g(e.low)}, {g(e.high)}]"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"] + [
        "| " + " | ".join(r) + " |" for r in rows
    ]


def worth_tuning(section: PracticeSection) -> dict[str, str]:
    """Per algorithm, the hyperparameter whose tuning alone gains most over all contexts."""
    out = {}
    for t in section.tunability:
        if t.context == ALL_CONTEXTS:
            gains = {h: e.value or 0.0 for h, e in t.single.items()}
            out[t.algorithm] = max(gains, key=gains.__getitem__)
    return out


def coverage_words(validation: ValidationReport | None) -> str:
    """The conformal intervals' coverage where it can fail: ``shaprl validate``'s on its random-control
    arms (configurations drawn like the study's, trained afresh), or where to measure it."""
    if validation is None or validation.control_coverage is None:
        return (
            "Their coverage is measured by `shaprl validate` on its random-control arms (configurations drawn "
            "like the study's, trained afresh); `shaprl report --validation` shows it here."
        )
    level = f" {validation.conformal_level:.0%}" if validation.conformal_level is not None else ""
    return (
        f"Coverage on `shaprl validate`'s random-control arms (configurations drawn like the study's, trained "
        f"afresh; failed seeds at their context's worst): {validation.control_coverage:.0%} of "
        f"{validation.control_n} seed means inside their{level} intervals."
    )


def at_defaults(section: PracticeSection, validation: ValidationReport | None = None) -> dict[str, str]:
    """Per algorithm, the "at defaults" cell: the surrogate's prediction over the contexts (at SB3's
    defaults, or the nearest point of the space where the defaults' note says so) and, where
    ``validation`` trained SB3's defaults (its ``default`` arms), their measured value beside the
    surrogate's prediction in the same contexts. Measured: the mean over the contexts of each arm's
    scored mean (failed seeds at the context's worst, as validate's tests count them)."""
    out = {}
    for t in (t for t in section.tunability if t.context == ALL_CONTEXTS):
        a = t.algorithm
        nearest = any(d.treatment == "nearest" for d in section.defaults.get(a, []))
        predicted = g(t.default_prediction)
        if validation is None:
            out[a] = predicted
            continue
        predicted += " predicted at the nearest point" if nearest else " predicted"
        arms = [x for x in validation.arms if x.arm == "default" and x.algorithm == a and x.scored_mean is not None]
        if not arms:
            out[a] = f"{predicted} (validate trained no SB3-default arm for {a})"
            continue
        measured = float(np.mean([x.scored_mean for x in arms if x.scored_mean is not None]))
        by_context = {r.context: r.default_prediction for r in section.tunability if r.algorithm == a}
        there = [v for v in (by_context.get(x.context) for x in arms) if v is not None]
        failed = sum(x.n_failed for x in arms)
        out[a] = (
            f"{predicted}; {g(measured)} measured at SB3's own (validate's default arm, {len(arms)} context(s)"
            + (f"; predicted there {g(float(np.mean(there)))}" if there else "")
            + (f"; {failed} failed seed(s) at their context's worst" if failed else "")
            + ")"
        )
    return out


def readme_tables(section: PracticeSection, target_label: str, validation: ValidationReport | None = None) -> list[str]:
    """The section's headline tables in Markdown: tunability per algorithm, across tasks, the conformal
    intervals (their coverage from ``validation``, ``shaprl validate``'s report, where there is one)."""
    lines = [
        f"#### What tuning buys from SB3's defaults ({target_label}; mean over the contexts; 95% intervals)",
        "",
    ]
    rows = []
    worth = worth_tuning(section)
    defaults = at_defaults(section, validation)
    for t in (t for t in section.tunability if t.context == ALL_CONTEXTS):
        most = t.single[worth[t.algorithm]].value or 0.0
        # A runner-up whose interval reaches the top's gain is not told apart from it.
        tied = [h for h, e in t.single.items() if h != worth[t.algorithm] and e.high is not None and e.high >= most]
        best = worth[t.algorithm] + (f" (not told apart from {', '.join(tied)})" if tied else "")
        singles = "; ".join(f"{h} {_ci(e)}" for h, e in t.single.items())
        notes = "; ".join(d.note for d in section.defaults[t.algorithm] if d.note)
        rows.append([t.algorithm, defaults[t.algorithm], _ci(t.gain), best, singles, notes or "SB3's own"])
    lines += _table(["algorithm", "at defaults", "tune all", "worth tuning most", "tune one alone", "defaults"], rows)
    lines += ["", "#### Does it hold across tasks?", ""]
    rows = []
    for w in section.concordance:
        a = w.algorithm
        loto = [x.spearman for x in section.loto if x.algorithm == a and x.spearman is not None]
        ref = [x.reference_spearman for x in section.loto if x.algorithm == a and x.reference_spearman is not None]
        lodo = [x.spearman for x in section.lodo if x.algorithm == a and x.spearman is not None]
        top = [x.top_percentile for x in section.loto if x.algorithm == a and x.top_percentile is not None]
        cc = next(c for c in section.cross_context if c.algorithm == a)
        rows.append(
            [
                a,
                f"{np.mean(loto):.2f} ({min(loto):.2f} to {max(loto):.2f})" if loto else "n/a",
                f"{np.mean(ref):.2f}" if ref else "n/a",
                f"{np.mean(top):.2f}" if top else "n/a",
                f"{np.mean(lodo):.2f}" if lodo else "n/a",
                _with_p(w.w, w.p),
                _with_p(cc.mean_spearman, cc.p),
            ]
        )
    header = ["algorithm", "leave-one-task-out rho", "in-context rho", "top pick percentile"]
    lines += _table([*header, "leave-one-direction-out rho", "Kendall's W of importances", "cross-context rho"], rows)
    lines += ["", "#### How far off? Conformal intervals", ""]
    rows = []
    for c in section.conformal:
        widths = [v for v in c.half_width.values() if v is not None]
        rows.append(
            [
                c.scope,
                "seed mean" if c.unit == "config" else "one seed",
                f"{c.level:.0%}",
                f"{np.median(widths):.3g}" if widths else "n/a",
            ]
        )
    lines += _table(["algorithm", "covers", "level", "median half-width"], rows)
    lines += ["", coverage_words(validation)]
    return lines
