"""The whole analysis of the published 9,600-row dataset against one bare CatBoost fit, same run.

The dataset is the SHAP-RLROBO study's per-seed results (``../shared/data/shap-rlrobo/``),
imported with :func:`shaprl_ray.store.importers.import_shap_rlrobo` into a temporary folder. The
analysis is :func:`shaprl_ray.analysis.pipeline.run_analysis` with its default options (every scope, 5
folds, 200 bootstrap replicates, interaction values, selections, the HTML report), timed from
outside (imports of the selection and report modules included, as ``shaprl analyze`` pays them) and
by its own ``timing`` in ``summary.json``. The baseline is one ``CatBoostRegressor`` fit with the
surrogate's parameters (:class:`shaprl_ray.analysis.options.SurrogateParams`) on the same rows, the
algorithm as a categorical feature and the nine hyperparameters (NaN where absent), median of
``--fits`` fits before and as many after the analysis.

Finer stages come from timing wrappers around the pipeline's functions (a clock read per call):
cross-validation (its CatBoost and forest fits apart), the final fit, SHAP values, the bootstrap,
interaction values, selection. Usage::

    python benchmarks/bench_analysis.py [--data ../shared/data/shap-rlrobo] [--fits 3] [--no-profile]
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data" / "shap-rlrobo"
TARGET_S = 60.0

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, median, table, write_result  # noqa: E402


def bare_fit(X, y, params) -> float:
    from catboost import CatBoostRegressor

    t = time.perf_counter()
    CatBoostRegressor(
        iterations=params.iterations,
        learning_rate=params.learning_rate,
        depth=params.depth,
        random_seed=params.seed,
        thread_count=params.threads,
        one_hot_max_size=16,
        allow_writing_files=False,
        verbose=0,
    ).fit(X, y, cat_features=["algorithm"])
    return time.perf_counter() - t


def _scope_kind(rows: int) -> str:
    # Training folds of the published data: 7,680 rows pooled, 1,920 per algorithm, 960 per task x direction.
    return "pooled" if rows >= 5000 else "algorithm scopes" if rows >= 1500 else "task x direction scopes"


class Stages:
    """Wall seconds and calls per stage, from wrappers put around module attributes."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)

    def wrap(self, module, name: str, label: str, by_scope: bool = False) -> None:
        """Time ``module.name``; with ``by_scope`` also apart by the scope kind its first argument's size implies."""
        original = getattr(module, name)

        @functools.wraps(original)
        def timed(*args, **kwargs):
            t = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                labels = [label, f"{label}, {_scope_kind(len(args[0]))}"] if by_scope else [label]
                for key in labels:
                    self.seconds[key] += time.perf_counter() - t
                    self.calls[key] += 1

        setattr(module, name, timed)


def profile() -> Stages:
    import shaprl_ray.analysis.pipeline as analysis
    import shaprl_ray.analysis.selection as selection
    import shaprl_ray.analysis.surrogate as surrogate

    stages = Stages()
    stages.wrap(analysis, "load", "load the dataset")
    stages.wrap(analysis, "cross_validate", "cross-validation (total)")
    stages.wrap(surrogate, "fit_catboost", "  CV: CatBoost fits", by_scope=True)  # cross_validate's own reference
    stages.wrap(surrogate, "fit_forest", "  CV: random-forest fits", by_scope=True)
    stages.wrap(analysis, "fit_catboost", "final CatBoost fit per scope")
    stages.wrap(analysis, "shap_values", "SHAP values per scope")
    stages.wrap(analysis, "bootstrap_importance", "bootstrap of the rankings")
    stages.wrap(analysis, "shap_interactions", "SHAP interaction values")
    stages.wrap(selection, "select", "selection (random search + SHAP)")
    return stages


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shap-rlrobo folder (default: %(default)s)")
    parser.add_argument("--fits", type=int, default=3, help="bare fits before and after the analysis")
    parser.add_argument("--no-profile", action="store_true", help="no timing wrappers, only summary.json's timing")
    args = parser.parse_args()
    if not args.data.is_dir():
        sys.exit(
            f"bench_analysis: the published dataset is not at {args.data} (the shared data folder is absent); "
            "pass --data <folder with exp3/combined_*.csv>"
        )
    machine = machine_info()

    from shaprl_ray.analysis.options import AnalysisOptions, SurrogateParams
    from shaprl_ray.analysis.pipeline import load, run_analysis
    from shaprl_ray.store.importers import import_shap_rlrobo
    from shaprl_ray.vocab import HYPERPARAMETERS

    options = AnalysisOptions()
    params = options.surrogate
    assert params == SurrogateParams()
    with tempfile.TemporaryDirectory(prefix="bench-analysis-") as tmp:
        dataset, out = Path(tmp) / "dataset", Path(tmp) / "analysis"
        t = time.perf_counter()
        import_shap_rlrobo(args.data, dataset)
        import_s = time.perf_counter() - t
        frame, y, _ = load(dataset, options.target)
        X = frame[["algorithm", *HYPERPARAMETERS]].copy()
        X[list(HYPERPARAMETERS)] = X[list(HYPERPARAMETERS)].apply(lambda c: c.astype(float))
        y = y.to_numpy(dtype=float)
        print(f"dataset: {len(frame)} usable rows imported in {import_s:.1f} s", flush=True)

        before = [bare_fit(X, y, params) for _ in range(args.fits)]
        print(f"bare CatBoost fit: {median(before):.2f} s (median of {args.fits})", flush=True)
        stages = None if args.no_profile else profile()
        t = time.perf_counter()
        run_analysis(dataset, out, options)
        analysis_s = time.perf_counter() - t
        print(f"analysis: {analysis_s:.1f} s", flush=True)
        after = [bare_fit(X, y, params) for _ in range(args.fits)]
        timing = json.loads((out / "summary.json").read_text())["timing"]
        artefacts_mib = sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 2**20
        n_rows = len(frame)

    bare = median(before + after)
    figures = {
        "rows": n_rows,
        "analysis_s": analysis_s,
        "analysis_total_from_summary_s": timing["total"],
        "bare_catboost_fit_s": bare,
        "bare_fits_s": {"before": before, "after": after},
        "ratio_analysis_to_bare_fit": analysis_s / bare,
        "target_s": TARGET_S,
        "under_target": analysis_s < TARGET_S,
        "imports_and_setup_s": analysis_s - timing["total"],
        "import_dataset_s": import_s,
        "summary_timing": timing,
        "artefacts_mib": artefacts_mib,
        "stages": (
            {
                k: {"s": round(v, 3), "calls": stages.calls[k], "share": round(v / analysis_s, 3)}
                for k, v in stages.seconds.items()
            }
            if stages
            else None
        ),
        "options": {
            "folds": options.folds,
            "n_boot": options.n_boot,
            "scopes": list(options.scopes),
            "interaction_rows": options.interaction_rows,
            "n_candidates": options.n_candidates,
            "surrogate": params.__dict__,
        },
    }
    body = [
        ["whole analysis (wall, from outside)", f"{analysis_s:.1f}", f"{analysis_s / bare:.0f}", ""],
        [
            "  outside run_analysis's clock (imports; the profiler pre-imports them)",
            f"{analysis_s - timing['total']:.1f}",
            "",
            "",
        ],
        ["bare CatBoost fit (same params, 9,600 rows)", f"{bare:.2f}", "1", ""],
    ]
    body += [[f"timing: {k}", f"{v:.1f}", "", f"{v / analysis_s:.0%}"] for k, v in timing.items()]
    if stages:
        body += [
            [f"stage: {k}", f"{v:.1f}", "", f"{v / analysis_s:.0%} ({stages.calls[k]} calls)"]
            for k, v in sorted(stages.seconds.items(), key=lambda kv: kv[0].startswith("  "))
        ]
    text = table(["what", "s", "/ bare fit", "share"], body, align="lrrr")
    print()
    print(
        f"analysis of {n_rows} rows, default options, report included; target {TARGET_S:.0f} s: "
        f"{'met' if analysis_s < TARGET_S else 'NOT met'}"
    )
    print(text)
    path = write_result("analysis", {"benchmark": "analysis", "machine": machine, "figures": figures, "table": text})
    print(f"written to {path}")


if __name__ == "__main__":
    main()
