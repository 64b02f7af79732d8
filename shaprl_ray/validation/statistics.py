"""The validation's tests, and its report (``validation.json``'s contents).

**Tests.** (1) Selection against random, per selection: in each context, the share of the R
control configurations whose (scored) mean the selection's beats in the predicted direction (ties
count 1/2); the mean share over contexts is referred to its exact stratified permutation null (in
each context the selection's label is equally likely on any of the R + 1 configurations,
independently across contexts; enumerated by convolution). (2) For ``best`` selections, against the
SB3 default and against the incumbent: two fixed configurations, so the unit is the training
seed; the per-seed differences (common seeds), standardised by the context's standard deviation,
are averaged and referred to a stratified sign-flip null, exact up to 2^16 sign patterns, Monte
Carlo beyond (:func:`~shaprl_ray.analysis.sign_flip.sign_flip_test`). Every p-value is one-sided (better for ``best``,
worse for ``worst``) and Holm-adjusted across all the verdicts of the report; a verdict is
``as_predicted`` when its adjusted p-value is below :data:`ALPHA`.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from shaprl_ray.analysis.conformal import coverage
from shaprl_ray.analysis.multiple_testing import holm_adjusted
from shaprl_ray.analysis.sign_flip import sign_flip_test
from shaprl_ray.analysis.summary import (
    Summary,
    ValidatedSelection,
    ValidationArm,
    ValidationReport,
    ValidationVerdict,
)
from shaprl_ray.analysis.targets import get_target
from shaprl_ray.validation.plan import Arm, References, row_values, scored

#: Family-wise error rate of the report's verdicts (Holm).
ALPHA = 0.05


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
        trials["value"] = row_values(trials, target, refs)
        trials["failed"] = trials["value"].isna()
        trials["scored"] = scored(trials["value"], trials["context"], t.lower_is_better)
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


def _control_coverage(
    trials: _Trials, predictions: Mapping[str, float], widths: Mapping[tuple[str, str], float]
) -> list[bool]:
    """Per random control with a prediction and a half-width: whether its scored mean lies inside."""
    out = []
    for cid, predicted in sorted(predictions.items()):
        arm = trials.arms.get(cid)
        width = None if arm is None else widths.get((arm["algorithm"], arm["context"]))
        if arm is None or arm["arm"] != "random" or width is None or cid not in trials.scored_mean:
            continue
        low, high = predicted - width, predicted + width
        out.append(coverage([trials.scored_mean[cid]], [low], [high]) == 1.0)
    return out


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
    predictions: Mapping[str, float] | None = None,
) -> ValidationReport:
    """Judge every selection of ``plan`` on the validation rows in ``frame`` (see the module docstring).

    :param plan: :func:`validation_plan`'s plan (seeds per context, arms by config_id).
    :param refs: the transfer ratio's reference returns per (task, engine); default: this frame's.
    :param conformal: the analysis's conformal half-width of a seed mean per (scope, context)
        (:func:`conformal_half_widths`), at ``conformal_level``: each selection's measured mean
        is checked against its predicted one +- that, and the report gives the coverage.
    :param predictions: the analysis's surrogate's prediction per random control (config_id), in
        its context: the controls' scored means against them +- ``conformal`` give ``control_coverage``.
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
    controls = _control_coverage(trials, predictions or {}, conformal or {})
    return report.model_copy(
        update={
            "control_coverage": float(np.mean(controls)) if controls else None,
            "control_n": len(controls),
            "conformal_level": conformal_level if checked or controls else None,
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
