"""The practitioner's stages on the published 9,600 rows: their figures and their cost.

The stage on its own, outside ``run_analysis`` (which runs it on the statistics' own fold models):
for each algorithm's surrogate (CatBoost with the pipeline's parameters, task and direction as
categorical features, 5-fold CV grouped by configuration), this script runs

- the tunability game from SB3's defaults per context and over all contexts, with delete-d
  jackknife intervals over the 5 fold models, and the ablation path to the incumbent;
- fANOVA shares beside mean |SHAP| and grouped permutation importance (out of fold);
- leave-one-task-out and leave-one-direction-out ranking scores, Kendall's W of the per-context
  importance rankings and the cross-context transfer of configuration rankings;
- Mondrian split-conformal intervals (90%);
- the best configuration under each target, and the importance ranks across targets;

and times each stage against one bare CatBoost fit on the 9,600 rows measured in the same run.
It writes ``benchmarks/results/practice_stages.json`` and ``practice_stages.md``. Usage::

    nice python benchmarks/bench_practice_stages.py [--data ../shared/data/shap-rlrobo] [--quick] [--render]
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
from typing import Any

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, machine_info, median, write_result

from shaprl_ray.store.importers import published_data

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = published_data(REPO)
FOLDS = 5


def _predictor(model: Any, features: Any) -> Any:
    from shaprl_ray.analysis.surrogate import design_matrix

    return lambda rows: np.asarray(model.predict(design_matrix(rows, features)))


def _fitter(params: Any, without: str = "") -> Any:
    from shaprl_ray.analysis.surrogate import FeatureSet, design_matrix, feature_set, fit_catboost

    def fit(rows: pd.DataFrame, y: np.ndarray) -> Any:
        found = feature_set(rows)
        features = FeatureSet(tuple(c for c in found.categorical if c != without), found.numeric)
        return _predictor(fit_catboost(design_matrix(rows, features), y, features, params), features)

    return fit


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shap-rlrobo folder (default: %(default)s)")
    parser.add_argument("--quick", action="store_true", help="fewer candidates, grid points and permutations")
    parser.add_argument("--render", action="store_true", help="only rewrite the .md from the last .json")
    args = parser.parse_args()
    if args.render:
        print(write_markdown(json.loads((RESULTS / "practice_stages.json").read_text())["figures"]))
        return
    if not args.data.is_dir():
        sys.exit(f"bench_practice_stages: the published dataset is not at {args.data}; pass --data <folder>")

    from catboost import CatBoostRegressor

    from shaprl_ray.analysis.explanation import shap_values
    from shaprl_ray.analysis.options import PracticeOptions, SurrogateParams
    from shaprl_ray.analysis.pipeline import load
    from shaprl_ray.analysis.practice import FittedScope, assemble, jackknife, practice_stage
    from shaprl_ray.analysis.surrogate import design_matrix, feature_set, fit_catboost, repeated_folds
    from shaprl_ray.analysis.targets import target_values
    from shaprl_ray.store.importers import import_shap_rlrobo
    from shaprl_ray.vocab import ALGORITHMS, HYPERPARAMETERS, TABLE1

    machine = machine_info()
    params = SurrogateParams()
    seconds: dict[str, float] = defaultdict(float)

    with tempfile.TemporaryDirectory(prefix="bench-practice-") as tmp:
        import_shap_rlrobo(args.data, Path(tmp) / "dataset")
        frame, y_gap, _, _ = load(Path(tmp) / "dataset", "gap")

    def bare_fit() -> float:
        X = frame[["algorithm", *HYPERPARAMETERS]].copy()
        X[list(HYPERPARAMETERS)] = X[list(HYPERPARAMETERS)].astype(float)
        t = time.perf_counter()
        model = CatBoostRegressor(
            iterations=params.iterations,
            learning_rate=params.learning_rate,
            depth=params.depth,
            random_seed=params.seed,
            thread_count=params.threads,
            one_hot_max_size=16,
            allow_writing_files=False,
            verbose=0,
        )
        model.fit(X, y_gap.to_numpy(), cat_features=["algorithm"])
        return time.perf_counter() - t

    before = [bare_fit() for _ in range(3)]
    options = PracticeOptions(candidates=300, grid_points=8, permutations=199) if args.quick else PracticeOptions()
    interval = functools.partial(jackknife, held_out_share=1 / FOLDS)
    orient = {"gap": True, "j_target": False, "j_source": False, "transfer_ratio": False}
    results = {}
    for algorithm in ALGORITHMS:
        mask = (frame["algorithm"] == algorithm).to_numpy()
        rows = frame[mask].reset_index(drop=True)
        y = y_gap[mask].to_numpy(dtype=float)
        features = feature_set(rows)
        X = design_matrix(rows, features)
        t = time.perf_counter()
        oof = np.empty_like(y)
        folds = []
        for train, test in repeated_folds(rows["config_id"].to_numpy(), FOLDS, 1, params.seed)[0]:
            fold = _predictor(fit_catboost(X.iloc[train], y[train], features, params), features)
            folds.append((fold, test))
            oof[test] = fold(rows.iloc[test])
        model = fit_catboost(X, y, features, params)
        mean_abs = np.abs(shap_values(model, X, features).values).mean(axis=0)
        others = {}
        for target in ("j_target", "j_source", "transfer_ratio"):
            # J_source is no analysis target of its own; its column is the measured source return.
            values = frame["j_source"] if target == "j_source" else target_values(frame, target)
            yt = values[mask].to_numpy(dtype=float)
            ok = np.isfinite(yt)
            others[target] = _predictor(fit_catboost(X[ok], yt[ok], features, params), features)
        fitted = FittedScope(
            algorithm=algorithm,
            rows=rows,
            y=y,
            predict=_predictor(model, features),
            folds=folds,
            oof=oof,
            refit=lambda column: _fitter(params, column),
            mean_abs_shap=dict(zip(features.names, mean_abs, strict=True)),
            others=others,
        )
        seconds["surrogates (5-fold CV, full fit, SHAP, other targets)"] += time.perf_counter() - t
        t = time.perf_counter()
        results[algorithm] = practice_stage(fitted, TABLE1[algorithm], "gap", orient, interval, options)
        seconds["practice stage"] += time.perf_counter() - t
        print(f"{algorithm}: done ({sum(seconds.values()):.0f} s so far)", flush=True)
    after = [bare_fit() for _ in range(3)]
    section = assemble(results, options)
    bare = median(before + after)
    total = sum(seconds.values())
    figures = {
        "rows": len(frame),
        "quick": args.quick,
        "bare_catboost_fit_s": bare,
        "bare_fits_s": {"before": before, "after": after},
        "stages_s": dict(seconds),
        "ratio_stage_to_bare_fit": seconds["practice stage"] / bare,
        "ratio_total_to_bare_fit": total / bare,
        "practice": section.model_dump(mode="json"),
    }
    write_result("practice_stages", {"benchmark": "practice_stages", "machine": machine, "figures": figures})
    print(write_markdown(figures))


def write_markdown(figures: dict[str, Any]) -> str:
    """``practice_stages.md`` from the figures of ``practice_stages.json``; returns its text."""
    from shaprl_ray.analysis.summary import PracticeSection
    from shaprl_ray.report.markdown import readme_tables

    section = PracticeSection.model_validate(figures["practice"])
    seconds = figures["stages_s"]
    text = [
        "# The practitioner's stages on the published data",
        "",
        "Generated by `python benchmarks/bench_practice_stages.py`: the gap, one CatBoost surrogate per algorithm",
        f"(5-fold CV grouped by configuration; intervals: delete-d jackknife over the {FOLDS} fold models).",
        "",
        *readme_tables(section, "gap, return units"),
        "",
        f"The stage took {seconds['practice stage']:.0f} s = {figures['ratio_stage_to_bare_fit']:.0f} bare CatBoost "
        f"fits of the 9,600 rows ({figures['bare_catboost_fit_s']:.2f} s each in the same run); "
        f"with its surrogates {sum(seconds.values()):.0f} s.",
    ]
    (RESULTS / "practice_stages.md").write_text("\n".join(text) + "\n")
    return "\n".join(text)


if __name__ == "__main__":
    main()
