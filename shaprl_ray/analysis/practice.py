"""The practitioner's stage: what tuning buys, whether it holds across tasks, how sure we are.

One stage of the analysis, run on each algorithm's validated surrogate. It joins
the pure functions of :mod:`~shaprl_ray.analysis.tunability`, :mod:`~shaprl_ray.analysis.fanova`,
:mod:`~shaprl_ray.analysis.generalisation`, :mod:`~shaprl_ray.analysis.conformal` and
:mod:`~shaprl_ray.analysis.target_comparison` into the records of ``summary.json``'s
``practice`` section (:class:`~shaprl_ray.analysis.summary.PracticeSection`):

- ``tunability``: per algorithm and context (and over all contexts), the gain of tuning each
  hyperparameter, each pair and all of them from SB3's defaults, with their Shapley split;
- ``ablation``: the greedy path from the defaults to the incumbent, its Shapley split, and the
  local importance around the incumbent;
- ``fanova`` and ``importance``: variance shares, and their ranks beside mean |SHAP| and the
  permutation importance;
- ``loto``/``lodo``, ``concordance`` and ``cross_context``: does it hold across tasks;
- ``targets``: the best configuration under each target and where it stands under the others;
- ``conformal``: the half-widths of the prediction intervals (``shaprl validate`` measures their
  coverage on its random-control arms).

Intervals of the games come from the fold models through ``interval`` (the pipeline passes the
delete-d jackknife of the fold models, :func:`jackknife`), so this module fixes no method. The
section is presented by :mod:`shaprl_ray.report` (its interactive figures and Markdown tables).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, TypeVar

import numpy as np
import pandas as pd
from scipy import stats

from shaprl_ray.analysis import conformal, fanova, generalisation, target_comparison, tunability
from shaprl_ray.analysis.generalisation import Fit
from shaprl_ray.analysis.options import PracticeOptions
from shaprl_ray.analysis.selection import contexts as contexts_of
from shaprl_ray.analysis.summary import (
    AblationRecord,
    AblationStepRecord,
    ConcordanceRecord,
    ConformalRecord,
    CrossContextRecord,
    DefaultRecord,
    Estimate,
    FanovaRecord,
    ImportanceRecord,
    PairGain,
    PairShareRecord,
    PracticeSection,
    PracticeSettings,
    Record,
    TargetBestRecord,
    TargetComparisonRecord,
    TransferRecord,
    TunabilityRecord,
)
from shaprl_ray.analysis.surface import ALL_CONTEXTS, Predict
from shaprl_ray.vocab import CONTEXT, Range

#: (point, the same statistic under each fold model) -> (low, high).
Interval = Callable[[float, Sequence[float]], tuple[float, float]]


# --- the stage -----------------------------------------------------------------------------------
@dataclass
class FittedScope:
    """What the pipeline hands the stage for one algorithm's scope."""

    algorithm: str
    rows: pd.DataFrame
    """The scope's rows (the dataset's columns)."""
    y: np.ndarray
    """The target per row."""
    predict: Predict
    """The full-data surrogate."""
    folds: list[tuple[Predict, np.ndarray]]
    """Fold models (one partition of the configurations) with the indices of their held-out rows."""
    oof: np.ndarray
    """Out-of-fold predictions per row (one row per CV repeat, or one vector)."""
    refit: Callable[[str], Fit]
    """``refit(column)``: the surrogate's fit without feature ``column`` (``""``: all features)."""
    mean_abs_shap: Mapping[str, float]
    """Mean |SHAP| of the full-data surrogate per feature."""
    others: Mapping[str, Predict] = field(default_factory=dict)
    """Full-data surrogates of the other targets (``j_target``, ``j_source``, ``transfer_ratio``)."""
    repeats: list[list[Predict]] = field(default_factory=list)
    """Every CV repeat's fold models (R x K), for the games' cross-fitted replicates (empty: ``folds``'s)."""


@dataclass
class StageResult:
    """One algorithm's records (the pipeline joins them with :func:`assemble`)."""

    defaults: list[DefaultRecord]
    tunability: list[TunabilityRecord]
    ablation: list[AblationRecord]
    fanova: list[FanovaRecord]
    importance: ImportanceRecord
    loto: list[TransferRecord]
    lodo: list[TransferRecord]
    concordance: ConcordanceRecord | None
    cross_context: CrossContextRecord | None
    conformal: list[ConformalRecord]
    targets: TargetComparisonRecord | None


def practice_stage(
    s: FittedScope,
    space: Mapping[str, Range],
    target: str,
    lower_is_better: Mapping[str, bool],
    interval: Interval,
    options: PracticeOptions | None = None,
    seed: int = 0,
    defaults: Mapping[str, Any] | None = None,
) -> StageResult:
    """Answer the practitioner's questions for one algorithm (see the module docstring).

    :param space: the algorithm's search space (the effective space, or Table 1).
    :param target: the name of the target ``s.predict`` predicts.
    :param lower_is_better: target name -> orientation, for ``target`` and ``s.others``.
    :param interval: turns a statistic of the full-data surrogate and of each fold model into an interval.
    :param defaults: the algorithm's constructor defaults the games start from (None:
        :func:`~shaprl_ray.vocab.library_defaults`)
    """
    options = PracticeOptions() if options is None else options
    a, rows, y = s.algorithm, s.rows, np.asarray(s.y, dtype=float)
    lower = lower_is_better[target]
    ctx = contexts_of(rows)
    groups = rows["config_id"].to_numpy()
    cells = (rows["task"].astype(str) + "/" + rows["direction"].astype(str)).to_numpy()
    start = tunability.defaults_of(a, space, defaults)

    # 1. tunability and ablation from the defaults
    game_args = (a, space, start, ctx, lower, options.candidates, seed)
    games = tunability.tunability(s.predict, *game_args)
    # cross-fitted: within each repeat, fold model k picks and fold model k + 1 scores
    repeats = s.repeats or [[f for f, _ in s.folds]]
    replicas = [
        tunability.tunability(models[k], *game_args, score=models[(k + 1) % len(models)])
        for models in repeats
        if len(models) > 1
        for k in range(len(models))
    ]
    tun, abl = [], []
    for k, g in enumerate(games):
        tun.append(_tunability_record(g, [r[k] for r in replicas], interval))
        one = ctx if g.context == ALL_CONTEXTS else ctx[_names(ctx) == g.context]
        ab = tunability.ablation(s.predict, a, start, g.incumbent, one, lower, context=g.context)
        lpi = tunability.local_importance(s.predict, a, space, g.incumbent, one, options.grid_points)
        abl.append(
            _record(
                AblationRecord,
                algorithm=a,
                context=g.context,
                incumbent=g.incumbent,
                path=[AblationStepRecord(**step.__dict__) for step in ab.path],
                shapley=ab.game.shapley(),
                local_importance=lpi,
            )
        )

    # 2. variance shares beside mean |SHAP| and permutation importance
    shares = fanova.fanova(s.predict, a, space, ctx, options.grid_points)
    perm = fanova.permutation_importance(s.folds, rows, y, list(space), groups, cells, options.importance_repeats, seed)
    measures = {
        "fanova_total": shares[-1].total,
        "mean_abs_shap": {h: float(s.mean_abs_shap[h]) for h in space},
        "permutation": perm,
    }
    agreement = fanova.compare_importances(measures)

    # 3. across tasks and directions
    transfer: dict[str, list[TransferRecord]] = {}
    for by in ("task", "direction"):
        if rows[by].nunique() < 2:
            transfer[by] = []
            continue
        scores = generalisation.leave_one_out(rows, y, s.refit(by), by, lower, reference=_mean_oof(s.oof))
        transfer[by] = [_record(TransferRecord, algorithm=a, **score.__dict__) for score in scores]
    concordance = cross = None
    if len(ctx) > 2:
        models = generalisation.per_context_models(rows, y, s.refit(""))
        names = list(models)
        per_context = [fanova.fanova(models[c], a, space, ctx[_names(ctx) == c], options.grid_points)[0] for c in names]
        matrix = np.array([[p.total[h] for h in space] for p in per_context])
        w = generalisation.concordance(matrix, names, "importance", a, options.permutations, seed)
        concordance = _record(ConcordanceRecord, **w.__dict__)
        cc = generalisation.cross_context(rows, y, models, a, options.permutations, seed)
        cross = _record(CrossContextRecord, **cc.__dict__)

    # 5. conformal intervals of the predictions
    conf = []
    for unit in conformal.UNITS:
        cal = conformal.calibrate(y, s.oof, groups, cells, options.level, unit)
        conf.append(
            _record(
                ConformalRecord,
                scope=a,
                level=options.level,
                unit=unit,
                half_width=cal.half_width,
                configs=cal.configs,
                pooled=cal.pooled,
            )
        )

    # 4. which target
    targets = None
    if s.others:
        predicts = {target: s.predict, **s.others}
        importance = {target: shares[-1].total}
        for name, predict in s.others.items():
            importance[name] = fanova.fanova(predict, a, space, ctx, options.grid_points)[-1].total
        tc = target_comparison.compare_targets(
            predicts, lower_is_better, a, space, ctx, importance, options.candidates, seed
        )
        targets = _record(
            TargetComparisonRecord,
            algorithm=a,
            targets=tc.targets,
            best=[_record(TargetBestRecord, **b.__dict__) for b in tc.best],
            importance_ranks=tc.importance.ranks if tc.importance else {},
            importance_spearman=tc.importance.spearman if tc.importance else {},
            gap_from_returns_spearman=tc.gap_from_returns_spearman,
            candidates=tc.candidates,
        )
    return StageResult(
        defaults=[DefaultRecord(**{**d.__dict__, "values": list(d.values)}) for d in start.values()],
        tunability=tun,
        ablation=abl,
        fanova=[_fanova_record(f) for f in shares],
        importance=_record(
            ImportanceRecord,
            algorithm=a,
            measures=measures,
            ranks=agreement.ranks,
            features=agreement.features,
            spearman=agreement.spearman,
            top=agreement.top,
            disagreements=agreement.disagreements,
            agree_on_top=agreement.agree_on_top,
        ),
        loto=transfer["task"],
        lodo=transfer["direction"],
        concordance=concordance,
        cross_context=cross,
        conformal=conf,
        targets=targets,
    )


R = TypeVar("R", bound=Record)


def _record(cls: type[R], **fields: Any) -> R:
    """``cls`` validated from plain values (floats where the schema allows null, numpy scalars)."""
    return cls.model_validate(fields)


def _names(ctx: pd.DataFrame) -> np.ndarray:
    return (ctx[CONTEXT[0]].astype(str) + "/" + ctx[CONTEXT[1]].astype(str)).to_numpy()


def _mean_oof(oof: np.ndarray) -> np.ndarray:
    oof = np.asarray(oof, dtype=float)
    return oof.mean(axis=0) if oof.ndim == 2 else oof


def _estimate(replicates: Sequence[float], interval: Interval) -> Estimate:
    """The mean of the cross-fitted replicates, with their interval."""
    if not len(replicates):
        return Estimate(value=None, low=None, high=None)
    point = float(np.mean(replicates))
    low, high = interval(point, replicates) if len(replicates) > 1 else (None, None)
    return Estimate(value=point, low=low, high=high)


def _tunability_record(
    g: tunability.Tunability, replicas: list[tunability.Tunability], interval: Interval
) -> TunabilityRecord:
    """``g``'s incumbent (the full-data surrogate's pick) with the cross-fitted games' gains: each value
    the mean over ``replicas`` (one fold model picks, another scores), so no estimate rests on a
    maximum scored by the model that picked it."""
    players = g.game.players
    phi_reps = [r.game.shapley() for r in replicas]
    default = float(np.mean([r.default_prediction for r in replicas])) if replicas else g.default_prediction
    gain = _estimate([r.gain for r in replicas], interval)
    return TunabilityRecord(
        algorithm=g.algorithm,
        context=g.context,
        default_prediction=default,
        incumbent=g.incumbent,
        incumbent_prediction=float(np.mean([r.incumbent_prediction for r in replicas]))
        if replicas
        else g.incumbent_prediction,
        gain=gain,
        single={h: _estimate([r.game.value([h]) for r in replicas], interval) for h in players},
        pairs=[
            PairGain(
                a=p,
                b=q,
                gain=_estimate([r.game.value([p, q]) for r in replicas], interval),
                synergy=float(np.mean([r.game.synergy(p, q) for r in replicas])) if replicas else None,
            )
            for i, p in enumerate(players)
            for q in players[i + 1 :]
        ],
        shapley={h: _estimate([r[h] for r in phi_reps], interval) for h in players},
        candidates=g.candidates,
    )


def _fanova_record(f: fanova.Fanova) -> FanovaRecord:
    return _record(
        FanovaRecord,
        algorithm=f.algorithm,
        context=f.context,
        variance=f.variance,
        main=f.main,
        total=f.total,
        pairs=[PairShareRecord(a=p.a, b=p.b, share=p.share) for p in f.pairs],
        higher_order=f.higher_order,
        points=f.points,
    )


def assemble(results: Mapping[str, StageResult], options: PracticeOptions) -> PracticeSection:
    """The ``practice`` section from each algorithm's :class:`StageResult`."""
    parts = list(results.values())
    return PracticeSection(
        defaults={a: r.defaults for a, r in results.items()},
        tunability=[t for r in parts for t in r.tunability],
        ablation=[t for r in parts for t in r.ablation],
        fanova=[t for r in parts for t in r.fanova],
        importance=[r.importance for r in parts],
        loto=[t for r in parts for t in r.loto],
        lodo=[t for r in parts for t in r.lodo],
        concordance=[r.concordance for r in parts if r.concordance is not None],
        cross_context=[r.cross_context for r in parts if r.cross_context is not None],
        conformal=[t for r in parts for t in r.conformal],
        targets=[r.targets for r in parts if r.targets is not None],
        settings=PracticeSettings(**{k: v for k, v in asdict(options).items() if k != "enabled"}),
    )


def jackknife(point: float, replicates: Sequence[float], held_out_share: float) -> tuple[float, float]:
    """The 95% delete-d jackknife interval of a statistic of the fold models (the rankings' method,
    :func:`~shaprl_ray.analysis.explanation.jackknife_intervals`), with t quantiles of (fold models - 1)
    degrees of freedom; not clipped: a cross-fitted gain may be negative.

    :param held_out_share: d / n, the share of configurations a fold model did not see.
    """
    r = np.asarray(replicates, dtype=float)
    se = float(np.sqrt((1.0 - held_out_share) / held_out_share * np.mean((r - r.mean()) ** 2)))
    half = float(stats.t.ppf(0.975, max(len(r) - 1, 1))) * se
    return point - half, point + half
