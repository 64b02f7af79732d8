"""Closed-loop selection (the paper's Theorem 2, measured): train what the surrogate recommends.

The paper checks its SHAP-guided selection by looking up the sampled configurations nearest to the
predicted best and worst (its Table 2); it never trains them. Here each selected configuration of
an analysis (``<analysis>/summary.json``: best and worst, pooled and per algorithm) is trained for
real in every task x direction it was selected for, beside its comparison arms, through the
sweep's own trial machinery. Validation trials are rows of the results schema with
``row_kind = "validation"``.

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

**Tests.** (1) Selection against random, per selection: in each context, the share of the R
control configurations whose (scored) mean the selection's beats in the predicted direction (ties
count 1/2); the mean share over contexts is referred to its exact stratified permutation null (in
each context the selection's label is equally likely on any of the R + 1 configurations,
independently across contexts; enumerated by convolution). (2) For ``best`` selections, against the
SB3 default and against the incumbent: two fixed configurations, so the unit is the training
seed; the per-seed differences (common seeds), standardised by the context's standard deviation,
are averaged and referred to a stratified sign-flip null, exact up to 2^16 sign patterns, Monte
Carlo beyond (:data:`PERMUTATIONS` draws, seeded). Every p-value is one-sided (better for ``best``,
worse for ``worst``) and Holm-adjusted across all the verdicts of the report; a verdict is
``as_predicted`` when its adjusted p-value is below :data:`ALPHA`.
"""

from __future__ import annotations

import inspect
import json
import logging
import math
import tomllib
import zlib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypedDict

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy import stats

from shaprl_ray.analysis.conformal import coverage
from shaprl_ray.analysis.multiple_testing import holm_adjusted
from shaprl_ray.analysis.summary import (
    Summary,
    ValidatedSelection,
    ValidationArm,
    ValidationReport,
    ValidationVerdict,
    read_summary,
    write_validation,
)
from shaprl_ray.analysis.targets import get_target, reference_returns, target_values, transfer_ratio
from shaprl_ray.common import seeded_rng
from shaprl_ray.errors import ShaprlError
from shaprl_ray.store.results import ResultStore, is_uri, read_results
from shaprl_ray.study import space
from shaprl_ray.study.plan import PlanRow, plan_row
from shaprl_ray.study.study import Resources, SensitivityOptions, Study, parse_study
from shaprl_ray.vocab import HYPERPARAMETERS, TABLE1, Range, applicable, engines_of, env_id, python_config

logger = logging.getLogger(__name__)

PLAN_FILE = "validation_plan.json"
REPORT_MD = "validation.md"
#: Family-wise error rate of the report's verdicts (Holm).
ALPHA = 0.05
#: Monte Carlo draws of a sign-flip null too large to enumerate.
PERMUTATIONS = 9999
#: Sign patterns enumerated exactly (2^16).
EXACT_LIMIT = 16
#: The dataset's provenance of a trial trained by this project (``shaprl_ray.training.trial``).
NATIVE = "shaprl-ray"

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
    selections = [s.model_dump() for s in summary.selections]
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


def _values(frame: pd.DataFrame, target: str, refs: References | None) -> pd.Series:
    """The target of every row; NaN for failed rows and where it cannot be computed."""
    values = pd.Series(np.nan, index=frame.index)
    ok = frame["status"] == "ok"
    if ok.any():
        rows = frame[ok]
        values[ok] = (
            transfer_ratio(rows, dict(refs)) if target == "transfer_ratio" and refs else target_values(rows, target)
        )
    return values


def _scored(values: pd.Series, contexts: pd.Series, lower_is_better: bool) -> pd.Series:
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
    rows["value"] = _scored(_values(rows, target, refs), rows["context"], t.lower_is_better)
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


# --- the tests ----------------------------------------------------------------------------------


def stratified_rank_test(scores: Sequence[Sequence[float]]) -> tuple[float, float, int]:
    """Is the first configuration of every context better than the others, across contexts?

    :param scores: per context, the configurations' scores (higher = as predicted), the
        selection's first and its R >= 1 controls' after it.
    :return: (the mean over contexts of the share of controls the selection beats, ties 1/2; its
        exact one-sided p-value under the stratified permutation null; the number of permutations)
    """
    if not scores:
        return math.nan, math.nan, 0
    sizes = [len(v) - 1 for v in scores]
    if min(sizes) < 1:
        raise ValueError("every context needs the selection and at least one control")
    lcm = math.lcm(*sizes)
    pmf, observed = np.ones(1), 0
    for values, r in zip(scores, sizes, strict=True):
        v = np.asarray(values, dtype=float)
        beats = (v[:, None] > v[None, :]).sum(axis=1)
        ties = (v[:, None] == v[None, :]).sum(axis=1) - 1
        # Twice the number of configurations each one beats (ties 1/2), on a grid common to every R.
        wins = (2 * beats + ties) * (lcm // r)
        dist = np.zeros(2 * lcm + 1)
        np.add.at(dist, wins, 1.0 / (r + 1))
        pmf = np.convolve(pmf, dist)
        observed += int(wins[0])
    p = float(min(1.0, pmf[observed:].sum()))
    return observed / (2 * lcm * len(scores)), p, math.prod(r + 1 for r in sizes)


def sign_flip_test(
    differences: npt.ArrayLike, seed: int = 0, permutations: int = PERMUTATIONS
) -> tuple[float, float, str, int]:
    """Is the mean of paired ``differences`` (already standardised per context) above zero?

    :return: (mean difference, one-sided p-value, ``exact`` or ``monte carlo``, sign patterns used)
    """
    d = np.asarray(differences, dtype=float)
    if d.size == 0:
        return math.nan, math.nan, "exact", 0
    observed = float(d.mean())
    tolerance = 1e-12 * max(1.0, abs(observed))
    if d.size <= EXACT_LIMIT:
        patterns = ((np.arange(2**d.size)[:, None] >> np.arange(d.size)) & 1) * 2 - 1
        null = patterns @ d / d.size
        return observed, float(np.mean(null >= observed - tolerance)), "exact", 2**d.size
    signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=(permutations, d.size))
    null = signs @ d / d.size
    return observed, float((1 + np.sum(null >= observed - tolerance)) / (permutations + 1)), "monte carlo", permutations


def _t_interval(values: np.ndarray) -> tuple[float, float]:
    if len(values) < 2:
        return (math.nan, math.nan)
    half = stats.t.ppf(0.975, len(values) - 1) * values.std(ddof=1) / math.sqrt(len(values))
    return (float(values.mean() - half), float(values.mean() + half))


class _Trials:
    """The planned validation trials with their target, failures scored as the context's worst value."""

    def __init__(self, trials: pd.DataFrame, arms: Mapping[str, Arm], target: str, refs: References | None) -> None:
        t = get_target(target)
        trials = trials.assign(context=trials["config_id"].map(lambda c: arms[c]["context"]))
        trials["value"] = _values(trials, target, refs)
        trials["failed"] = trials["value"].isna()
        trials["scored"] = _scored(trials["value"], trials["context"], t.lower_is_better)
        self.frame, self.arms = trials, arms
        self.by_config = {str(cid): g.sort_values("seed") for cid, g in trials.groupby("config_id")}
        self.scored_mean = {cid: float(g["scored"].mean()) for cid, g in self.by_config.items()}
        #: Spread of every scored trial of a context: the unit of the sign-flip test's differences.
        self.scale = trials.groupby("context")["scored"].std(ddof=0).to_dict()

    def ok(self, cid: str) -> np.ndarray:
        group = self.by_config[cid]
        return group.loc[~group["failed"], "value"].to_numpy(dtype=float)

    def failure_rate(self, cids: Iterable[str]) -> float:
        return float(self.frame.loc[self.frame["config_id"].isin(list(cids)), "failed"].mean())

    def standardised_differences(self, cid: str, other: str) -> np.ndarray:
        """Per-seed ``cid - other`` in units of the context's spread (the seeds are common)."""
        scale = self.scale[self.arms[cid]["context"]]
        a, b = self.by_config[cid]["scored"].to_numpy(), self.by_config[other]["scored"].to_numpy()
        return (a - b) / scale if scale > 0 else np.zeros(len(a))

    def arm_result(self, cid: str) -> ValidationArm:
        arm, ok = self.arms[cid], self.ok(cid)
        return ValidationArm(
            config_id=cid,
            arm=arm["arm"],
            label=arm["label"],
            algorithm=arm["algorithm"],
            context=arm["context"],
            config=arm["config"],
            n_planned=len(self.by_config[cid]),
            n_ok=len(ok),
            n_failed=len(self.by_config[cid]) - len(ok),
            mean=float(ok.mean()) if len(ok) else math.nan,
            ci95=_t_interval(ok),
            scored_mean=self.scored_mean[cid],
        )


def _selection_entry(trials: _Trials, cid: str, sign: float) -> ValidatedSelection:
    arm, ok = trials.arms[cid], trials.ok(cid)
    mean = trials.scored_mean
    share, _, _ = stratified_rank_test([[sign * mean[c] for c in [cid, *arm["controls"]]]])
    default, incumbent = arm.get("default"), arm.get("incumbent")
    return ValidatedSelection(
        scope=arm["scope"],
        goal=arm["goal"],
        algorithm=arm["algorithm"],
        context=arm["context"],
        config_id=cid,
        config=arm["config"],
        predicted=arm.get("predicted"),
        measured_mean=float(ok.mean()) if len(ok) else math.nan,
        ci95=_t_interval(ok),
        scored_mean=mean[cid],
        n_ok=len(ok),
        n_failed=len(trials.by_config[cid]) - len(ok),
        n_controls=len(arm["controls"]),
        control_mean=float(np.mean([mean[c] for c in arm["controls"]])),
        share_of_random_beaten=share,
        rank=1 + len(arm["controls"]) * (1 - share),
        default_mean=mean[default] if default else None,
        incumbent_mean=mean[incumbent] if incumbent else None,
        incumbent_recorded=trials.arms[incumbent].get("recorded") if incumbent else None,
    )


def _verdicts(trials: _Trials, members: Sequence[str], sign: float) -> list[dict[str, Any]]:
    """The tests of one selection (its selected arms in every context): against random, and for a
    ``best`` selection against SB3's default and the incumbent. p-values not yet adjusted."""
    first = trials.arms[members[0]]
    head = {"scope": first["scope"], "goal": first["goal"], "algorithm": first["algorithm"]}
    mean = trials.scored_mean
    controls = [c for cid in members for c in trials.arms[cid]["controls"]]
    share, p, n = stratified_rank_test(
        [[sign * mean[c] for c in [cid, *trials.arms[cid]["controls"]]] for cid in members]
    )
    out = [
        {
            **head,
            "comparison": "random",
            "hypothesis": f"the selection is {'better' if first['goal'] == 'best' else 'worse'} than random ones",
            "test": "share of the R random configuration means beaten per context, stratified permutation test",
            "contexts": len(members),
            "statistic": share,
            "p_value": p,
            "null": "exact",
            "permutations": n,
            "permutation_seed": None,
            "failure_rate_selection": trials.failure_rate(members),
            "failure_rate_comparison": trials.failure_rate(controls),
        }
    ]
    for comparison, name in (("default", "SB3's default"), ("incumbent", "the best measured configuration")):
        pairs = [(cid, trials.arms[cid].get(comparison)) for cid in members if trials.arms[cid].get(comparison)]
        if not pairs:
            continue
        differences = np.concatenate([sign * trials.standardised_differences(cid, str(o)) for cid, o in pairs])
        seed = zlib.crc32(f"{head['scope']}/{head['goal']}/{comparison}".encode())
        statistic, p, null, n = sign_flip_test(differences, seed=seed)
        out.append(
            {
                **head,
                "comparison": comparison,
                "hypothesis": f"the selection is better than {name}",
                "test": "per-seed differences (common seeds) in context SDs, stratified sign-flip test",
                "contexts": len(pairs),
                "statistic": statistic,
                "p_value": p,
                "null": null,
                "permutations": n,
                "permutation_seed": seed if null == "monte carlo" else None,
                "failure_rate_selection": trials.failure_rate(c for c, _ in pairs),
                "failure_rate_comparison": trials.failure_rate(str(o) for _, o in pairs),
            }
        )
    return out


def conformal_half_widths(summary: Summary) -> tuple[dict[tuple[str, str], float], float | None]:
    """The analysis's conformal half-widths of a seed mean per (scope, ``task/direction``), and
    their level; empty where it ran no practice stage."""
    if summary.practice is None:
        return {}, None
    widths, level = {}, None
    for record in summary.practice.conformal:
        if record.unit != "config":  # the seed mean of a configuration, what validate measures
            continue
        level = record.level
        widths.update({(record.scope, cell): float(w) for cell, w in record.half_width.items() if w is not None})
    return widths, level


def _with_conformal(entry: ValidatedSelection, widths: Mapping[tuple[str, str], float]) -> ValidatedSelection:
    width = widths.get((entry.scope, entry.context))
    if width is None or entry.predicted is None or entry.measured_mean is None or math.isnan(entry.measured_mean):
        return entry
    low, high = entry.predicted - width, entry.predicted + width
    inside = coverage([entry.measured_mean], [low], [high]) == 1.0
    return entry.model_copy(update={"conformal_half_width": width, "within_conformal": inside})


def validation_report(
    frame: pd.DataFrame,
    plan: Mapping[str, Any],
    target: str,
    refs: References | None = None,
    *,
    analysis: str = "",
    dataset: str | None = None,
    space_source: str = "Table 1",
    warnings: Sequence[str] = (),
    conformal: Mapping[tuple[str, str], float] | None = None,
    conformal_level: float | None = None,
) -> ValidationReport:
    """Judge every selection of ``plan`` on the validation rows in ``frame`` (see the module docstring).

    :param plan: :func:`validation_plan`'s plan (seeds per context, arms by config_id).
    :param refs: the transfer ratio's reference returns per (task, engine); default: this frame's.
    :param conformal: the analysis's conformal half-width of a seed mean per (scope, context)
        (:func:`conformal_half_widths`), at ``conformal_level``: each selection's measured mean
        is checked against its predicted one +- that, and the report gives the coverage.
    :return: the report; without verdicts (``complete`` False) where a planned trial has no row.
    """
    t = get_target(target)
    arms: Mapping[str, Arm] = plan["arms"]
    seeds: Mapping[str, list[int]] = plan["seeds"]
    planned = [f"{cid}-s{k}" for cid, arm in sorted(arms.items()) for k in range(len(seeds[arm["context"]]))]
    frame = frame[frame["config_id"].isin(list(arms))].drop_duplicates("trial_id").set_index("trial_id")
    missing = sorted(set(planned) - set(frame.index))
    notes = [*plan.get("notes", []), *warnings]
    if missing:
        notes.append(f"{len(missing)} planned trial(s) have no row: no verdict; rerun to train them")
    report = ValidationReport(
        analysis=analysis,
        dataset=dataset,
        target=target,
        lower_is_better=t.lower_is_better,
        space_source=space_source,
        seeds=dict(seeds),
        complete=not missing,
        missing_trials=missing,
        failure_rates={},
        arms=[],
        selections=[],
        verdicts=[],
        warnings=notes,
    )
    if missing:
        return report
    trials = _Trials(frame.loc[planned].reset_index(), arms, target, refs)
    kinds = trials.frame.assign(kind=trials.frame["config_id"].map(lambda c: arms[c]["arm"]))
    entries, verdicts = [], []
    per_selection: dict[tuple[str, str], list[str]] = {}
    for cid, arm in sorted(arms.items()):
        if arm["arm"] == "selected":
            per_selection.setdefault((arm["scope"], arm["goal"]), []).append(cid)
    for (_, goal), members in sorted(per_selection.items()):
        # +1 where a higher value is what the selection predicts (better for best, worse for worst).
        sign = -1.0 if t.lower_is_better == (goal == "best") else 1.0
        entries += [_selection_entry(trials, cid, sign) for cid in members]
        verdicts += _verdicts(trials, members, sign)
    entries = [_with_conformal(e, conformal or {}) for e in entries]
    checked = [e.within_conformal for e in entries if e.within_conformal is not None]
    adjusted = holm_adjusted([v["p_value"] for v in verdicts])
    return report.model_copy(
        update={
            "conformal_level": conformal_level if checked else None,
            "conformal_coverage": float(np.mean(checked)) if checked else None,
            "conformal_n": len(checked),
            "failure_rates": {str(k): float(v) for k, v in kinds.groupby("kind")["failed"].mean().items()},
            "arms": [trials.arm_result(cid) for cid in sorted(arms)],
            "selections": entries,
            "verdicts": [
                ValidationVerdict(**v, p_holm=p, alpha=ALPHA, as_predicted=None if p is None else bool(p < ALPHA))
                for v, p in zip(verdicts, adjusted, strict=True)
            ],
        }
    )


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
    """Train the selections of ``analysis_dir`` and their comparison arms into ``out``; write the report.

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
    store.put(store.path(PLAN_FILE), json.dumps({"target": target, **plan}, indent=1, sort_keys=True).encode())
    todo = [row for row in rows if row["trial_id"] not in have]
    run_plan(
        todo,
        out,
        TrialOptions(sb3=analysed.sb3, resources=resources or Resources(), sensitivity=_sensitivity(target, analysed)),
        RunOptions(max_concurrent=max_concurrent, address=address, name="validate", progress=progress),
        already_done=len(rows) - len(todo),
    )
    widths, level = conformal_half_widths(summary)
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
    )
    write_validation(report, out)
    (out / REPORT_MD).write_text(render_markdown(report))
    return report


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


def _f(value: float | None, spec: str = ".4g") -> str:
    return "n/a" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def render_markdown(report: ValidationReport) -> str:
    """The validation report as a Markdown page."""
    better = "lower" if report.lower_is_better else "higher"
    lines = [
        f"# Closed-loop validation ({report.target}, {better} is better)",
        "",
        f"Random controls from: {report.space_source}. Seeds per context: "
        + ", ".join(f"{c} {len(s)}" for c, s in report.seeds.items())
        + ". A failed trial counts as its context's worst value.",
    ]
    if report.warnings:
        lines += ["", *[f"- warning: {w}" for w in report.warnings]]
    if not report.complete:
        lines += ["", f"**Incomplete**: {len(report.missing_trials)} planned trial(s) have no row; no verdict."]
        return "\n".join(lines) + "\n"
    lines += [
        "",
        "| scope | goal | algorithm | context | predicted | measured mean | 95% CI | ok/failed | "
        "random beaten | rank | random mean | default | incumbent (recorded) |",
        "|---|---|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for e in report.selections:
        lo, hi = e.ci95
        lines.append(
            f"| {e.scope} | {e.goal} | {e.algorithm} | {e.context} | {_f(e.predicted)} | {_f(e.measured_mean)} | "
            f"[{_f(lo)}, {_f(hi)}] | {e.n_ok}/{e.n_failed} | {_f(e.share_of_random_beaten, '.0%')} of "
            f"{e.n_controls} | {_f(e.rank, '.1f')} | {_f(e.control_mean)} | {_f(e.default_mean)} | "
            f"{_f(e.incumbent_mean)} ({_f(e.incumbent_recorded)}) |"
        )
    if report.conformal_coverage is not None:
        lines += [
            "",
            f"Conformal intervals of the analysis ({_f(report.conformal_level, '.0%')} nominal): "
            f"{_f(report.conformal_coverage, '.0%')} of {report.conformal_n} measured selection means lie inside.",
        ]
    lines += [
        "",
        f"Verdicts: one-sided, Holm-adjusted across the {len(report.verdicts)} verdicts at {ALPHA:g}.",
        "",
        "| scope | goal | against | contexts | statistic | test | null | p | p (Holm) | verdict |",
        "|---|---|---|---:|---:|---|---|---:|---:|---|",
    ]
    for v in report.verdicts:
        if v.as_predicted is None:
            verdict = "not testable"
        else:
            verdict = ("as predicted: " if v.as_predicted else "not shown: ") + v.hypothesis
        null = v.null + (f" ({v.permutations} draws, seed {v.permutation_seed})" if v.null == "monte carlo" else "")
        lines.append(
            f"| {v.scope} | {v.goal} | {v.comparison} | {v.contexts} | {_f(v.statistic, '.3f')} | {v.test} | "
            f"{null} | {_f(v.p_value, '.3g')} | {_f(v.p_holm, '.3g')} | {verdict} |"
        )
    rates = ", ".join(f"{k} {_f(v, '.0%')}" for k, v in sorted(report.failure_rates.items()))
    lines += ["", f"Failed trials per arm: {rates}."]
    return "\n".join(lines) + "\n"
