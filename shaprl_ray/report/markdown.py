"""The practitioner's answers as Markdown tables: ``practice.md`` beside the report, and the README's.

:func:`readme_tables` gives the headline tables of ``summary.json``'s ``practice`` section: what
tuning buys per algorithm, whether it holds across tasks, and how far off the conformal intervals
are; numbers in :func:`~shaprl_ray.report.findings.g`'s digits, as on the page.
"""

from __future__ import annotations

import numpy as np

from shaprl_ray.analysis.summary import Estimate, PracticeSection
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


def readme_tables(section: PracticeSection, target_label: str) -> list[str]:
    """The section's headline tables in Markdown: tunability per algorithm, across tasks, coverage."""
    lines = [
        f"#### What tuning buys from SB3's defaults ({target_label}; mean over the contexts; 95% intervals)",
        "",
    ]
    rows = []
    worth = worth_tuning(section)
    for t in (t for t in section.tunability if t.context == ALL_CONTEXTS):
        most = t.single[worth[t.algorithm]].value or 0.0
        # A runner-up whose interval reaches the top's gain is not told apart from it.
        tied = [h for h, e in t.single.items() if h != worth[t.algorithm] and e.high is not None and e.high >= most]
        best = worth[t.algorithm] + (f" (not told apart from {', '.join(tied)})" if tied else "")
        singles = "; ".join(f"{h} {_ci(e)}" for h, e in t.single.items())
        notes = "; ".join(d.note for d in section.defaults[t.algorithm] if d.note)
        rows.append([t.algorithm, g(t.default_prediction), _ci(t.gain), best, singles, notes or "SB3's own"])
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
    lines += ["", "#### How far off? Conformal intervals and their coverage on held-out configurations", ""]
    rows = []
    for c in section.conformal:
        widths = [v for v in c.half_width.values() if v is not None]
        cell_coverage = [v for v in c.coverage_by_cell.values() if v is not None]
        lowest = min(cell_coverage) if cell_coverage else None
        rows.append(
            [
                c.scope,
                "seed mean" if c.unit == "config" else "one seed",
                f"{c.level:.0%}",
                f"{c.coverage:.3f}" if c.coverage is not None else "n/a",
                f"{lowest:.2f}" if lowest is not None else "n/a",
                f"{np.median(widths):.3g}" if widths else "n/a",
            ]
        )
    lines += _table(["algorithm", "covers", "level", "held-out coverage", "lowest cell", "median half-width"], rows)
    return lines
