"""The report's page: one self-contained ``report.html`` of an analysis folder.

The page is the Jinja2 template ``templates/report.html.j2``, fed by the typed summary
(:class:`~shaprl_ray.analysis.summary.Summary`) and the figures :mod:`~shaprl_ray.report.figures`
draws from it and from the saved SHAP values (``shap/*.parquet``), so ``shaprl report <dir>``
re-renders without refitting. Every figure is embedded as a base64 PNG with alt text, next to the
cross-validated scores of the surrogate it explains. The practitioner's sections are a fragment of
their own (template ``templates/practice.html.j2``, :func:`render_practice`) with Plotly's bundle
inlined once, so the page stays one file that opens offline. Both templates share one Jinja
environment (:func:`environment`) and its number filters.
"""

from __future__ import annotations

import os
import shlex
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import jinja2
import markupsafe

from shaprl_ray.analysis.pooling import NOT_A_TWIN, UNKNOWN
from shaprl_ray.analysis.summary import (
    SENSITIVITY_DIR,
    SUMMARY_FILE,
    PracticeSection,
    Summary,
    ValidationReport,
    read_summary,
    read_validation,
    scope_file,
)
from shaprl_ray.analysis.surface import ALL_CONTEXTS
from shaprl_ray.common import TRACKED_LIBRARIES
from shaprl_ray.report.figures import Figure, draw
from shaprl_ray.report.findings import QUESTIONS, findings, fmt, g, hp_value, interval, permutation_p, trust, unit
from shaprl_ray.report.interactive import FILTER_SCRIPT, figure_divs, plotly_script
from shaprl_ray.report.learning import draw_learning
from shaprl_ray.report.markdown import PRACTICE_MARKDOWN, at_defaults, coverage_words, readme_tables, worth_tuning
from shaprl_ray.vocab import HYPERPARAMETERS, ordered_algorithms

REPORT_FILE = "report.html"
SENSITIVITY_REPORT = f"{SENSITIVITY_DIR}/{REPORT_FILE}"


# --- words ------------------------------------------------------------------------------------------
NOT_RECORDED = "not recorded"


def _join(values: list[Any]) -> str:
    return ", ".join(fmt(v) for v in values) if values else NOT_RECORDED


def describe_testbed(summary: Summary) -> tuple[str, str]:
    """The testbed and the twin's physics version, in words (from the pooled ``twin_version`` labels:
    ``n/a`` for rows of the paper's testbed, ``unknown`` for twin rows that do not record one)."""
    labels = summary.study.versions.get("twin_version", [])
    twins = [v for v in labels if v != NOT_A_TWIN]
    version = ", ".join(NOT_RECORDED if v == UNKNOWN else v for v in twins) or "none (no twin rows)"
    testbeds = summary.study.versions.get("testbed", [])
    if set(testbeds) - {"twin", "pybullet-gym"}:  # one the study declared (docs/custom-testbeds.md)
        return f"{', '.join(testbeds)} (declared by the study where not built in)", version
    if twins and NOT_A_TWIN in labels:
        return "both, pooled with the testbed as a feature: twin and pybullet-gym", version
    if twins:
        return "twin (PyBullet twins of the MuJoCo v5 tasks)", version
    if labels:
        return "pybullet-gym (the paper's PyBullet environments)", "none (this testbed uses no twin)"
    return NOT_RECORDED, NOT_RECORDED


#: Where a twin version's measured fidelity is: the datasheet page and the command that measures it.
TWIN_DATASHEET = "its datasheet: docs/twins.md of shaprl-ray, or `shaprl twins` to measure it again"


def provenance_rows(summary: Summary) -> list[tuple[str, str]]:
    """What was run, how and when, as (item, value) rows in words."""
    study = summary.study
    testbed, twin = describe_testbed(summary)
    command = shlex.join(summary.provenance.command) if summary.provenance.command else NOT_RECORDED
    return [
        ("Study", _join(study.studies)),
        ("Dataset", summary.dataset),
        ("Row provenance", _join(study.provenance)),
        ("Testbed", testbed),
        ("Twin physics version", twin if twin.startswith("none") else f"{twin} ({TWIN_DATASHEET})"),
        ("Algorithms", _join(study.algorithms)),
        ("Tasks × directions", f"{_join(study.tasks)} × {_join(study.directions)}"),
        ("Rows (trained policies)", str(study.n_rows)),
        ("Configurations", str(study.n_configs)),
        ("Seeds per configuration (mean)", fmt(study.seeds_per_config)),
        ("Training budget (environment steps)", _join(study.train_steps)),
        ("Evaluation episodes per policy", _join(study.eval_episodes)),
        ("Analysed by shaprl-ray", summary.provenance.shaprl_version or NOT_RECORDED),
        ("Command", command),
        ("When", summary.provenance.created),
    ]


def library_rows(summary: Summary) -> list[tuple[str, str]]:
    """The library versions the rows record, per library (``not recorded`` where none does: imported rows)."""
    return [(dist, _join(summary.study.versions.get(column, []))) for column, dist in TRACKED_LIBRARIES.items()]


def config_words(config: Mapping[str, float | int]) -> str:
    """A configuration as ``name value`` pairs in the report's digits, Table 1's order (a no-break
    space inside a pair: a narrow column wraps between the pairs, never inside one)."""
    order = [h for h in HYPERPARAMETERS if h in config] + [h for h in config if h not in HYPERPARAMETERS]
    return ", ".join(f"{h}\u00a0{hp_value(h, config[h])}" for h in order)


def rank(value: float | None) -> str:
    """A rank or a rank interval's end: whole where it is whole."""
    return fmt(int(value)) if value is not None and float(value).is_integer() else fmt(value)


def breakable(scope: str) -> markupsafe.Markup:
    """A scope's name that may wrap after its slash (``InvertedPendulum/mj2pb`` in a narrow column)."""
    return markupsafe.Markup("/<wbr>").join(scope.split("/"))


def _mean(values: Iterable[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return sum(known) / len(known) if known else None


def environment() -> jinja2.Environment:
    """The Jinja environment of both templates, with the report's number and word filters."""
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("shaprl_ray.report", "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters.update(
        fmt=fmt,
        permutation_p=permutation_p,
        g=g,
        interval=interval,
        hp_value=hp_value,
        rank=rank,
        scope_file=scope_file,
        config_words=config_words,
        breakable=breakable,
        mean=_mean,
    )
    return env


# --- the practitioner's sections ----------------------------------------------------------------------
def _transfer_rows(section: PracticeSection) -> dict[str, dict[str, float | None]]:
    """Per algorithm: mean leave-one-out rhos, Kendall's W and the cross-context rho, with p-values."""
    rows: dict[str, dict[str, float | None]] = {}
    for algorithm in section.defaults:
        w = next((c for c in section.concordance if c.algorithm == algorithm), None)
        cc = next((c for c in section.cross_context if c.algorithm == algorithm), None)
        loto = [x for x in section.loto if x.algorithm == algorithm]
        rows[algorithm] = {
            "loto": _mean(x.spearman for x in loto),
            "reference": _mean(x.reference_spearman for x in loto),
            "lodo": _mean(x.spearman for x in section.lodo if x.algorithm == algorithm),
            "w": w.w if w else None,
            "w_p": w.p if w else None,
            "cross": cc.mean_spearman if cc else None,
            "cross_p": cc.p if cc else None,
        }
    return rows


def render_section(
    section: PracticeSection,
    target_label: str,
    include_plotly: bool = True,
    validation: ValidationReport | None = None,
) -> str:
    """The practitioner's sections as one HTML fragment, figures and filter script included.

    :param include_plotly: inline Plotly's bundle (once per page: pass False if the page has it).
    :param validation: ``shaprl validate``'s report beside the analysis, for its measured SB3 defaults
        and the intervals' coverage on its random controls.
    """
    contexts = list(dict.fromkeys(t.context for t in section.tunability))
    return (
        environment()
        .get_template("practice.html.j2")
        .render(
            section=section,
            target_label=target_label,
            figures=figure_divs(section),
            algorithms=list(section.defaults),
            contexts=[ALL_CONTEXTS, *(c for c in contexts if c != ALL_CONTEXTS)],
            units=list(dict.fromkeys(c.unit for c in section.conformal)),
            worth_tuning=worth_tuning(section),
            at_defaults=at_defaults(section, validation),
            transfer=_transfer_rows(section),
            plotly=plotly_script() if include_plotly else "",
            filter_script=FILTER_SCRIPT,
            all_contexts=ALL_CONTEXTS,
            coverage=coverage_words(validation),
        )
    )


def render_practice(summary: Summary, out: str | os.PathLike, validation: ValidationReport | None = None) -> str:
    """The practitioner's sections of ``summary`` as one HTML fragment (Plotly's bundle inlined once),
    for the report's page; ``""`` where the stage did not run. Writes their headline tables as
    Markdown to ``<out>/practice.md`` beside it.

    :param validation: ``shaprl validate``'s report on this analysis (ignored where it measured another target).
    """
    if summary.practice is None:
        return ""
    if validation is not None and validation.target != summary.target.name:
        validation = None
    Path(out).mkdir(parents=True, exist_ok=True)
    tables = readme_tables(summary.practice, summary.target.label, validation)
    (Path(out) / PRACTICE_MARKDOWN).write_text("\n".join(tables) + "\n")
    return render_section(summary.practice, summary.target.label, validation=validation)


# --- the page ---------------------------------------------------------------------------------------
def sections(
    summary: Summary, figures: Mapping[str, Figure], has_sensitivity: bool, practice_html: str
) -> list[tuple[str, str]]:
    """The page's sections, (id, title), in its order: the table of contents."""
    out = [
        ("findings", "Findings"),
        ("trust", "Can the surrogates be trusted?"),
        ("main-impacts", "Pattern 1: main impacts"),
        ("interactions", "Pattern 2: interactions"),
        ("task-direction", "Pattern 3: task and direction dependence"),
        ("selection", "Pattern 4: best and worst configuration"),
    ]
    if summary.testbeds is not None:
        out.append(("testbeds", "Testbeds side by side"))
    if "learning_curves" in figures:
        out.append(("learning", "Over training"))
    if has_sensitivity:
        out.append(("sensitivity", "Physics sensitivity S(θ)"))
    if practice_html:
        out.append(("practice", "In practice"))
    out += [("provenance", "What was run"), ("methods", "Methods"), ("left-out", "Left out")]
    return out


def failure_table(summary: Summary) -> tuple[list[str], list[tuple[str, list[str]]]]:
    """Failed trials as one row per algorithm and one column per learning-rate bin: the bins' names
    and, per algorithm, ``failed of trials`` per bin."""
    bins = sorted({(f.learning_rate_low, f.learning_rate_high) for f in summary.failures})
    cells = {(f.algorithm, f.learning_rate_low, f.learning_rate_high): f for f in summary.failures}
    algorithms = ordered_algorithms(f.algorithm for f in summary.failures)
    rows = []
    for a in algorithms:
        row = []
        for low, high in bins:
            f = cells.get((a, low, high))
            row.append(f"{f.failed} of {f.trials}" if f else "")
        rows.append((a, row))
    return [f"{fmt(low)} to {fmt(high)}" for low, high in bins], rows


def data_files(out: Path) -> list[str]:
    """The Parquet files of the analysis folder, relative to it (the page links them)."""
    found = [*out.glob("*.parquet"), *(out / "shap").glob("*.parquet")]
    return sorted(p.relative_to(out).as_posix() for p in found)


def render_report(
    summary: Summary,
    out: str | os.PathLike,
    *,
    practice_html: str | None = None,
    validation: ValidationReport | None = None,
) -> Path:
    """Draw the figures and write ``<out>/report.html`` from ``summary`` and ``<out>/shap/``; the
    report of the analysis of S(theta) in ``<out>/sensitivity/`` too, where there is one.

    :param practice_html: an HTML fragment for the practice section (trusted markup; none if empty);
        by default the one :func:`render_practice` makes of ``summary``
    :param validation: ``shaprl validate``'s report on the selections, for their measured values
    :return: the page's path (its figures are under ``<out>/figures/``, each as PNG and SVG)
    """
    out = Path(out)
    if (out / SENSITIVITY_DIR / SUMMARY_FILE).is_file():
        render_report(read_summary(out / SENSITIVITY_DIR), out / SENSITIVITY_DIR)
    if practice_html is None:
        practice_html = render_practice(summary, out, validation)  # "" when the analysis ran no practice stage
    figures = {**draw(summary, out), **draw_learning(summary, out)}
    has_sensitivity = summary.sensitivity is not None and (out / "sensitivity.parquet").exists()
    alpha = summary.options.alpha
    failure_bins, failure_rows = failure_table(summary)
    page = (
        environment()
        .get_template("report.html.j2")
        .render(
            summary=summary,
            target=summary.target,
            units=unit(summary),
            figures=figures,
            findings=findings(summary, validation),
            questions=QUESTIONS,
            trust={s.scope: trust(s, alpha) for s in summary.surrogates},
            sensitivity_trust={
                s.scope: trust(s, alpha) for s in (summary.sensitivity.surrogates if summary.sensitivity else [])
            },
            sections=sections(summary, figures, has_sensitivity, practice_html),
            provenance=provenance_rows(summary),
            libraries=library_rows(summary),
            data_files=data_files(out),
            failure_bins=failure_bins,
            failure_rows=failure_rows,
            validated=validation is not None,
            rank_scopes=[s for s in ["pooled", *summary.study.algorithms] if s in summary.rankings],
            hyperparameters=HYPERPARAMETERS,
            algorithms=summary.study.algorithms,
            sensitivity_report=SENSITIVITY_REPORT,
            has_sensitivity=has_sensitivity,
            practice_html=practice_html,
        )
    )
    (out / REPORT_FILE).write_text(page)
    return out / REPORT_FILE


def rerender(
    analysis_dir: str | os.PathLike, validation: str | os.PathLike | None = None, practice_html: str | None = None
) -> Path:
    """Render the report of an analysis folder again from its ``summary.json`` (``shaprl report``).

    :param validation: a ``shaprl validate`` output folder, for the selections' measured values
    :param practice_html: the practice section's HTML fragment (none if empty; default: from the summary)
    """
    report = read_validation(validation) if validation is not None else None
    return render_report(read_summary(analysis_dir), analysis_dir, practice_html=practice_html, validation=report)
