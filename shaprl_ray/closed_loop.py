"""Closed-loop selection (the paper's Theorem 2, measured): train what the surrogate recommends.

The paper checks its SHAP-guided selection by looking up the sampled configurations nearest to the
predicted best and worst (its Table 2); it never trains them. Here each selected configuration of
an analysis (``<analysis>/summary.json``: best and worst, pooled and per algorithm) is trained for
real with K fresh seeds in every task x direction it was selected for, beside K seeds of R random
configurations from the same Table 1 space (per algorithm; the pooled selection is compared with
all of them), through the sweep's own trial machinery. Validation trials are rows of the results
schema with ``row_kind = "validation"``, so they can feed the next analysis.

Per selected configuration and context the report gives the predicted value, the measured mean
with a 95% t-interval over seeds, and its percentile among the random controls' means. Whether a
selection beat random is a one-sided Mann-Whitney U test of its trials against the controls'
trials in the same contexts (alternative: better for ``best``, worse for ``worst``), at 5%.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from shaprl_ray.analysis.summary import Summary, read_summary
from shaprl_ray.analysis.targets import get_target, target_values, transfer_ratio
from shaprl_ray.common import seeded_rng
from shaprl_ray.errors import ShaprlError
from shaprl_ray.store.results import ResultStore, is_uri, read_results
from shaprl_ray.study import space
from shaprl_ray.study.plan import PlanRow, plan_row
from shaprl_ray.study.study import Resources, SensitivityOptions
from shaprl_ray.vocab import ALGORITHMS, python_config

ROLES_FILE = "validation_plan.json"
REPORT_JSON = "validation.json"
REPORT_MD = "validation.md"


def load_selections(analysis_dir: str | Path) -> tuple[list[dict[str, Any]], Summary]:
    """The selections (as plain dicts with trainable configurations) and the summary of an analysis."""
    summary = read_summary(analysis_dir)
    if not summary.selections:
        raise ShaprlError(f"{analysis_dir}: the analysis selected no configuration")
    selections = [s.model_dump() for s in summary.selections]
    return [{**s, "config": python_config(s["config"])} for s in selections], summary


def _seeds(key: str, seed: int, n: int) -> list[int]:
    rng = seeded_rng(seed, key)
    return [int(s) for s in rng.integers(0, 2**31 - 1, size=n)]


def validation_plan(
    selections: Sequence[Mapping[str, Any]],
    *,
    seeds: int = 3,
    random_configs: int = 10,
    train_steps: int,
    eval_episodes: int,
    seed: int = 0,
    study: str = "validation",
    contexts: Iterable[str] | None = None,
) -> tuple[list[PlanRow], dict[str, dict[str, Any]]]:
    """Plan rows for the selections and their random controls, and each configuration's role.

    :param selections: selections as in ``summary.json`` (scope, goal, algorithm, config, by_context).
    :param seeds: fresh training seeds K per configuration and context.
    :param random_configs: random control configurations R per algorithm and context.
    :param contexts: ``task/direction`` names to validate in (default: all a selection covers).
    :return: (plan rows, {config_id: role}) where a role names the selection or ``random``.
    """
    wanted = set(contexts) if contexts is not None else None
    rows: list[PlanRow] = []
    roles: dict[str, dict[str, Any]] = {}
    control_algorithms: dict[str, set[str]] = {}

    def add(config_id: str, algorithm: str, context: str, config: Mapping[str, Any], role: dict[str, Any]) -> None:
        task, direction = context.split("/")
        roles[config_id] = {**role, "algorithm": algorithm, "context": context, "config": dict(config)}
        for k, s in enumerate(_seeds(config_id, seed, seeds)):
            rows.append(
                plan_row(
                    study,
                    algorithm,
                    task,
                    direction,
                    config,
                    s,
                    train_steps,
                    eval_episodes,
                    row_kind="validation",
                    config_id=config_id,
                    trial_suffix=f"s{k}",
                )
            )

    for sel in selections:
        for context in sel["by_context"]:
            if wanted is not None and context not in wanted:
                continue
            cid = f"val-{sel['scope']}-{sel['goal']}-{context.replace('/', '-')}"
            add(
                cid,
                sel["algorithm"],
                context,
                sel["config"],
                {
                    "role": "selected",
                    "scope": sel["scope"],
                    "goal": sel["goal"],
                    "predicted": sel["by_context"][context],
                },
            )
            controls = ALGORITHMS if sel["scope"] == "pooled" else (sel["algorithm"],)
            control_algorithms.setdefault(context, set()).update(controls)
    for context, algorithms in sorted(control_algorithms.items()):
        for algorithm in sorted(algorithms):
            key = f"val-random-{algorithm}-{context.replace('/', '-')}"
            configs = space.sample(space.restrict(algorithm, {}), random_configs, seeded_rng(seed, key))
            for i, config in enumerate(configs):
                add(f"{key}-r{i:02d}", algorithm, context, config, {"role": "random"})
    if not rows:
        raise ShaprlError("nothing to validate: no selection covers the requested contexts")
    return rows, roles


def run_validation(
    analysis_dir: str | Path,
    out: str | Path,
    *,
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
) -> dict[str, Any]:
    """Train the selections of ``analysis_dir`` and their controls into ``out``; write the report.

    Budgets default to the analysed study's (``summary.json`` ``study``); a rerun on the same
    ``out`` trains only the trials that have no row yet.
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
    train_steps = train_steps or _single(summary.study.train_steps, "train_steps")
    if train_steps is None:
        raise ShaprlError(f"{analysis_dir}: the analysed study records no train_steps; pass --train-steps")
    eval_episodes = eval_episodes or _single(summary.study.eval_episodes, "eval_episodes") or 10
    target = target or summary.target.name
    get_target(target)
    # The transfer ratio's scale comes from the analysed study's returns, not the validation's few.
    references = summary.target.references or {}
    refs: dict[tuple[str, str], float] | None = {
        (k.split("/")[0], k.split("/")[1]): v for k, v in references.items()
    } or None
    rows, roles = validation_plan(
        selections,
        seeds=seeds,
        random_configs=random_configs,
        train_steps=train_steps,
        eval_episodes=eval_episodes,
        seed=seed,
        contexts=contexts,
        study=f"validate-{Path(analysis_dir).name}",
    )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / ROLES_FILE).write_text(json.dumps({"target": target, "roles": roles}, indent=1, sort_keys=True))
    have = ResultStore(out).statuses()
    todo = [row for row in rows if row["trial_id"] not in have]
    # Validating a sensitivity selection needs S(theta) of the fresh policies, measured as in the study.
    sensitivity = None
    if target == "sensitivity":
        settings = summary.sensitivity.settings if summary.sensitivity else None
        sensitivity = SensitivityOptions(enabled=True)
        if settings is not None:
            sensitivity = SensitivityOptions(enabled=True, delta=settings.delta, episodes=settings.episodes)
    run_plan(
        todo,
        out,
        TrialOptions(resources=resources or Resources(), sensitivity=sensitivity),
        RunOptions(max_concurrent=max_concurrent, address=address, name="validate", progress=progress),
        already_done=len(rows) - len(todo),
    )
    report = validation_report(read_results(out), roles, target, refs)
    (out / REPORT_JSON).write_text(json.dumps(report, indent=1, sort_keys=True, default=_json_number))
    (out / REPORT_MD).write_text(render_markdown(report))
    return report


def _single(values: Any, name: str) -> int | None:
    if values is None:
        return None
    values = values if isinstance(values, list) else [values]
    if len(values) != 1:
        raise ShaprlError(f"the analysed study has several {name} {values}; pass --{name.replace('_', '-')}")
    return int(values[0])


def _json_number(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(type(value))


def _t_interval(values: np.ndarray) -> tuple[float, float]:
    if len(values) < 2:
        return (math.nan, math.nan)
    half = stats.t.ppf(0.975, len(values) - 1) * values.std(ddof=1) / math.sqrt(len(values))
    return (float(values.mean() - half), float(values.mean() + half))


def validation_report(
    frame: pd.DataFrame,
    roles: Mapping[str, Mapping[str, Any]],
    target: str,
    refs: Mapping[tuple[str, str], float] | None = None,
) -> dict[str, Any]:
    """Compare every selected configuration with the random controls (see the module docstring).

    :param refs: the transfer ratio's reference returns per (task, engine); default: this frame's.
    """
    t = get_target(target)
    frame = frame[frame["config_id"].isin(roles)].copy()
    if target == "transfer_ratio" and refs:
        frame["value"] = transfer_ratio(frame, dict(refs))
    else:
        frame["value"] = target_values(frame, target)
    ok = frame[(frame["status"] == "ok") & frame["value"].notna()]
    failed = int((frame["status"] != "ok").sum())
    controls = {cid: role for cid, role in roles.items() if role["role"] == "random"}
    control_means = ok[ok["config_id"].isin(controls)].groupby("config_id")["value"].mean()
    better = (lambda a, b: a < b) if t.lower_is_better else (lambda a, b: a > b)
    entries: list[dict[str, Any]] = []
    by_selection: dict[tuple[str, str], dict[str, list[float]]] = {}
    for cid, role in sorted(roles.items()):
        if role["role"] != "selected":
            continue
        values = ok.loc[ok["config_id"] == cid, "value"].to_numpy(dtype=float)
        peers = [
            c
            for c, r in controls.items()
            if r["context"] == role["context"] and (role["scope"] == "pooled" or r["algorithm"] == role["algorithm"])
        ]
        peer_means = control_means.reindex(peers).dropna().to_numpy()
        mean = float(values.mean()) if len(values) else math.nan
        percentile = (
            float(np.mean([better(mean, m) for m in peer_means])) if len(peer_means) and len(values) else math.nan
        )
        entries.append(
            {
                "scope": role["scope"],
                "goal": role["goal"],
                "algorithm": role["algorithm"],
                "context": role["context"],
                "config": role["config"],
                "predicted": role["predicted"],
                "measured_mean": mean,
                "ci95": _t_interval(values),
                "n_seeds": len(values),
                "n_controls": len(peer_means),
                "better_than_share_of_random": percentile,
            }
        )
        key = (role["scope"], role["goal"])
        peer_values = ok.loc[ok["config_id"].isin(peers), "value"].to_numpy(dtype=float)
        acc = by_selection.setdefault(key, {"selected": [], "random": []})
        acc["selected"].extend(values.tolist())
        acc["random"].extend(peer_values.tolist())
    verdicts = []
    for (scope, goal), acc in sorted(by_selection.items()):
        wants_better = goal == "best"
        # "less" means the selection's values tend to be smaller than the controls'.
        alternative = "less" if (t.lower_is_better == wants_better) else "greater"
        if len(acc["selected"]) and len(acc["random"]):
            p = float(stats.mannwhitneyu(acc["selected"], acc["random"], alternative=alternative).pvalue)
        else:
            p = math.nan
        verdicts.append(
            {
                "scope": scope,
                "goal": goal,
                "n_selected_trials": len(acc["selected"]),
                "n_random_trials": len(acc["random"]),
                "selected_mean": float(np.mean(acc["selected"])) if acc["selected"] else math.nan,
                "random_mean": float(np.mean(acc["random"])) if acc["random"] else math.nan,
                "test": "one-sided Mann-Whitney U, alternative: selection "
                f"{'better' if wants_better else 'worse'} than random",
                "p_value": p,
                "beats_random": bool(p < 0.05) if not math.isnan(p) else None,
            }
        )
    return {
        "target": target,
        "lower_is_better": t.lower_is_better,
        "failed_trials": failed,
        "configurations": entries,
        "verdicts": verdicts,
    }


def render_markdown(report: Mapping[str, Any]) -> str:
    """The validation report as a Markdown page."""
    better = "lower" if report["lower_is_better"] else "higher"
    lines = [
        f"# Closed-loop validation ({report['target']}, {better} is better)",
        "",
        "| scope | goal | algorithm | context | predicted | measured mean | 95% CI | seeds | better than random |",
        "|---|---|---|---|---:|---:|---|---:|---:|",
    ]
    for e in report["configurations"]:
        lo, hi = e["ci95"]
        lines.append(
            f"| {e['scope']} | {e['goal']} | {e['algorithm']} | {e['context']} | {e['predicted']:.2f} | "
            f"{e['measured_mean']:.2f} | [{lo:.2f}, {hi:.2f}] | {e['n_seeds']} | "
            f"{e['better_than_share_of_random']:.0%} of {e['n_controls']} |"
        )
    lines += [
        "",
        "| scope | goal | selected mean | random mean | test | p | verdict |",
        "|---|---|---:|---:|---|---:|---|",
    ]
    for v in report["verdicts"]:
        if v["beats_random"] is None:
            verdict = "not testable"
        elif v["goal"] == "best":
            verdict = "beats random" if v["beats_random"] else "does not beat random"
        else:
            verdict = "worse than random, as predicted" if v["beats_random"] else "not worse than random"
        lines.append(
            f"| {v['scope']} | {v['goal']} | {v['selected_mean']:.2f} | {v['random_mean']:.2f} | {v['test']} | "
            f"{v['p_value']:.3g} | {verdict} |"
        )
    if report["failed_trials"]:
        lines += ["", f"{report['failed_trials']} trial(s) failed and are left out."]
    return "\n".join(lines) + "\n"
