"""The report as a person sees it: opened in headless Chromium, every figure rendered.

`.ci/run` installs Debian's chromium; where no chromium is installed this test skips. The
screenshot is kept under ``runs/ci-artifacts/`` of the checkout.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from synthetic_results import write_synthetic

from shaprl_ray.vocab import ALGORITHMS

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARTIFACTS = Path(__file__).resolve().parents[1] / "runs" / "ci-artifacts"
CONTEXTS = tuple((t, d) for t in ("Hopper", "HalfCheetah") for d in ("mj2pb", "pb2mj"))


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="no chromium installed (.ci/run installs Debian's)")
def test_report_renders_in_a_browser(tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    from shaprl_ray.analysis.options import AnalysisOptions
    from shaprl_ray.analysis.pipeline import run_analysis

    write_synthetic(tmp_path / "data", configs=10, contexts=CONTEXTS, sensitivity=True)
    out = tmp_path / "analysis"
    run_analysis(tmp_path / "data", out, AnalysisOptions(n_boot=20, folds=3, n_candidates=300, interaction_rows=200))
    report = out / "report.html"
    assert report.exists()

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"])
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        failed_requests: list[str] = []
        page.on("requestfailed", lambda request: failed_requests.append(request.url))
        page.goto(report.as_uri())
        page.wait_for_load_state("load")
        images = page.eval_on_selector_all(
            "img",
            "imgs => imgs.map(i => ({src: i.src.slice(0, 30), alt: i.alt, complete: i.complete,"
            " w: i.naturalWidth, h: i.naturalHeight}))",
        )
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "report.png"), full_page=True)
        scores = page.inner_text("#surrogate-scores")
        selections = page.inner_text("#selections")
        sensitivity = page.inner_text("#sensitivity-gap")
        text = page.inner_text("body")
        browser.close()

    assert failed_requests == []
    assert len(images) >= 6, images
    broken = [i for i in images if not i["complete"] or i["w"] < 50 or i["h"] < 50]
    assert broken == [], broken
    assert all(i["src"].startswith("data:image/") for i in images), "figures must be embedded"
    assert all(i["alt"] for i in images), "every figure needs alt text"
    assert "pooled" in scores and "R" in scores  # the surrogate scores table, with its R^2 column
    for algorithm in ALGORITHMS:
        assert algorithm in selections
    assert "learning_rate" in text and "gamma" in text
    assert "Hopper" in sensitivity and "spearman_abs_gap" in sensitivity
    assert any("physics sensitivity" in i["alt"] for i in images)
    assert (ARTIFACTS / "report.png").stat().st_size > 10_000
