"""The report as a person sees it: opened in headless Chromium at a desktop's and a laptop's size.

`.ci/run` installs Debian's chromium (found on PATH as ``chromium`` or ``chromium-browser``);
where none is installed these tests skip. Screenshots of the first screen and of every section at
each size, and of the page under print media, go to ``$SHAPRL_ARTEFACTS`` (CI keeps that folder),
or to the test's temporary folder.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import pytest
from synthetic_results import write_synthetic

from shaprl_ray.analysis.summary import read_summary
from shaprl_ray.report.findings import findings
from shaprl_ray.vocab import ALGORITHMS

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CONTEXTS = tuple((t, d) for t in ("Hopper", "HalfCheetah") for d in ("mj2pb", "pb2mj"))
#: A desktop monitor and the two most common laptop screens.
SIZES = {"desktop": (1440, 900), "laptop": (1366, 768), "small-laptop": (1280, 800)}
#: The page printed on A4 with 12 mm margins, at 96 px per inch.
PRINT_WIDTH = round((210 - 2 * 12) / 25.4 * 96)

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium installed (.ci/run installs Debian's)"),
]

# Every section wider than its box (its content scrolls sideways), and every table that ends
# beyond its section's right edge or scrolls inside itself.
OVERFLOW = """() => {
  const out = [];
  for (const s of document.querySelectorAll('main > section')) {
    if (s.scrollWidth > s.clientWidth) out.push(`section #${s.id}: ${s.scrollWidth} > ${s.clientWidth}`);
    const right = s.getBoundingClientRect().right;
    for (const t of s.querySelectorAll('table')) {
      const r = t.getBoundingClientRect().right;
      if (r > right + 0.5 || t.scrollWidth > t.clientWidth)
        out.push(`table #${t.id} in #${s.id}: right ${r} > ${right} or ${t.scrollWidth} > ${t.clientWidth}`);
    }
  }
  return out;
}"""


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from shaprl_ray.analysis.options import fast
    from shaprl_ray.analysis.pipeline import run_analysis
    from shaprl_ray.report.page import render_report

    tmp = tmp_path_factory.mktemp("browser")
    write_synthetic(tmp / "data", configs=10, contexts=CONTEXTS, sensitivity=True)
    out = tmp / "analysis"
    render_report(run_analysis(tmp / "data", out, fast()), out)
    assert (out / "report.html").exists()
    return out


@pytest.fixture(scope="module")
def artefacts(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = Path(os.environ.get("SHAPRL_ARTEFACTS") or tmp_path_factory.mktemp("artefacts"))
    folder.mkdir(parents=True, exist_ok=True)
    return folder


@pytest.fixture(scope="module")
def browser() -> Any:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--disable-gpu"])
        yield chromium
        chromium.close()


def test_report_renders_in_a_browser(report: Path, browser: Any) -> None:
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    failed_requests: list[str] = []
    page.on("requestfailed", lambda request: failed_requests.append(request.url))
    page.goto((report / "report.html").as_uri())
    page.wait_for_load_state("load")
    images = page.eval_on_selector_all(
        "img",
        "imgs => imgs.map(i => ({src: i.src.slice(0, 30), alt: i.alt, complete: i.complete,"
        " w: i.naturalWidth, h: i.naturalHeight}))",
    )
    scores = page.inner_text("#surrogate-scores")
    selections = page.inner_text("#selections")
    sensitivity = page.inner_text("#sensitivity-gap")
    text = page.inner_text("body")
    page.close()

    assert failed_requests == []
    assert len(images) >= 6, images
    broken = [i for i in images if not i["complete"] or i["w"] < 50 or i["h"] < 50]
    assert broken == [], broken
    assert all(i["src"].startswith("data:image/") for i in images), "figures must be embedded"
    assert all(i["alt"] for i in images), "every figure needs alt text"
    assert "pooled" in scores and "CV R²" in scores and "Seed ceiling" in scores
    for algorithm in ALGORITHMS:
        assert algorithm in selections
    assert "learning_rate" in text and "gamma" in text
    assert "Hopper" in sensitivity and "Spearman ρ of S(θ) and |gap|" in sensitivity
    assert any("physics sensitivity" in i["alt"] for i in images)


@pytest.mark.parametrize("size", list(SIZES))
def test_the_first_screen_answers_and_no_table_overflows(
    report: Path, browser: Any, artefacts: Path, size: str
) -> None:
    width, height = SIZES[size]
    page = browser.new_page(viewport={"width": width, "height": height})
    page.goto((report / "report.html").as_uri())
    page.wait_for_load_state("load")
    page.screenshot(path=str(artefacts / f"first-screen-{size}.png"))
    sections = page.eval_on_selector_all("main > section", "ss => ss.map(s => s.id)")
    for section in sections:
        page.locator(f"#{section}").screenshot(path=str(artefacts / f"section-{section}-{size}.png"))
    toc = page.eval_on_selector_all("nav#toc li a", "as => as.map(a => a.getAttribute('href').slice(1))")
    shown = page.eval_on_selector_all(
        "#findings li.finding",
        "lis => lis.map(li => ({text: li.querySelector('.finding-text').innerText, top: li.getBoundingClientRect().top,"
        " title: li.querySelector('.badge').title, trust: li.dataset.trust}))",
    )
    overflow = page.evaluate(OVERFLOW)
    page.close()

    # The contents list every section, in order; the first screen opens with the findings.
    assert toc == sections and sections[0] == "findings"
    expected = findings(read_summary(report))
    assert [f["trust"] for f in shown] == [f.trust.label for f in expected]
    assert [" ".join(f["text"].split()) for f in shown] == [f.text for f in expected]
    assert all(f["title"] for f in shown), "every badge gives its reason on hover"
    # At least the answers to what matters and what the hyperparameters add are above the fold.
    above = [f for f, s in zip(expected, shown, strict=True) if s["top"] < height]
    assert {"matters", "hp_gain"} <= {f.question for f in above}, (size, [s["top"] for s in shown])
    assert overflow == [], overflow
    for section in sections:
        assert (artefacts / f"section-{section}-{size}.png").stat().st_size > 2_000
    assert (artefacts / f"first-screen-{size}.png").stat().st_size > 10_000


def test_printed_on_a4_no_table_is_cut(report: Path, browser: Any, artefacts: Path) -> None:
    page = browser.new_page(viewport={"width": PRINT_WIDTH, "height": 1100})
    page.emulate_media(media="print")
    page.goto((report / "report.html").as_uri())
    page.wait_for_load_state("load")
    toc_shown = page.is_visible("nav#toc")
    overflow = page.evaluate(OVERFLOW)
    page.screenshot(path=str(artefacts / "print-a4.png"), full_page=True)
    page.close()
    pdf_page = browser.new_page()
    pdf_page.goto((report / "report.html").as_uri())
    pdf = pdf_page.pdf(format="A4", print_background=True)
    pdf_page.close()
    (artefacts / "report.pdf").write_bytes(pdf)

    assert not toc_shown, "the contents are for the screen"
    assert overflow == [], overflow
    assert pdf.startswith(b"%PDF") and len(pdf) > 50_000
