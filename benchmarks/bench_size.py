"""``shaprl size`` on the published 9,600-row dataset against one bare CatBoost fit, same run.

The dataset is the SHAP-RLROBO study's per-seed results (``../shared/data/shap-rlrobo/``), imported
with :func:`shaprl_ray.store.importers.import_shap_rlrobo` into a temporary folder. The sizing is
:func:`shaprl_ray.analysis.sizing.size_dataset` with its default options (every scope; 8 subsamples
at each size of the grid, the informative test on 3 of them at every other size, 10 null refits
per hyperparameter for the floors, 200 bootstrap draws of the model) on ``threads`` = 2 worker
processes, timed from outside and by its own ``timing``.

The unit is the bare CatBoost fit of ``benchmarks/bench_analysis.py`` (200 rounds of depth-5
trees, 254 borders, 2 threads, the same 9,600 rows): median of ``--fits`` fits before and as many
after the sizing. The target, 10 minutes on 2 cores, is stated in that unit: 600 s over the
reference fit's time on the idle machine (``bench_analysis.REFERENCE_FIT_S``), so a loaded machine
slows both sides alike. Usage::

    python benchmarks/bench_size.py [--data ../shared/data/shap-rlrobo] [--fits 5] [--threads 2]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, median, write_result
from bench_analysis import DEFAULT_DATA, REFERENCE_FIT_S, bare_fit

from shaprl_ray.common import markdown_table

TARGET_S = 600.0


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shap-rlrobo folder (default: %(default)s)")
    parser.add_argument("--fits", type=int, default=5, help="bare fits before and after the sizing")
    parser.add_argument("--threads", type=int, default=2, help="worker processes of the sizing")
    args = parser.parse_args()
    if not args.data.is_dir():
        sys.exit(f"bench_size: the published dataset is not at {args.data}; pass --data <folder with exp3/>")
    machine = machine_info()

    from shaprl_ray.analysis.pipeline import load
    from shaprl_ray.analysis.sizing import size_dataset
    from shaprl_ray.analysis.sizing_answer import describe, record_dict
    from shaprl_ray.analysis.sizing_options import SizingOptions
    from shaprl_ray.store.importers import import_shap_rlrobo
    from shaprl_ray.vocab import HYPERPARAMETERS

    defaults = SizingOptions()
    analysis = replace(defaults.analysis, surrogate=replace(defaults.analysis.surrogate, threads=args.threads))
    options = replace(defaults, analysis=analysis)
    with tempfile.TemporaryDirectory(prefix="bench-size-") as tmp:
        dataset = Path(tmp) / "dataset"
        import_shap_rlrobo(args.data, dataset)
        frame, y, _, _ = load(dataset, analysis.target)
        X = frame[["algorithm", *HYPERPARAMETERS]].copy()
        X[list(HYPERPARAMETERS)] = X[list(HYPERPARAMETERS)].apply(lambda c: c.astype(float))
        y = y.to_numpy(dtype=float)
        before = [bare_fit(X, y) for _ in range(args.fits)]
        print(f"bare CatBoost fit: {median(before):.2f} s (median of {args.fits})", flush=True)
        t = time.perf_counter()
        record = size_dataset(dataset, options)
        size_s = time.perf_counter() - t
        print(f"sizing: {size_s:.1f} s", flush=True)
        after = [bare_fit(X, y) for _ in range(args.fits)]

    bare = median(before + after)
    ratio = size_s / bare
    target_ratio = TARGET_S / REFERENCE_FIT_S
    plain = record_dict(record)
    figures = {
        "rows": len(frame),
        "size_s": size_s,
        "bare_catboost_fit_s": bare,
        "bare_fits_s": {"before": before, "after": after},
        "ratio_size_to_bare_fit": ratio,
        "target_s": TARGET_S,
        "reference_fit_idle_s": REFERENCE_FIT_S,
        "target_ratio": target_ratio,
        "projected_idle_s": ratio * REFERENCE_FIT_S,
        "under_target": ratio <= target_ratio,
        "timing": record.timing,
        "options": plain["options"],
        "recommendation": plain["recommendation"],
    }
    body = [
        ["sizing (wall, from outside)", f"{size_s:.1f}", f"{ratio:.0f}", ""],
        ["bare CatBoost fit (reference settings, 9,600 rows, 2 threads)", f"{bare:.2f}", "1", ""],
        ["target: 600 s on the idle machine", f"{TARGET_S:.0f}", f"{target_ratio:.0f}", ""],
    ]
    for k, v in record.timing.items():
        share = f"{v / (size_s * args.threads):.0%} of CPU" if k.startswith("cpu:") else f"{v / size_s:.0%}"
        body.append([f"timing: {k}", f"{v:.1f}", f"{v / bare:.0f}", share])
    text = markdown_table(["what", "s", "/ bare fit", "share"], body, align="lrrr")
    verdict = "met" if ratio <= target_ratio else "NOT met"
    print(
        f"\nsizing of {len(frame)} rows, default options: {ratio:.0f} bare fits, target {target_ratio:.0f} "
        f"({verdict}; {ratio * REFERENCE_FIT_S:.0f} s projected on the idle machine)"
    )
    print(text)
    print(describe(record))
    path = write_result("size", {"benchmark": "size", "machine": machine, "figures": figures, "table": text})
    print(f"written to {path}")


if __name__ == "__main__":
    main()
