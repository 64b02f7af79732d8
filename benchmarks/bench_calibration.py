"""Calibration of the importance test: false positives on noise features over many null datasets.

    python benchmarks/bench_calibration.py [--data ../shared/data/shap-rlrobo] [--replicates 2] [--repeats 5]

Each null dataset is one algorithm x task x direction cell of the published study (100
configurations x 3 seeds, its real gap) with every hyperparameter but ``learning_rate`` permuted
across the configurations (seeds together, a fresh permutation per replicate): those become noise
features in a dataset whose target still has real structure (``learning_rate``, seed noise, the
published data's tails). The analysis's own pieces then run on it: the repeated grouped folds,
CatBoost fits at the default settings, :func:`~shaprl_ray.analysis.heldout_importance.permuted_increase`
on every fold model and :func:`~shaprl_ray.analysis.heldout_importance.heldout_test`.

The figure: the share of noise features with p <= level, over the level, at alpha = 0.05 and at
Holm's first thresholds for a family of 4 features (an algorithm's scope: 0.0125) and of 13 (the
pooled scope: 0.0038), with a 95% Clopper-Pearson interval; the goal is <= 1.1x nominal. Writes
``benchmarks/results/calibration.json``; ``docs/generate.py`` puts its table in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import functools
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from _common import machine_info, write_result
from scipy import stats

from shaprl_ray.analysis.heldout_importance import heldout_test, permute_within, permuted_increase
from shaprl_ray.analysis.options import AnalysisOptions
from shaprl_ray.analysis.pipeline import load
from shaprl_ray.analysis.surrogate import design_matrix, feature_set, fit_catboost, pool, repeated_folds
from shaprl_ray.common import markdown_table, seeded_rng
from shaprl_ray.store.importers import import_shap_rlrobo, published_data
from shaprl_ray.vocab import TABLE1

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = published_data(REPO)
KEPT = "learning_rate"  # the one hyperparameter left as measured
ALPHA = 0.05
LEVELS = {"alpha = 0.05": ALPHA, "Holm's first, 4 features": ALPHA / 4, "Holm's first, 13 features": ALPHA / 13}


def _predict(model: Any, features: Any, X: Any) -> np.ndarray:
    return np.asarray(model.predict(pool(X, features)))


def null_pvalues(frame, y, algorithm: str, task: str, direction: str, replicate: int, options) -> list[float]:
    """The held-out test's p of every permuted hyperparameter of one null dataset."""
    cell = (frame["algorithm"] == algorithm) & (frame["task"] == task) & (frame["direction"] == direction)
    rows, ys = frame[cell].reset_index(drop=True), y[cell].to_numpy(dtype=float)
    groups = rows["config_id"].to_numpy()
    _, first, configuration = np.unique(groups, return_index=True, return_inverse=True)
    noise = [h for h in TABLE1[algorithm] if h != KEPT]
    for h in noise:  # a permutation of the configurations: the feature keeps its values, loses its relation
        order = permute_within(
            np.zeros(len(first)), seeded_rng(options.seed, "calibration", algorithm, task, direction, h, str(replicate))
        )
        rows[h] = rows[h].to_numpy()[first[order][configuration]]
    features = feature_set(rows)
    X = design_matrix(rows, features)
    strata = {f: np.zeros(len(rows)) for f in features.names}  # one cell: no categorical varies in it
    params = options.surrogate
    folds = repeated_folds(groups, options.folds, options.repeats, options.seed + replicate)
    out = []
    for r, repeat in enumerate(folds):
        for k, (train, test) in enumerate(repeat):
            model = fit_catboost(X.iloc[train].reset_index(drop=True), ys[train], features, params)
            increase = permuted_increase(
                functools.partial(_predict, model, features),
                X.iloc[test].reset_index(drop=True),
                ys[test],
                groups[test],
                {f: strata[f][test] for f in features.names},
                features.names,
                options.seed + replicate,
                algorithm,
                task,
                direction,
                str(r),
                str(k),
            )
            out.append((configuration[test], increase))
    tests = heldout_test(out, [len(train) for repeat in folds for train, _ in repeat])
    return [t.p for f, t in zip(features.names, tests, strict=True) if f in noise]


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    a = (1 - level) / 2
    low = float(stats.beta.ppf(a, k, n - k + 1)) if k else 0.0
    high = float(stats.beta.ppf(1 - a, k + 1, n - k)) if k < n else 1.0
    return low, high


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", default=str(DEFAULT_DATA), help="folder of the published per-seed CSVs")
    parser.add_argument("--replicates", type=int, default=2, help="null datasets per algorithm x task x direction")
    parser.add_argument("--repeats", type=int, default=AnalysisOptions().repeats, help="repeats of the K-fold CV")
    args = parser.parse_args()
    options = AnalysisOptions(repeats=args.repeats, forest_repeats=1)
    start, info = time.perf_counter(), machine_info()
    with tempfile.TemporaryDirectory() as tmp:
        import_shap_rlrobo(args.data, Path(tmp) / "data")
        frame, y, _, _ = load(Path(tmp) / "data", "gap")
    cells = frame[["algorithm", "task", "direction"]].drop_duplicates().sort_values(["algorithm", "task", "direction"])
    p: list[float] = []
    for replicate in range(args.replicates):
        for algorithm, task, direction in cells.itertuples(index=False):
            p += null_pvalues(frame, y, algorithm, task, direction, replicate, options)
        print(
            f"replicate {replicate + 1}/{args.replicates}: {len(p)} noise features, {time.perf_counter() - start:.0f} s"
        )
    p_arr = np.array(p)
    rows, figures = [], {}
    for name, level in LEVELS.items():
        k, n = int((p_arr <= level).sum()), len(p_arr)
        low, high = clopper_pearson(k, n)
        ratio = k / n / level
        figures[name] = {
            "level": level,
            "false_positives": k,
            "tests": n,
            "ratio": ratio,
            "ratio_low": low / level,
            "ratio_high": high / level,
        }
        rows.append(
            [
                name,
                f"{level:.4f}",
                f"{k} of {n}",
                f"{k / n:.4f}",
                f"**{ratio:.2f}x** [{low / level:.2f}, {high / level:.2f}]",
            ]
        )
    text = markdown_table(["level", "nominal", "false positives", "rate", "rate / nominal [95% interval]"], rows)
    print(text)
    write_result(
        "calibration",
        {
            "machine": info,
            "setup": {
                "replicates": args.replicates,
                "repeats": options.repeats,
                "folds": options.folds,
                "datasets": len(cells) * args.replicates,
                "kept": KEPT,
            },
            "figures": figures,
            "table": text,
            "seconds": time.perf_counter() - start,
        },
    )


if __name__ == "__main__":
    main()
