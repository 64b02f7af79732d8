"""The validation plan: which configurations are trained in which context, with which seeds.

**Design.** The unit of replication is the configuration. In a context (task x direction) every
configuration gets the same K training seeds. The arms of a context:

- ``selected``: each selection that covers the context;
- ``random``: R configurations per algorithm, drawn from the analysed study's space (its
  ``study.toml``, i.e. Table 1 as its ``[space.*]`` narrowed; Table 1 where the dataset has none);
  a per-algorithm selection is compared with its algorithm's, a pooled one with those of every
  algorithm the analysis saw;
- ``default``: SB3's constructor defaults for the selection's algorithm (labelled where they lie
  outside Table 1 or the study's space; SAC's ``ent_coef="auto"`` is no number the dataset can
  hold, so SAC has no default arm);
- ``incumbent``: the analysed dataset's configuration with the best seed-mean target in the
  context (of the selection's algorithm; of any algorithm for a pooled selection), trained again
  with the fresh seeds, which removes its winner's curse.

A failed trial (or one whose target cannot be computed) counts as the worst value measured in its
context, and failure rates are reported per arm.
"""

from __future__ import annotations

import inspect
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypedDict

import numpy as np
import pandas as pd

from shaprl_ray.analysis.summary import Summary, read_summary
from shaprl_ray.analysis.targets import get_target, target_values, transfer_ratio
from shaprl_ray.common import seeded_rng
from shaprl_ray.errors import ShaprlError
from shaprl_ray.store.results import ResultStore, read_results
from shaprl_ray.study import space
from shaprl_ray.study.plan import PlanRow, plan_row
from shaprl_ray.study.study import Study, parse_study
from shaprl_ray.vocab import GOALS, TABLE1, Range, applicable, engines_of, env_id, python_config

#: A validation folder's plan: its seeds per context and its arms by config id, with the target
#: (a sweep folder's plan is :data:`~shaprl_ray.store.results.PLAN_FILE`).
VALIDATION_PLAN_FILE = "validation_plan.json"
#: The dataset's provenance of a trial trained by this project (``shaprl_ray.training.trial``).
NATIVE = "shaprl-ray"

#: The transfer ratio's reference returns per (task, engine).
References = Mapping[tuple[str, str], float]


class Arm(TypedDict, total=False):
    """One configuration of the plan in one context (``validation_plan.json``'s ``arms``)."""

    arm: str
    label: str
    algorithm: str
    context: str
    config: dict[str, Any]
    # selected arms only: what they are compared with
    scope: str
    goal: str
    predicted: float | None
    controls: list[str]
    default: str | None
    incumbent: str | None
    # incumbents only
    source_config_id: str
    recorded: float | None


@dataclass(frozen=True)
class AnalysedStudy:
    """What ``validate`` needs from the analysed dataset."""

    frame: pd.DataFrame
    """Its study rows."""
    study: Study | None
    """Its resolved ``study.toml``; None where the dataset folder has none (an import, a file)."""
    space_source: str
    sb3: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    def space(self, algorithm: str) -> dict[str, Range]:
        """The space the analysed study sampled ``algorithm`` from."""
        return self.study.search_space(algorithm) if self.study else space.restrict(algorithm, {})


def load_selections(analysis_dir: str | Path) -> tuple[list[dict[str, Any]], Summary]:
    """The selections (as plain dicts with trainable configurations) and the summary of an analysis."""
    summary = read_summary(analysis_dir)
    if not summary.selections:
        raise ShaprlError(f"{analysis_dir}: the analysis selected no configuration")
    # The best and the worst make the validation's contrast; the robust pick is the first screen's
    selections = [s.model_dump() for s in summary.selections if s.goal in GOALS]
    return [{**s, "config": python_config(s["config"])} for s in selections], summary


def analysed_study(dataset: str | Path) -> AnalysedStudy:
    """The study rows of ``dataset`` and, where its folder has one, its ``study.toml``."""
    frame = read_results(dataset)
    frame = frame[frame["row_kind"] == "study"].reset_index(drop=True)
    if frame.empty:
        raise ShaprlError(f"{dataset}: no study rows")
    text = ResultStore(dataset).read_study_file()
    if text is None:
        return AnalysedStudy(frame, None, "Table 1 (the dataset has no study.toml)")
    study = parse_study(tomllib.loads(text), source=f"{dataset}/study.toml")
    return AnalysedStudy(frame, study, f"study.toml of {dataset}", study.sb3)


def sb3_default(algorithm: str, ranges: Mapping[str, Range]) -> tuple[dict[str, Any] | None, str]:
    """SB3's constructor defaults of ``algorithm``'s Table 1 hyperparameters, and the arm's label.

    :param ranges: the analysed study's space of ``algorithm`` (the label says if the default leaves it).
    :return: (config, label), or (None, why) where a default is not a number (SAC's ``"auto"``).
    """
    import stable_baselines3

    params = inspect.signature(getattr(stable_baselines3, algorithm).__init__).parameters
    config = {name: params[name].default for name in applicable(algorithm)}
    odd = [name for name, value in config.items() if isinstance(value, bool) or not isinstance(value, (int, float))]
    if odd:
        return None, f"SB3's {algorithm} default {odd[0]}={config[odd[0]]!r} is no number the dataset can hold"
    if any(not TABLE1[algorithm][name].contains(value) for name, value in config.items()):
        return python_config(config), "SB3 default (outside Table 1)"
    if any(not ranges[name].contains(value) for name, value in config.items()):
        return python_config(config), "SB3 default (outside the study's space)"
    return python_config(config), "SB3 default"


def outside(config: Mapping[str, Any], ranges: Mapping[str, Range]) -> list[str]:
    """``name=value`` of every hyperparameter of ``config`` outside ``ranges``."""
    return [f"{name}={value:g}" for name, value in config.items() if not ranges[name].contains(value)]


def row_values(frame: pd.DataFrame, target: str, refs: References | None) -> pd.Series:
    """The target of every row; NaN for failed rows and where it cannot be computed."""
    values = pd.Series(np.nan, index=frame.index)
    ok = frame["status"] == "ok"
    if ok.any():
        rows = frame[ok]
        values[ok] = (
            transfer_ratio(rows, dict(refs)) if target == "transfer_ratio" and refs else target_values(rows, target)
        )
    return values


def scored(values: pd.Series, contexts: pd.Series, lower_is_better: bool) -> pd.Series:
    """``values`` with every missing one replaced by the worst value of its context."""
    worst = values.groupby(contexts).transform("max" if lower_is_better else "min")
    return values.fillna(worst).fillna(0.0)  # a context where everything failed: all equal


def best_measured(
    frame: pd.DataFrame, target: str, refs: References | None = None
) -> dict[tuple[str, str | None], Arm]:
    """The analysed dataset's best measured configuration per (context, algorithm), and per context
    over all algorithms (algorithm None): best seed mean, failures counted as the context's worst."""
    t = get_target(target)
    rows = frame.assign(context=frame["task"] + "/" + frame["direction"])
    rows["value"] = scored(row_values(rows, target, refs), rows["context"], t.lower_is_better)
    means = rows.groupby(["context", "algorithm", "config_id"])["value"].mean().reset_index()
    means = means.sort_values(["value", "config_id"], ascending=[t.lower_is_better, True])
    first = rows.drop_duplicates("config_id").set_index("config_id")

    def pick(group: pd.DataFrame) -> Arm:
        best = group.iloc[0]  # the groups keep the sorted order
        cid, algorithm = str(best["config_id"]), str(best["algorithm"])
        return Arm(
            arm="incumbent",
            label=f"best measured ({cid})",
            algorithm=algorithm,
            context=str(best["context"]),
            config=python_config({name: first.at[cid, name] for name in applicable(algorithm)}),
            source_config_id=cid,
            recorded=float(best["value"]),
        )

    out: dict[tuple[str, str | None], Arm] = {
        (str(c), str(a)): pick(g) for (c, a), g in means.groupby(["context", "algorithm"])
    }
    out.update({(str(c), None): pick(g) for c, g in means.groupby("context")})
    return out


def trust_warnings(summary: Summary, selections: Iterable[Mapping[str, Any]]) -> list[str]:
    """One line per scope of ``selections`` whose surrogate is not informative: its selections rest
    on a model that predicts held-out configurations no better than permuted hyperparameters do."""
    warnings = []
    for scope in sorted({sel["scope"] for sel in selections}):
        score = summary.surrogate(scope)
        if score is not None and not score.informative:
            p = "n/a" if score.p_permutation is None else f"{score.p_permutation:.2g}"
            low = "n/a" if score.cv_r2_low is None else f"{score.cv_r2_low:.3g}"
            warnings.append(
                f"the {scope} surrogate is not trusted (permutation p {p} from {score.permutations} permutations, "
                f"CV R^2 lower end {low}): its selections are no better founded than random configurations"
            )
    return warnings


def engine_warnings(frame: pd.DataFrame, contexts: Iterable[str]) -> list[str]:
    """Where the analysed rows ran in other environments (or came from another project) than the
    ones ``validate`` trains in."""
    warnings = []
    for context in sorted(set(contexts)):
        task, direction = context.split("/")
        rows = frame[(frame["task"] == task) & (frame["direction"] == direction)]
        source, target = engines_of(direction)
        ours = (env_id(task, source), env_id(task, target))
        theirs = sorted(set(zip(rows["source_env"], rows["target_env"], strict=True)) - {ours})
        if theirs:
            recorded = ", ".join(f"{s} -> {t}" for s, t in theirs)
            warnings.append(
                f"{context}: the analysed rows ran in {recorded}; validate trains in {ours[0]} -> {ours[1]}"
            )
    foreign = frame.loc[frame["provenance"] != NATIVE, "provenance"]
    if len(foreign):
        warnings.append(
            f"{len(foreign)} analysed row(s) were imported ({foreign.iloc[0]}, ...): their engines and library "
            "versions are not the ones validate trains with, so the validation tests another testbed"
        )
    return warnings


def _context_seeds(context: str, seed: int, k: int) -> list[int]:
    return [int(s) for s in seeded_rng(seed, f"seeds/{context}").integers(0, 2**31 - 1, size=k)]


def _trial_rows(
    config_id: str, arm: Arm, seeds: Sequence[int], study: str, train_steps: int, eval_episodes: int
) -> list[PlanRow]:
    task, direction = arm["context"].split("/")
    algorithm, config = arm["algorithm"], arm["config"]
    # plan_row checks Table 1; an SB3 default outside it is trained on purpose, so its value is set
    # after the check on a copy moved into the range.
    checked = {name: _into(TABLE1[algorithm][name], value) for name, value in config.items()}
    rows = []
    for k, s in enumerate(seeds):
        row = plan_row(
            study,
            algorithm,
            task,
            direction,
            checked,
            s,
            train_steps,
            eval_episodes,
            row_kind="validation",
            config_id=config_id,
            trial_suffix=f"s{k}",
        )
        row.update(config)  # type: ignore[typeddict-item]
        rows.append(row)
    return rows


def _into(value_range: Range, value: Any) -> Any:
    if value_range.contains(value):
        return value
    if value_range.kind == "choice":
        return min(value_range.values, key=lambda v: abs(v - value))
    return min(max(value, value_range.low), value_range.high)


def validation_plan(
    selections: Sequence[Mapping[str, Any]],
    *,
    algorithms: Sequence[str],
    train_steps: int,
    eval_episodes: int,
    seeds: int = 3,
    random_configs: int = 10,
    spaces: Mapping[str, Mapping[str, Range]] | None = None,
    incumbents: Mapping[tuple[str, str | None], Arm] | None = None,
    defaults: bool = True,
    seed: int = 0,
    study: str = "validation",
    contexts: Iterable[str] | None = None,
) -> tuple[list[PlanRow], dict[str, Any]]:
    """Plan rows for the selections and their comparison arms (see the module docstring).

    :param selections: selections as in ``summary.json`` (scope, goal, algorithm, config, by_context).
    :param algorithms: the analysed study's algorithms (a pooled selection's random controls).
    :param seeds: training seeds K, the same for every configuration of a context.
    :param random_configs: random control configurations R per algorithm and context.
    :param spaces: per algorithm, the space of the random controls (default: Table 1).
    :param incumbents: :func:`best_measured` of the analysed dataset; None: no incumbent arm.
    :param defaults: add SB3's defaults as an arm of ``best`` selections.
    :param contexts: ``task/direction`` names to validate in (default: all a selection covers).
    :return: (plan rows, plan): the plan holds the seeds per context and the arms by config_id.
    """
    wanted = set(contexts) if contexts is not None else None
    arms: dict[str, Arm] = {}
    notes: list[str] = []

    def ranges(algorithm: str) -> Mapping[str, Range]:
        return spaces[algorithm] if spaces else space.restrict(algorithm, {})

    def controls(context: str, algorithm: str) -> list[str]:
        key = f"val-{context.replace('/', '-')}-{algorithm}-random"
        configs = space.sample(ranges(algorithm), random_configs, seeded_rng(seed, f"random/{algorithm}/{context}"))
        ids = [f"{key}-r{i:02d}" for i in range(random_configs)]
        for cid, config in zip(ids, configs, strict=True):
            arms[cid] = Arm(arm="random", label="random", algorithm=algorithm, context=context, config=config)
        return ids

    def default(context: str, algorithm: str) -> str | None:
        config, label = sb3_default(algorithm, ranges(algorithm))
        if config is None:
            note = f"no default arm for {algorithm}: {label}"
            notes.extend([note] if note not in notes else [])
            return None
        cid = f"val-{context.replace('/', '-')}-{algorithm}-default"
        arms[cid] = Arm(arm="default", label=label, algorithm=algorithm, context=context, config=config)
        return cid

    def incumbent(context: str, algorithm: str | None) -> str | None:
        best = (incumbents or {}).get((context, algorithm))
        if best is None:
            return None
        cid = f"val-{context.replace('/', '-')}-incumbent-{best['source_config_id']}"
        arms[cid] = best
        return cid

    for sel in selections:
        for context, predicted in sel["by_context"].items():
            if wanted is not None and context not in wanted:
                continue
            pooled = sel["scope"] == "pooled"
            peers = [c for a in (sorted(algorithms) if pooled else [sel["algorithm"]]) for c in controls(context, a)]
            best = sel["goal"] == "best"
            arms[f"val-{context.replace('/', '-')}-{sel['scope']}-{sel['goal']}"] = Arm(
                arm="selected",
                label=f"{sel['scope']} {sel['goal']}",
                algorithm=sel["algorithm"],
                context=context,
                config=dict(sel["config"]),
                scope=sel["scope"],
                goal=sel["goal"],
                predicted=predicted,
                controls=peers,
                default=default(context, sel["algorithm"]) if best and defaults else None,
                incumbent=incumbent(context, None if pooled else sel["algorithm"]) if best else None,
            )
    if not arms:
        raise ShaprlError("nothing to validate: no selection covers the requested contexts")
    context_seeds = {c: _context_seeds(c, seed, seeds) for c in sorted({a["context"] for a in arms.values()})}
    rows = [
        row
        for cid, arm in sorted(arms.items())
        for row in _trial_rows(cid, arm, context_seeds[arm["context"]], study, train_steps, eval_episodes)
    ]
    return rows, {"seeds": context_seeds, "arms": arms, "notes": notes}
