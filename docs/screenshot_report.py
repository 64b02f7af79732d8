"""Screenshot the first screen of an analysis report, as the README shows it.

    python docs/screenshot_report.py runs/paper-published/analysis-gap
    python docs/screenshot_report.py ANALYSIS_DIR --out docs/images/report-first-screen.png --width 1440 --height 900

The analysis folder is read, never written: its ``summary.json`` and SHAP values are copied to a
temporary folder, the report is rendered there with this checkout's template
(:func:`shaprl_ray.report.page.rerender`) and opened in headless Chromium (``chromium`` or
``chromium-browser`` on PATH; Playwright drives it). The PNG is the browser's viewport: what a
reader sees before scrolling.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "images" / "report-first-screen.png"
#: What the report is rendered from; the figures and the page itself are made again.
INPUTS = ("summary.json", "shap", "sensitivity.parquet", "sensitivity")


def screenshot(analysis: Path, out: Path, width: int, height: int) -> Path:
    """Render ``analysis``'s report in a temporary copy and save its first ``width`` x ``height`` pixels to ``out``."""
    from playwright.sync_api import sync_playwright

    from shaprl_ray.report.page import rerender

    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    if browser is None:
        raise SystemExit("screenshot_report: no chromium on PATH (Debian: apt-get install chromium)")
    if not (analysis / "summary.json").is_file():
        raise SystemExit(f"screenshot_report: {analysis}: no summary.json (run `shaprl analyze` first)")
    with tempfile.TemporaryDirectory() as tmp:
        copy = Path(tmp) / "analysis"
        copy.mkdir()
        for name in INPUTS:
            source = analysis / name
            if source.is_dir():
                shutil.copytree(source, copy / name)
            elif source.is_file():
                shutil.copy2(source, copy / name)
        page_path = rerender(copy)
        with sync_playwright() as pw:
            chromium = pw.chromium.launch(executable_path=browser, args=["--no-sandbox", "--disable-gpu"])
            page = chromium.new_page(viewport={"width": width, "height": height})
            page.goto(page_path.as_uri())
            page.wait_for_load_state("load")
            out.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(out))
            chromium.close()
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("analysis", type=Path, help="an analysis folder (shaprl analyze --out)")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the PNG to write")
    parser.add_argument("--width", type=int, default=1440, help="viewport width, CSS pixels")
    parser.add_argument("--height", type=int, default=900, help="viewport height, CSS pixels")
    args = parser.parse_args(argv)
    print(screenshot(args.analysis, args.out, args.width, args.height))
    return 0


if __name__ == "__main__":
    sys.exit(main())
