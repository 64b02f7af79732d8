"""Does a coarser border grid change the surrogate? Cross-validated R^2 and fit cost per border count.

The analysis refits its surrogates about 4,000 times on the published data, so the cost of one fit
decides whether it meets its 5-minute budget; CatBoost's cost per round grows with the split
candidates per feature (``border_count``, 254 by default on CPU). This script scores the surrogate
of every scope of the published 9,600 rows with ``--repeats`` x 5-fold grouped CV (the analysis's
own folds) at each border count, with everything else at the analysis's defaults, and times the
fits (CPU seconds of one single-threaded fit). The surrogate's ``border_count`` may be lowered
only where the R^2 stays within the repeats' own spread. Usage::

    python benchmarks/bench_surrogate_settings.py [--data ../shared/data/shap-rlrobo] [--borders 254,64,32]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data" / "shap-rlrobo"

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_result  # noqa: E402

from shaprl_ray.common import markdown_table  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--borders", default="254,64,32", help="comma-separated border counts")
    parser.add_argument("--repeats", type=int, default=2, help="repeats of the 5-fold CV per setting")
    args = parser.parse_args()
    if not args.data.is_dir():
        sys.exit(f"bench_surrogate_settings: the published dataset is not at {args.data}; pass --data")
    from threadpoolctl import threadpool_limits

    from shaprl_ray.analysis.options import AnalysisOptions
    from shaprl_ray.analysis.pipeline import load, scopes_of
    from shaprl_ray.analysis.surrogate import design_matrix, feature_set, fit_catboost, pool, r2, repeated_folds
    from shaprl_ray.store.importers import import_shap_rlrobo

    threadpool_limits(1)
    machine = machine_info()
    options = AnalysisOptions()
    borders = [int(b) for b in args.borders.split(",")]
    with tempfile.TemporaryDirectory(prefix="bench-settings-") as tmp:
        import_shap_rlrobo(args.data, Path(tmp) / "dataset")
        frame, y, _, _ = load(Path(tmp) / "dataset", "gap")
    scopes, _ = scopes_of(frame, options.scopes)
    rows: dict[str, dict[int, dict[str, float]]] = {}
    for scope in scopes:
        sub, ys = frame[scope.mask].reset_index(drop=True), y[scope.mask].to_numpy(dtype=float)
        features = feature_set(sub)
        X = design_matrix(sub, features)
        folds = repeated_folds(sub["config_id"].to_numpy(), options.folds, args.repeats, options.seed)
        rows[scope.name] = {}
        for b in borders:
            params = replace(options.surrogate, border_count=b, seed=options.seed)
            scores, cpu = [], []
            for repeat in folds:
                oof = np.empty_like(ys)
                for train, test in repeat:
                    t = time.process_time()
                    model = fit_catboost(X.iloc[train], ys[train], features, params)
                    cpu.append(time.process_time() - t)
                    oof[test] = model.predict(pool(X.iloc[test], features))
                scores.append(r2(ys, oof))
            rows[scope.name][b] = {
                "cv_r2": float(np.mean(scores)),
                "cv_r2_sd": float(np.std(scores, ddof=1)) if len(scores) > 1 else 0.0,
                "fit_cpu_s": float(np.median(cpu)),
            }
            print(scope.name, b, rows[scope.name][b], flush=True)
    header = ["scope", *[f"R^2 ({b})" for b in borders], *[f"fit CPU s ({b})" for b in borders]]
    body = [
        [
            name,
            *[f"{r[b]['cv_r2']:.3f} ± {r[b]['cv_r2_sd']:.3f}" for b in borders],
            *[f"{r[b]['fit_cpu_s']:.3f}" for b in borders],
        ]
        for name, r in rows.items()
    ]
    change = {
        b: {
            "largest_abs": max(abs(r[b]["cv_r2"] - r[borders[0]]["cv_r2"]) for r in rows.values()),
            "mean": float(np.mean([r[b]["cv_r2"] - r[borders[0]]["cv_r2"] for r in rows.values()])),
            "fit_cpu_ratio": float(np.mean([r[b]["fit_cpu_s"] / r[borders[0]]["fit_cpu_s"] for r in rows.values()])),
        }
        for b in borders[1:]
    }
    text = markdown_table(header, body, align="l" + "r" * (len(header) - 1))
    print(text)
    for b, c in change.items():
        print(
            f"{b} borders against {borders[0]}: R^2 change mean {c['mean']:+.4f}, largest {c['largest_abs']:.4f}; "
            f"fit CPU x{c['fit_cpu_ratio']:.2f}"
        )
    figures = {"borders": borders, "repeats": args.repeats, "scopes": rows, "change": change}
    path = write_result(
        "surrogate_settings", {"benchmark": "surrogate_settings", "machine": machine, "figures": figures, "table": text}
    )
    print(f"written to {path}")


if __name__ == "__main__":
    main()
