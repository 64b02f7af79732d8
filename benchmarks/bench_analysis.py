"""The whole analysis of the published 9,600-row dataset against one bare CatBoost fit, same run.

The dataset is the SHAP-RLROBO study's per-seed results (``../shared/data/shap-rlrobo/``), imported
with :func:`shaprl_ray.store.importers.import_shap_rlrobo` into a temporary folder. The analysis is
:func:`shaprl_ray.analysis.pipeline.run_analysis` with its default options (every scope, 5 x 5
repeated cross-validation with both forests on 2 repeats, 19 permutations of the CV score, 10 null
refits per feature of every scope, the held-out permutation importance on every fold model,
interaction values, selections, the practitioner's stage of each algorithm) on ``threads`` = 2 worker
processes, then the HTML report
(:func:`shaprl_ray.report.page.render_report`), as ``shaprl analyze`` runs them; timed from outside,
and by the analysis's own ``timing`` in ``summary.json``: wall time of the fits, and CPU seconds
per kind of task (summed over the workers).

The unit is one bare CatBoost fit of the reference settings (200 rounds of depth-5 trees, 254
borders, learning rate 0.1, 2 threads) on the same 9,600 rows, the algorithm as a categorical
feature and the nine hyperparameters (NaN where absent): median of ``--fits`` fits before and as
many after the analysis. The target, 5 minutes on 2 cores, is stated in that unit: 300 s over the
reference fit's time on the idle machine (:data:`REFERENCE_FIT_S`, measured there once), so a
loaded machine slows both sides alike. Usage::

    python benchmarks/bench_analysis.py [--data ../shared/data/shap-rlrobo] [--fits 5] [--threads 2]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TARGET_S = 300.0
#: The reference fit on the idle 2-core machine (benchmarks/results/analysis.json of commit dd05e6e).
REFERENCE_FIT_S = 0.284

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, median, write_result  # noqa: E402

from shaprl_ray.common import markdown_table  # noqa: E402
from shaprl_ray.store.importers import published_data  # noqa: E402

DEFAULT_DATA = published_data(REPO)


def bare_fit(X, y) -> float:
    from catboost import CatBoostRegressor

    t = time.perf_counter()
    CatBoostRegressor(
        iterations=200,
        learning_rate=0.1,
        depth=5,
        border_count=254,
        random_seed=0,
        thread_count=2,
        one_hot_max_size=16,
        allow_writing_files=False,
        verbose=0,
    ).fit(X, y, cat_features=["algorithm"])
    return time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shap-rlrobo folder (default: %(default)s)")
    parser.add_argument("--fits", type=int, default=5, help="bare fits before and after the analysis")
    parser.add_argument("--threads", type=int, default=2, help="worker processes of the analysis")
    parser.add_argument("--keep", type=Path, help="copy the analysis folder (summary.json, report) here")
    args = parser.parse_args()
    if not args.data.is_dir():
        sys.exit(
            f"bench_analysis: the published dataset is not at {args.data} (the shared data folder is absent); "
            "pass --data <folder with exp3/combined_*.csv>"
        )
    machine = machine_info()

    from shaprl_ray.analysis.options import AnalysisOptions
    from shaprl_ray.analysis.pipeline import load, run_analysis
    from shaprl_ray.report.page import render_report
    from shaprl_ray.store.importers import import_shap_rlrobo
    from shaprl_ray.vocab import HYPERPARAMETERS

    defaults = AnalysisOptions()
    options = replace(defaults, surrogate=replace(defaults.surrogate, threads=args.threads))
    with tempfile.TemporaryDirectory(prefix="bench-analysis-") as tmp:
        dataset, out = Path(tmp) / "dataset", Path(tmp) / "analysis"
        t = time.perf_counter()
        import_shap_rlrobo(args.data, dataset)
        import_s = time.perf_counter() - t
        frame, y, _, _ = load(dataset, options.target)
        X = frame[["algorithm", *HYPERPARAMETERS]].copy()
        X[list(HYPERPARAMETERS)] = X[list(HYPERPARAMETERS)].apply(lambda c: c.astype(float))
        y = y.to_numpy(dtype=float)
        print(f"dataset: {len(frame)} usable rows imported in {import_s:.1f} s", flush=True)

        before = [bare_fit(X, y) for _ in range(args.fits)]
        print(f"bare CatBoost fit: {median(before):.2f} s (median of {args.fits})", flush=True)
        t = time.perf_counter()
        summary = run_analysis(dataset, out, options)
        report_start = time.perf_counter()
        render_report(summary, out)
        report_s = time.perf_counter() - report_start
        analysis_s = time.perf_counter() - t
        print(f"analysis: {analysis_s:.1f} s", flush=True)
        after = [bare_fit(X, y) for _ in range(args.fits)]
        timing = json.loads((out / "summary.json").read_text())["timing"]
        if args.keep is not None:
            shutil.copytree(out, args.keep, dirs_exist_ok=True)
        artefacts_mib = sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 2**20
        n_rows = len(frame)
        fits = {
            "cross-validation folds": sum(o.folds * o.repeats for o in [summary.options]) * len(summary.surrogates),
            "permutation test": options.permutations * options.folds * len(summary.surrogates),
            "importance nulls": options.null_permutations * sum(len(s.features) for s in summary.surrogates),
        }

    bare = median(before + after)
    ratio = analysis_s / bare
    target_ratio = TARGET_S / REFERENCE_FIT_S
    figures = {
        "rows": n_rows,
        "analysis_s": analysis_s,
        "analysis_total_from_summary_s": timing["total"],
        "report_s": report_s,
        "bare_catboost_fit_s": bare,
        "bare_fits_s": {"before": before, "after": after},
        "ratio_analysis_to_bare_fit": ratio,
        "target_s": TARGET_S,
        "reference_fit_idle_s": REFERENCE_FIT_S,
        "target_ratio": target_ratio,
        "projected_idle_s": ratio * REFERENCE_FIT_S,
        "under_target": ratio <= target_ratio,
        "import_dataset_s": import_s,
        "summary_timing": timing,
        "catboost_fits": fits,
        "artefacts_mib": artefacts_mib,
        "options": {
            "threads": options.surrogate.threads,
            "folds": options.folds,
            "repeats": options.repeats,
            "forest_repeats": options.forest_repeats,
            "permutations": options.permutations,
            "null_permutations": options.null_permutations,
            "scopes": list(options.scopes),
            "interaction_rows": options.interaction_rows,
            "n_candidates": options.n_candidates,
            "surrogate": options.surrogate.__dict__,
        },
    }
    body = [
        ["whole analysis (wall, from outside)", f"{analysis_s:.1f}", f"{ratio:.0f}", ""],
        ["bare CatBoost fit (reference settings, 9,600 rows, 2 threads)", f"{bare:.2f}", "1", ""],
        ["target: 300 s on the idle machine", f"{TARGET_S:.0f}", f"{target_ratio:.0f}", ""],
    ]
    for k, v in timing.items():
        if k.startswith("scope "):
            continue
        share = (
            f"{v / analysis_s:.0%}"
            if not k.startswith("cpu:")
            else f"{v / (analysis_s * options.surrogate.threads):.0%} of CPU"
        )
        body.append([f"timing: {k}", f"{v:.1f}", f"{v / bare:.0f}", share])
    body.append(
        ["the report (render_report)", f"{report_s:.1f}", f"{report_s / bare:.0f}", f"{report_s / analysis_s:.0%}"]
    )
    body += [[f"CatBoost fits: {k}", f"{n:,}", "", ""] for k, n in fits.items()]
    text = markdown_table(["what", "s", "/ bare fit", "share"], body, align="lrrr")
    print()
    verdict = "met" if ratio <= target_ratio else "NOT met"
    print(
        f"analysis of {n_rows} rows, default options, report included: {ratio:.0f} bare fits, "
        f"target {target_ratio:.0f} ({verdict}; {ratio * REFERENCE_FIT_S:.0f} s projected on the idle machine)"
    )
    print(text)
    path = write_result("analysis", {"benchmark": "analysis", "machine": machine, "figures": figures, "table": text})
    print(f"written to {path}")


if __name__ == "__main__":
    main()
