"""The practitioner's interactive sections as a person sees them: headless Chromium, filters used.

Where no chromium is installed the browser test skips (`.ci/run` installs Debian's); the
screenshot is kept under ``runs/ci-artifacts/`` of the checkout.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from test_practice import CONTEXTS, section  # noqa: F401  (the fixture)

from shaprl_ray.analysis.summary import PracticeSection
from shaprl_ray.report.interactive import FIGURES
from shaprl_ray.report.page import render_section

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARTIFACTS = Path(__file__).resolve().parents[1] / "runs" / "ci-artifacts"


def _page(fragment: str) -> str:
    return f'<!DOCTYPE html><html><head><meta charset="utf-8"></head><body>{fragment}</body></html>'


def test_plotly_is_inlined_once_and_every_section_has_an_id(section: PracticeSection) -> None:  # noqa: F811
    fragment = render_section(section, "the gap")
    assert fragment.count("Plotly.newPlot") == len(FIGURES)
    assert fragment.count("plotly.js v") == 1  # the bundle's banner: inlined once
    for name in ("tunability", "importance", "transfer", "targets", "conformal"):
        assert f'<section id="practice-{name}" data-filtered>' in fragment
    assert "nearest point of Table 1: 0.99" in fragment
    without = render_section(section, "the gap", include_plotly=False)
    assert "plotly.js v" not in without and len(without) < 0.2 * len(fragment)
    assert "<script src" not in without and "cdn." not in without  # nothing fetched: the bundle is inline


def _visible(page, figure: str) -> list[dict]:
    return page.evaluate(
        f"""() => document.getElementById("practice-fig-{figure}").data
            .filter(t => t.visible !== false).map(t => t.meta)"""
    )


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="no chromium installed (.ci/run installs Debian's)")
def test_figures_render_and_the_filters_choose_the_traces(section: PracticeSection, tmp_path: Path) -> None:  # noqa: F811
    from playwright.sync_api import sync_playwright

    path = tmp_path / "practice.html"
    path.write_text(_page(render_section(section, "the gap")))
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"])
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        failed: list[str] = []
        errors: list[str] = []
        page.on("requestfailed", lambda request: failed.append(request.url))
        page.on("pageerror", lambda error: errors.append(str(error)))
        page.goto(path.as_uri())
        page.wait_for_load_state("load")
        drawn = page.eval_on_selector_all(
            ".js-plotly-plot", "plots => plots.map(p => p.querySelector('svg.main-svg') !== null)"
        )
        initially = _visible(page, "tunability")
        page.select_option("#practice-tunability select[data-filter=context]", f"{CONTEXTS[0][0]}/{CONTEXTS[0][1]}")
        chosen = _visible(page, "tunability")
        ablation = _visible(page, "ablation")
        page.select_option("#practice-conformal select[data-filter=unit]", "row")
        widths = _visible(page, "half_width")
        external = page.evaluate("() => document.querySelectorAll('script[src], link[href]').length")
        hover = page.evaluate("() => document.getElementById('practice-fig-tunability').data[0].hovertemplate")
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "practice.png"), full_page=True)
        browser.close()

    assert failed == [] and errors == [] and external == 0
    assert drawn == [True] * len(FIGURES)
    assert initially == [{"algorithm": "A2C", "context": "all"}]
    assert chosen == [{"algorithm": "A2C", "context": "Hopper/mj2pb"}]
    assert ablation == chosen  # one filter bar drives every figure of its section
    assert widths == [{"algorithm": "A2C", "unit": "row"}]
    assert "gain" in hover
