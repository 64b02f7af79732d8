"""The report's page as HTML: the practice slot, provenance in words, tables for people, links to the data."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from synthetic_results import synthetic_validation, write_synthetic

from shaprl_ray.analysis.options import fast
from shaprl_ray.analysis.pipeline import run_analysis
from shaprl_ray.analysis.summary import (
    Summary,
    ValidatedSelection,
    read_summary,
    write_validation,
)
from shaprl_ray.report.page import (
    REPORT_FILE,
    describe_testbed,
    library_rows,
    provenance_rows,
    render_report,
    rerender,
)


@pytest.fixture(scope="module")
def analysed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Summary, Path]:
    tmp = tmp_path_factory.mktemp("report")
    data = write_synthetic(tmp / "data", algorithms=("PPO", "SAC"), configs=6)
    out = tmp / "a"
    summary = run_analysis(data, out, fast())
    render_report(summary, out)
    return summary, out


def _page(out: Path) -> str:
    """The report's markup as a reader's eye parses it: the scripts (Plotly's inlined bundle, with
    tables and links of its own inside strings) left out."""
    return re.sub(r"<script\b[^>]*>.*?</script>", "", (out / REPORT_FILE).read_text(), flags=re.S)


def _cells(page: str, tag: str, attributes: str = "") -> list[str]:
    """The text of every ``tag`` element whose attributes start with ``attributes``."""
    found = re.findall(rf"<{tag}{attributes}[^>]*>(.*?)</{tag}>", page, re.S)
    return [re.sub(r"<[^>]+>", "", c).strip() for c in found]


def test_the_practice_section_is_there_only_when_given(analysed: tuple[Summary, Path]) -> None:
    summary, out = analysed
    assert summary.practice is not None  # fast() runs the practitioner's stage, and the page shows it
    page = _page(out)
    assert '<section id="practice">' in page and 'href="#practice"' in page
    render_report(summary, out, practice_html="")
    page = _page(out)
    assert 'id="practice"' not in page and 'href="#practice"' not in page
    render_report(summary, out, practice_html='<p id="practice-fragment">Use <b>PPO</b></p>')
    page = _page(out)
    assert '<section id="practice">' in page and '<a href="#practice">In practice</a>' in page
    assert '<p id="practice-fragment">Use <b>PPO</b></p>' in page  # trusted markup, not escaped
    assert page.index('href="#selection"') < page.index('href="#practice"') < page.index('href="#provenance"')


def test_tables_are_in_words_with_three_significant_digits(analysed: tuple[Summary, Path]) -> None:
    _, out = analysed
    page = _page(out)
    headers = _cells(page, "th")
    # Column names in words: no summary.json key (J_source and J_target are the paper's symbols).
    assert [h for h in headers if re.search(r"\b[a-z]+_[a-z_0-9]+\b", h)] == []
    assert "CV R² [95% interval]" in headers and "Mean |SHAP| (return) [95% interval]" in headers
    numbers = [n for c in _cells(page, "td", ' class="num"') for n in re.findall(r"\d+\.\d+", c)]
    assert numbers, "the tables hold decimals"
    too_precise = [n for n in numbers if len(n.replace(".", "").lstrip("0")) > 3]
    assert too_precise == []
    badges = re.findall(r'<span class="badge ([a-z-]+)" title="([^"]*)">([a-z ]+)</span>', page)
    assert badges and all(title for _, title, _ in badges), "every badge says why"
    assert {label for _, _, label in badges} <= {"trusted", "weak", "not trusted"}


def test_the_machine_readable_detail_is_linked(analysed: tuple[Summary, Path]) -> None:
    _, out = analysed
    page = _page(out)
    links = set(re.findall(r'href="([^"#]+)"', page))
    assert "summary.json" in links and "shap/pooled.parquet" in links
    assert all((out / link).exists() for link in links), links
    for section in ("findings", "trust", "main-impacts", "interactions", "task-direction", "selection"):
        assert f'<section id="{section}"' in page and f'href="#{section}"' in page


def test_provenance_of_imported_rows_says_not_recorded(analysed: tuple[Summary, Path]) -> None:
    summary, out = analysed
    study = summary.study.model_copy(
        update={"versions": {c: [] for c in summary.study.versions} | {"twin_version": ["n/a"]}}
    )
    imported = summary.model_copy(
        update={"study": study, "provenance": summary.provenance.model_copy(update={"command": []})}
    )
    assert {v for _, v in library_rows(imported)} == {"not recorded"}
    assert describe_testbed(imported) == (
        "pybullet-gym (the paper's PyBullet environments)",
        "none (this testbed uses no twin)",
    )
    rows = dict(provenance_rows(imported))
    assert rows["Command"] == "not recorded" and rows["Training budget (environment steps)"] == "1000"
    render_report(imported, out)
    page = _page(out)
    assert "<td>not recorded</td>" in page and "[]" not in page
    # The rows of this analysis: twin rows without a recorded version, the command that ran it.
    assert describe_testbed(summary)[0].startswith("twin") and dict(provenance_rows(summary))["Command"] != ""
    # A twin version points at its datasheet; the paper's testbed has none to point at.
    assert "docs/twins.md" in dict(provenance_rows(summary))["Twin physics version"]
    assert "docs/twins.md" not in dict(provenance_rows(imported))["Twin physics version"]


def test_a_validation_adds_what_was_measured(analysed: tuple[Summary, Path], tmp_path: Path) -> None:
    summary, out = analysed
    sel = next(s for s in summary.selections if (s.scope, s.goal) == ("PPO", "best"))
    measured = ValidatedSelection(
        scope="PPO",
        goal="best",
        algorithm="PPO",
        context="Hopper/mj2pb",
        config_id="c",
        config=sel.config,
        predicted=sel.predicted,
        measured_mean=12.5,
        ci95=(10.0, 15.0),
        scored_mean=12.5,
        n_ok=3,
        n_failed=0,
        n_controls=8,
        control_mean=300.0,
        share_of_random_beaten=1.0,
        rank=1.0,
    )
    report = synthetic_validation(analysis=str(out), complete=False, selections=[measured])
    write_validation(report, tmp_path)
    before = (out / REPORT_FILE).read_text()
    assert "Measured by the validation" not in before and 'id="not-validated"' in before
    page = rerender(out, validation=tmp_path).read_text()
    assert "Measured by the validation: 12.5 over 1 context(s) (Hopper/mj2pb 12.5 [10.0, 15.0])" in page
    assert 'id="not-validated"' not in page
    assert read_summary(out) == summary  # re-rendering leaves the numbers alone
