"""``shaprl validate``: plan the selections' trials, train them through the sweep, judge them."""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from shaprl_ray.analysis.options import SurrogateParams
from shaprl_ray.analysis.summary import Summary, ValidationReport, write_validation
from shaprl_ray.analysis.targets import get_target, reference_returns
from shaprl_ray.errors import ShaprlError
from shaprl_ray.store.results import ResultStore, is_uri, read_results
from shaprl_ray.study.plan import PlanRow
from shaprl_ray.study.study import Resources, SensitivityOptions
from shaprl_ray.validation.plan import (
    VALIDATION_PLAN_FILE,
    AnalysedStudy,
    Arm,
    References,
    analysed_study,
    best_measured,
    engine_warnings,
    load_selections,
    outside,
    trust_warnings,
    validation_plan,
)
from shaprl_ray.validation.statistics import conformal_half_widths, validation_report
from shaprl_ray.vocab import HYPERPARAMETERS, TABLE1, TESTBEDS

logger = logging.getLogger(__name__)


def run_validation(
    analysis_dir: str | Path,
    out: str | Path,
    *,
    dataset: str | Path | None = None,
    seeds: int = 3,
    random_configs: int = 10,
    train_steps: int | None = None,
    eval_episodes: int | None = None,
    target: str | None = None,
    scopes: Iterable[str] | None = None,
    contexts: Iterable[str] | None = None,
    seed: int = 0,
    resources: Resources | None = None,
    max_concurrent: int | None = None,
    address: str | None = None,
    progress: str = "bar",
) -> ValidationReport:
    """Train the selections of ``analysis_dir`` and their comparison arms into ``out``; write the
    report, ``<out>/validation.json`` (:func:`~shaprl_ray.validation.output.write_markdown` renders it).

    Budgets default to the analysed study's (``summary.json`` ``study``); a rerun on the same
    ``out`` trains only the trials that have no row yet. ``report.complete`` is False (and there
    is no verdict) where planned trials have no row.

    :param dataset: the analysed dataset (default: the one ``summary.json`` names): its best
        measured configurations, its engines and its ``study.toml`` (space, SB3 settings).
    """
    if is_uri(out):
        raise ShaprlError(f"--out {out}: validation writes its report with local file I/O; give a (shared) folder")
    from shaprl_ray.training.sweep import RunOptions, TrialOptions, run_plan  # torch and Ray: only to train

    selections, summary = load_selections(analysis_dir)
    if scopes is not None:
        scopes = set(scopes)
        selections = [s for s in selections if s["scope"] in scopes]
        if not selections:
            raise ShaprlError(f"no selection of scope(s) {sorted(scopes)} in {analysis_dir}")
    refuse_declared(summary, selections)
    dataset = dataset or summary.dataset
    try:
        analysed = analysed_study(dataset)
    except ShaprlError as exc:
        raise ShaprlError(f"the analysed dataset: {exc} (pass --dataset)") from None
    train_steps = train_steps or _single(summary.study.train_steps, "train_steps")
    if train_steps is None:
        raise ShaprlError(f"{analysis_dir}: the analysed study records no train_steps; pass --train-steps")
    eval_episodes = eval_episodes or _single(summary.study.eval_episodes, "eval_episodes") or 10
    target = target or summary.target.name
    get_target(target)
    # The transfer ratio's scale comes from the analysed study's returns, not the validation's few.
    refs: References | None = None
    if target == "transfer_ratio":
        recorded = summary.target.references or {}
        refs = {(k.split("/")[0], k.split("/")[1]): v for k, v in recorded.items()} or reference_returns(analysed.frame)
    warnings = []
    warnings += trust_warnings(summary, selections)
    for sel in selections:
        left = outside(sel["config"], analysed.space(sel["algorithm"]))
        if left:
            warnings.append(
                f"{sel['scope']} {sel['goal']} lies outside the analysed study's space ({', '.join(left)}): "
                "the surrogate extrapolated there"
            )
    covered = [c for s in selections for c in s["by_context"] if contexts is None or c in set(contexts)]
    warnings += engine_warnings(analysed.frame, covered)
    for line in warnings:
        logger.warning("shaprl validate: %s", line)
    rows, plan = validation_plan(
        selections,
        algorithms=summary.study.algorithms,
        seeds=seeds,
        random_configs=random_configs,
        train_steps=train_steps,
        eval_episodes=eval_episodes,
        spaces={a: analysed.space(a) for a in {*summary.study.algorithms, *(s["algorithm"] for s in selections)}},
        incumbents=best_measured(analysed.frame, target, refs),
        seed=seed,
        contexts=contexts,
        study=f"validate-{Path(analysis_dir).name}",
    )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    store = ResultStore(out)
    have = store.statuses()
    _check_rows_match(store, rows, have)
    store.put(
        store.path(VALIDATION_PLAN_FILE), json.dumps({"target": target, **plan}, indent=1, sort_keys=True).encode()
    )
    todo = [row for row in rows if row["trial_id"] not in have]
    run_plan(
        todo,
        out,
        TrialOptions(sb3=analysed.sb3, resources=resources or Resources(), sensitivity=_sensitivity(target, analysed)),
        RunOptions(max_concurrent=max_concurrent, address=address, name="validate", progress=progress),
        already_done=len(rows) - len(todo),
    )
    widths, level = conformal_half_widths(summary)
    predictions = control_predictions(dataset, summary, plan["arms"], target) if widths else {}
    report = validation_report(
        read_results(out),
        plan,
        target,
        refs,
        analysis=str(analysis_dir),
        dataset=str(dataset),
        space_source=analysed.space_source,
        warnings=warnings,
        conformal=widths,
        conformal_level=level,
        predictions=predictions,
    )
    write_validation(report, out)
    return report


def refuse_declared(summary: Summary, selections: Sequence[Mapping[str, Any]]) -> None:
    """Raise :class:`ShaprlError` in one line for what ``validate`` cannot train: rows of a testbed a
    study declared (validate trains in the twin's environments), or a selection of an algorithm
    beyond Table 1 (its space and SB3 defaults are Table 1's)."""
    declared = [t for t in summary.study.versions.get("testbed", []) if t not in TESTBEDS]
    if declared:
        raise ShaprlError(
            f"the analysed rows are of the declared testbed {declared[0]}: validate trains in the built-in "
            "testbeds' environments; sweep the selected configurations as a study of that testbed instead"
        )
    beyond = sorted({s["algorithm"] for s in selections} - set(TABLE1))
    if beyond:
        raise ShaprlError(
            f"{beyond[0]} is an algorithm beyond Table 1, which validate does not train; "
            "leave its scope out with --scopes, or sweep its selected configurations as a study of its own"
        )


def _check_rows_match(store: ResultStore, rows: Sequence[PlanRow], have: Mapping[str, str]) -> None:
    """Refuse an ``out`` whose rows were trained under another plan (seed, budget or configuration)."""
    if not any(row["trial_id"] in have for row in rows):
        return
    existing = store.read().set_index("trial_id")
    columns = ["seed", "train_steps", "eval_episodes", *HYPERPARAMETERS]
    for row in rows:
        if row["trial_id"] not in existing.index:
            continue
        old, planned = existing.loc[row["trial_id"]], dict[str, Any](row)
        for name in columns:
            a, b = planned.get(name), old[name]
            same = (a is None and pd.isna(b)) or (a is not None and not pd.isna(b) and math.isclose(float(a), float(b)))
            if not same:
                raise ShaprlError(
                    f"{store.location}: trial {row['trial_id']} was trained with {name}={b}, the plan says {a}; "
                    "another --seed, --seeds, budget or analysis wrote there: choose another --out"
                )


def _sensitivity(target: str, analysed: AnalysedStudy) -> SensitivityOptions | None:
    # Validating a sensitivity selection needs S(theta) of the fresh policies, measured as in the study.
    if target != "sensitivity":
        return None
    if analysed.study is not None:
        measured = analysed.study.sensitivity
        return SensitivityOptions(enabled=True, delta=measured.delta, episodes=measured.episodes)
    return SensitivityOptions(enabled=True)


def _single(values: Any, name: str) -> int | None:
    if values is None:
        return None
    values = values if isinstance(values, list) else [values]
    if len(values) != 1:
        raise ShaprlError(f"the analysed study has several {name} {values}; pass --{name.replace('_', '-')}")
    return int(values[0])


def control_predictions(
    dataset: str | Path, summary: Summary, arms: Mapping[str, Arm], target: str
) -> dict[str, float]:
    """The analysis's prediction for every random control (config_id), in its context: each
    algorithm's surrogate refitted as the analysis fitted it (its rows of the analysed dataset, its
    settings), the one fit per algorithm the conformal intervals' coverage on the controls needs."""
    from shaprl_ray.analysis.pipeline import load
    from shaprl_ray.analysis.surrogate import design_matrix, feature_set, fit_catboost, pool

    frame, y, _, _ = load(dataset, target)
    settings = summary.options.surrogate.model_dump()
    params = SurrogateParams(**{k: settings[k] for k in SurrogateParams.__dataclass_fields__ if k in settings})
    out: dict[str, float] = {}
    for algorithm in sorted({arm["algorithm"] for arm in arms.values() if arm["arm"] == "random"}):
        mask = (frame["algorithm"] == algorithm).to_numpy()
        ids = sorted(c for c, arm in arms.items() if arm["arm"] == "random" and arm["algorithm"] == algorithm)
        if mask.sum() < 2 or not ids:
            continue
        rows = frame[mask].reset_index(drop=True)
        features = feature_set(rows)
        model = fit_catboost(design_matrix(rows, features), y[mask].to_numpy(dtype=float), features, params)
        controls = pd.DataFrame(
            [
                {
                    **dict.fromkeys(HYPERPARAMETERS, math.nan),
                    **arms[c]["config"],
                    "algorithm": algorithm,
                    "task": arms[c]["context"].split("/")[0],
                    "direction": arms[c]["context"].split("/")[1],
                }
                for c in ids
            ]
        )
        extra = [f for f in features.categorical if f not in controls]
        if extra:  # a feature the plan does not set (a pooled setup): no prediction to check
            continue
        predicted = model.predict(pool(design_matrix(controls, features), features))
        out.update({c: float(v) for c, v in zip(ids, predicted, strict=True)})
    return out
