"""``summary.json``: the numbers of one analysis, as one typed schema.

The analysis builds a :class:`Summary` and writes it once; every reader (the report, ``shaprl
validate``, the Ray jobs, the README generator) reads it back through :func:`read_summary`, which
validates it, rather than through hand-typed keys. It is the only contract between computing and
presenting: :mod:`shaprl_ray.report` renders from it and the analysis folder's files alone. A
number that could not be measured (a NaN) is ``null`` in the file and None here.
:data:`SCHEMA_VERSION` changes whenever a field is renamed or removed (adding a field keeps it); a
summary of an earlier version reads through its upgrade in :data:`UPGRADES` where it has one, and
any other version is refused with one line. ``validation.json``, which ``shaprl validate`` writes
and the report reads beside the summary, has its schema here too (:class:`ValidationReport`).

:func:`json_schema` gives the file's JSON Schema.

The module's length is two files' schemas declared record by record, each field with its meaning
and unit, and the one reader and writer they share; it computes nothing.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Annotated, Any, TypeVar

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from shaprl_ray.errors import ShaprlError

SCHEMA_VERSION = 4
SUMMARY_FILE = "summary.json"
#: The analysis of S(theta) as the target, in this folder of an analysis folder (its own summary.json).
SENSITIVITY_DIR = "sensitivity"
#: The testbeds' paired rows (:mod:`~shaprl_ray.analysis.testbeds`), per pair of arms and paired row.
TESTBEDS_FILE = "testbeds.parquet"


def scope_file(scope: str) -> str:
    """File stem of a scope's artefacts (``Hopper/mj2pb`` -> ``Hopper-mj2pb``): ``shap/<stem>.parquet``."""
    return scope.replace("/", "-")


def _number(value: Any) -> Any:
    # NaN and inf mean "not measurable here"; numpy scalars arrive from pandas and numpy.
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


Number = Annotated[float | None, BeforeValidator(_number)]
Count = Annotated[int, BeforeValidator(_number)]


class Record(BaseModel):
    """A part of the summary: unknown keys are an error, numbers may be None (not measurable)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class StudyDescription(Record):
    """What was run, read from the rows."""

    studies: list[str]
    provenance: list[str]
    n_rows: Count
    n_configs: Count
    algorithms: list[str]
    tasks: list[str]
    directions: list[str]
    train_steps: list[int]
    eval_episodes: list[int]
    seeds_per_config: Number
    versions: dict[str, list[str]]
    """Library versions the rows record (an empty list: not recorded, e.g. imported rows)."""


class TargetInfo(Record):
    name: str
    label: str
    lower_is_better: bool
    references: dict[str, float] | None = None
    """The transfer ratio's J_ref per ``task/engine`` (only for that target)."""


class ComparisonRecord(Record):
    """The surrogate against one baseline on the same folds (Nadeau-Bengio corrected paired t-test)."""

    diff: Number
    """Mean per-fold R^2 of the surrogate minus the baseline's."""
    se: Number
    """Corrected standard error of ``diff``."""
    p: Number
    """Two-sided p-value."""
    verdict: str
    """``better``, ``comparable`` or ``worse`` at the analysis's ``alpha``."""
    folds: Count
    """Paired folds."""


class SurrogateScore(Record):
    """Out-of-fold scores of one scope's surrogate and of its baselines, on the same folds.

    R^2 is computed over all out-of-fold predictions of one repeat of the K-fold CV; ``cv_r2`` is
    its mean over the repeats and ``cv_r2_sd`` their SD (how much the fold assignment alone moves
    it). ``cv_r2_low``/``cv_r2_high`` is a 95% interval from the per-fold R^2 with the
    Nadeau-Bengio correction for overlapping training sets.
    """

    scope: str
    scope_type: str
    target: str
    n_rows: Count
    n_configs: Count
    folds: Count
    repeats: Count = 1
    cv_r2: Number
    cv_r2_sd: Number = None
    cv_r2_low: Number = None
    cv_r2_high: Number = None
    cv_mae: Number
    constant_cv_r2: Number
    context_cv_r2: Number = None
    """R^2 of the mean per cell of the scope's categorical features (task x direction, x algorithm
    where the scope pools algorithms; the algorithm in a task x direction scope)."""
    hp_gain_r2: Number = None
    """``cv_r2 - context_cv_r2``: what the hyperparameters add to knowing the context."""
    rf_same_cv_r2: Number = None
    """A random forest on the surrogate's own features (categories as integer codes)."""
    paper_rf_cv_r2: Number = None
    """The paper's own surrogate for this kind of scope, as its code builds it (``paper_rf``)."""
    paper_rf: str = ""
    """Which of the paper's surrogates ``paper_rf_cv_r2`` scores."""
    comparisons: dict[str, ComparisonRecord] = Field(default_factory=dict)
    """The surrogate against ``context``, ``rf_same`` and ``paper_rf``."""
    p_permutation: Number = None
    """Permutation test of the CV R^2 (first repeat's folds): the hyperparameters permuted across
    configurations within the context cells, seeds together, refitted; the permutation p
    ``(1 + permutation_exceed) / (permutations + 1)``, never below what the draws resolve."""
    permutation_exceed: Count = 0
    """Permuted refits whose R^2 reached the observed one."""
    permutation_null_mean: Number = None
    """Mean CV R^2 of the permuted refits (about ``context_cv_r2`` minus what fitting noise costs)."""
    permutations: Count = 0
    informative: bool
    """``p_permutation <= alpha`` and ``cv_r2_low > 0``: the hyperparameters carry signal beyond the
    context, and the surrogate predicts held-out configurations better than their mean."""
    seed_variance_fraction: Number
    r2_ceiling: Number
    """Intraclass correlation ``1 - MS_within / MS_total``: the best out-of-sample R^2 of any model
    of the configuration."""
    ceiling_share: Number = None
    """``cv_r2 / r2_ceiling``: how much of the attainable R^2 the surrogate reaches (the context's
    cell means included)."""
    hp_ceiling_share: Number = None
    """``(cv_r2 - context_cv_r2) / (r2_ceiling - context_cv_r2)``: the hyperparameters' own share of
    what the context means leave to explain."""
    seeds_per_config: Number
    features: list[str]
    expected_value: Number
    shap_method: str = ""
    """``path_dependent`` or ``interventional_by_algorithm`` (:mod:`shaprl_ray.analysis.explanation`)."""


class RankingEntry(Record):
    feature: str
    mean_abs_shap: Number
    ci_low: Number
    ci_high: Number
    rank: Count
    rank_ci_low: Number
    rank_ci_high: Number
    se: Number = None
    """Jackknife standard error of ``mean_abs_shap`` over the fold models."""
    null_mean_abs_shap: Number = None
    """Mean of the statistic over refits with this feature permuted across configurations."""
    null_sd: Number = None
    p_null: Number = None
    """One-sided permutation p against the refits' null, ``(1 + null_exceed) / (null_draws + 1)``."""
    null_exceed: Count = 0
    """Null refits whose statistic reached the observed one."""
    null_draws: Count = 0
    """Null refits (each with this feature permuted)."""
    heldout_increase: Number = None
    """Held-out permutation importance: the mean over the fold models of the increase of their
    held-out squared error when this feature is permuted (target units squared)."""
    heldout_se: Number = None
    """Its Nadeau-Bengio standard error over the fold models."""
    p_heldout: Number = None
    """One-sided corrected t-test over the ``heldout_folds`` fold models that ``heldout_increase`` is 0
    (analytic)."""
    heldout_folds: Count = 0
    """The held-out test's units: fold models (R x K)."""
    significant: bool | None = None
    """``p_heldout`` rejected by Holm's procedure across the scope's features at ``alpha``."""


class InteractionPair(Record):
    feature_i: str
    feature_j: str
    mean: Number
    mean_abs: Number


class Interactions(Record):
    rows: Count
    """Rows whose interaction values were computed (a seeded subsample of ``of_rows``)."""
    of_rows: Count
    """Rows of the algorithm."""
    pairs: list[InteractionPair]


class LrGammaGrid(Record):
    """Measured target mean and count per learning_rate x gamma cell, bins spaced as Table 1 samples
    (log-uniform: geometric edges)."""

    learning_rate_edges: list[float]
    gamma_edges: list[float]
    mean: list[list[Number]]
    count: list[list[int]]


class FailureRate(Record):
    """Trials that failed (diverged or raised) per algorithm and learning-rate bin."""

    algorithm: str
    learning_rate_low: float
    learning_rate_high: float
    trials: Count
    failed: Count


class ClosestMeasured(Record):
    """The measured configuration nearest to a selection in one context."""

    task: str
    direction: str
    config_id: str
    config: dict[str, float | int]
    distance: Number
    measured: Number
    j_source: Number = None
    j_target: Number = None
    n_seeds: Count


class RegionRange(Record):
    """One hyperparameter's range among the top-ranked candidates (the near-optimal region)."""

    hyperparameter: str
    low: float
    high: float
    values: list[float | int] = Field(default_factory=list)
    """For a list-valued hyperparameter: the values the top candidates take."""
    width: Number
    """The range's share of the effective range, in Table 1's unit coordinates."""
    constrained: bool
    """Whether the region pins it down at all (narrower than half the range, or a subset of the list)."""


class SpaceRange(Record):
    kind: str
    low: float
    high: float
    values: list[float] = Field(default_factory=list)


class Selection(Record):
    """A configuration a surrogate selects (the paper's Pattern 4), with what it rests on."""

    scope: str
    goal: str
    algorithm: str
    config: dict[str, float | int]
    predicted: Number
    """The fold models' mean prediction, averaged over the contexts."""
    by_context: dict[str, Number]
    """The fold models' mean prediction per ``task/direction``."""
    expected_value: Number
    shap: dict[str, Number]
    """Mean SHAP value per feature over the contexts, of the full-data surrogate."""
    closest: list[ClosestMeasured]
    predicted_sd: Number = None
    """SD of the fold models' predictions (each averaged over the contexts)."""
    pessimistic: Number = None
    """The ranking score: ``predicted`` plus ``pessimism`` SDs on the unfavourable side."""
    fold_predictions: list[Number] = Field(default_factory=list)
    full_model_predicted: Number = None
    candidates: Count = 0
    """Candidates inside the trust region that were ranked."""
    trust_radius: Number = None
    """Largest distance (unit coordinates) a candidate may have to a measured configuration."""
    region: list[RegionRange] = Field(default_factory=list)
    j_source: Number = None
    """Predicted source return (mean over contexts; a full-data surrogate of ``j_source``)."""
    j_target: Number = None
    j_source_by_context: dict[str, Number] = Field(default_factory=dict)
    j_target_by_context: dict[str, Number] = Field(default_factory=dict)
    j_source_percentile: Number = None
    """Share of measured configurations (same context) whose source return is below the predicted
    one, averaged over contexts: near 0, a "best gap" that learned little."""
    source_floor: Number = None
    """Goal ``robust``: the source-return percentile its candidates had to reach (predicted, among the
    measured configurations of each context, averaged over the contexts); ``candidates`` counts those
    that did."""


class Skipped(Record):
    what: str
    why: str


class Correlation(Record):
    """S(theta) against the gap in a set of rows (:mod:`shaprl_ray.analysis.sensitivity_relation`)."""

    n: Count
    spearman_gap: Number
    p_gap: Number
    spearman_abs_gap: Number
    p_abs_gap: Number
    partial_spearman_abs_gap: Number = None
    """Spearman correlation of S and |gap| given J_source (per context only)."""
    p_partial: Number = None
    elasticity_spearman: Number = None
    """Spearman's rho of S / |J_source| and |gap| / |J_source| (per context only)."""
    p_elasticity: Number = None
    """Permutation p-value of ``elasticity_spearman`` (S permuted, the denominators kept)."""
    n_below_2se: Count | None = None
    """Rows whose S is below twice its standard error (None: no row records the error)."""


class ContextCorrelation(Correlation):
    task: str
    direction: str
    p_abs_gap_holm: Number = None
    """``p_abs_gap``, Holm-adjusted across the contexts (as are the two below)."""
    p_partial_holm: Number = None
    p_elasticity_holm: Number = None


class SensitivitySettings(Record):
    delta: float
    episodes: int


class ArmRecord(Record):
    """The rows of one task, testbed and direction: policies trained in one environment, evaluated
    in another (:mod:`~shaprl_ray.analysis.testbeds`)."""

    task: str
    testbed: str
    direction: str
    source_env: str
    source_env_digest: str
    target_env: str
    target_env_digest: str
    change: str
    """What the target changes over the source: ``environment`` (another id), ``parameters`` (the
    same id, other kwargs or physics scales) or ``none``."""
    n_rows: Count
    n_configs: Count
    mean: Number
    """Mean target over configurations (each configuration's seed mean weighing the same)."""
    ci_low: Number
    ci_high: Number
    """95% percentile bootstrap interval of ``mean`` over configurations."""


class ArmPair(Record):
    """Two arms of one task in different testbeds, paired by algorithm, configuration and seed."""

    task: str
    algorithm: str
    """An algorithm, or ``all`` of them together."""
    arm_a: str
    arm_b: str
    """``<testbed> <direction>`` of each arm."""
    change_a: str
    change_b: str
    same_training: bool
    """Every pair trained in the same environment (id and digest): the difference is the targets'."""
    n_pairs: Count
    n_configs: Count
    mean_a: Number
    mean_b: Number
    """Each arm's mean target over the paired configurations."""
    difference: Number
    """Mean over configurations of the paired difference ``a - b`` (target units)."""
    ci_low: Number
    ci_high: Number
    """95% cluster bootstrap interval of ``difference`` (configurations resampled, seeds together)."""
    p_sign_flip: Number
    """Two-sided sign-flip permutation p of ``difference`` over configurations."""
    flips: Count
    """Sign patterns the p comes from (exact: every one, ``2^n_configs``)."""
    p_holm: Number = None
    """``p_sign_flip`` Holm-adjusted across the section's pairs."""
    j_source_difference: Number
    """Mean paired difference of ``j_source``: near 0 where the pairs trained the same policy."""


class SideBySideSection(Record):
    """``summary.json``'s ``testbeds``: the testbeds of a pooled dataset side by side."""

    target: str
    arms: list[ArmRecord]
    pairs: list[ArmPair]
    n_boot: Count


class SensitivitySection(Record):
    """S(theta) against the gap, and the surrogates of S(theta) itself."""

    settings: SensitivitySettings | None = None
    pooled: Correlation
    """Every row together: contexts of tenfold different return scales, so no test of Theorem 1."""
    by_context: list[ContextCorrelation]
    permutations: int | None = None
    """Monte Carlo permutations of the elasticity test."""
    permutation_seed: int | None = None
    surrogates: list[SurrogateScore] = Field(default_factory=list)
    rankings: dict[str, list[RankingEntry]] = Field(default_factory=dict)


# --- ``practice``: the practitioner's questions (:mod:`shaprl_ray.analysis.practice`) ----------------
class DefaultRecord(Record):
    """Where the games start for one hyperparameter (:class:`~shaprl_ray.analysis.tunability.Default`)."""

    hyperparameter: str
    sb3: float | int | str
    values: list[float]
    treatment: str
    note: str = ""


class Estimate(Record):
    """A value of the full-data surrogate with its interval over the fold models."""

    value: Number
    low: Number = None
    high: Number = None


class PairGain(Record):
    a: str
    b: str
    gain: Estimate
    """Tuning the pair together, the rest at the defaults."""
    synergy: Number
    """``v({a, b}) - v({a}) - v({b})``: what tuning them together adds."""


class TunabilityRecord(Record):
    """The tunability game of one algorithm in one context (``all``: the mean over the contexts)."""

    algorithm: str
    context: str
    default_prediction: Number
    """The fold models at SB3's defaults, or the nearest point of the space (target units; see ``defaults``)."""
    incumbent: dict[str, float | int]
    """The full-data surrogate's best configuration with everything tuned (where the ablation goes)."""
    incumbent_prediction: Number
    """The cross-fitted incumbents' prediction: each fold model's pick scored by another fold model."""
    gain: Estimate
    """What tuning everything buys (target units, positive = better), cross-fitted: the mean over the
    R x K fold models of the gain of one's pick scored by the next of its repeat, with their
    jackknife interval; negative where the picks do not carry over."""
    single: dict[str, Estimate]
    """What tuning each hyperparameter alone buys."""
    pairs: list[PairGain]
    shapley: dict[str, Estimate]
    """The Shapley split of ``gain`` over the hyperparameters (HyperSHAP's tunability game)."""
    candidates: int


class AblationStepRecord(Record):
    hyperparameter: str
    value: float | int
    gain: Number
    """Cumulative gain after switching it (target units)."""


class AblationRecord(Record):
    algorithm: str
    context: str
    incumbent: dict[str, float | int]
    path: list[AblationStepRecord]
    shapley: dict[str, Number]
    """The Shapley split of the incumbent's gain (HyperSHAP's ablation game)."""
    local_importance: dict[str, Number]
    """Each hyperparameter's share of the variance around the incumbent (DeepCAVE's LPI)."""


class PairShareRecord(Record):
    a: str
    b: str
    share: Number


class FanovaRecord(Record):
    algorithm: str
    context: str
    variance: Number
    main: dict[str, Number]
    total: dict[str, Number]
    pairs: list[PairShareRecord]
    higher_order: Number
    points: int


class ImportanceRecord(Record):
    """The hyperparameters by fANOVA total share, mean |SHAP| and permutation importance."""

    algorithm: str
    measures: dict[str, dict[str, Number]]
    ranks: dict[str, list[int]]
    features: list[str]
    spearman: dict[str, Number]
    top: dict[str, str]
    disagreements: list[str]
    agree_on_top: bool


class TransferRecord(Record):
    """A held-out context ranked by a surrogate that never saw its task (or direction)."""

    algorithm: str
    held_out: str
    context: str
    configs: int
    spearman: Number
    p: Number
    reference_spearman: Number
    top_percentile: Number


class ConcordanceRecord(Record):
    algorithm: str
    what: str
    raters: list[str]
    items: int
    w: Number
    mean_spearman: Number
    p: Number
    permutations: int


class CrossContextRecord(Record):
    algorithm: str
    contexts: list[str]
    spearman: list[list[Number]]
    mean_spearman: Number
    p: Number
    permutations: int


class ConformalRecord(Record):
    """Split-conformal half-widths of a scope's predictions (their coverage: ``shaprl validate``'s
    ``control_coverage``, on its random-control arms)."""

    scope: str
    level: float
    unit: str
    half_width: dict[str, Number]
    """Per cell (``task/direction``), target units; null: too few configurations for the level."""
    configs: dict[str, int]
    pooled: Number


class TargetBestRecord(Record):
    target: str
    config: dict[str, float | int]
    predicted: Number
    percentile: dict[str, Number]


class TargetComparisonRecord(Record):
    algorithm: str
    targets: list[str]
    best: list[TargetBestRecord]
    importance_ranks: dict[str, list[int]] = Field(default_factory=dict)
    importance_spearman: dict[str, Number] = Field(default_factory=dict)
    gap_from_returns_spearman: Number = None
    candidates: int


class PracticeSettings(Record):
    """The knobs the stage ran with (:class:`~shaprl_ray.analysis.options.PracticeOptions`)."""

    candidates: int
    grid_points: int
    level: float
    permutations: int
    importance_repeats: int


class PracticeSection(Record):
    """``summary.json``'s ``practice``: the practitioner's questions (:mod:`~shaprl_ray.analysis.practice`)."""

    defaults: dict[str, list[DefaultRecord]]
    tunability: list[TunabilityRecord]
    ablation: list[AblationRecord]
    fanova: list[FanovaRecord]
    importance: list[ImportanceRecord]
    loto: list[TransferRecord]
    lodo: list[TransferRecord]
    concordance: list[ConcordanceRecord]
    cross_context: list[CrossContextRecord]
    conformal: list[ConformalRecord]
    targets: list[TargetComparisonRecord]
    settings: PracticeSettings


class ClaimRecord(Record):
    """One claim about the study's patterns, judged with its uncertainty
    (:mod:`~shaprl_ray.analysis.claims`)."""

    pattern: str
    """Which group of claims it belongs to (the paper's pattern number)."""
    claim: str
    """The claim in words, as its source states it."""
    kind: str
    """``direction``, ``rank``, ``interaction_rank``, ``sensitivity``, ``agreement``, ``effect`` or ``selection``."""
    statistic: str
    """What ``estimate`` measures, oriented so that a positive value means the claim holds."""
    estimate: Number
    low: Number
    high: Number
    """Its 95% interval (percentile bootstrap over configurations, or the method's own)."""
    method: str
    """``bootstrap over configurations`` (``draws`` resamples, no refits), ``held-out t`` or
    ``fold-model jackknife``."""
    draws: Count = 0
    exceed: Count = 0
    """Resamples on the claim's wrong side (estimate <= 0): the bootstrap p is ``(1 + exceed) / (draws + 1)``."""
    p: Number = None
    """One-sided p that the claim's statistic is not positive (with ``requires``: the larger of the two p)."""
    p_adjusted: Number = None
    """Holm-adjusted across every claim of :class:`ClaimsSection`."""
    detectable: Number = None
    """The smallest positive value of the statistic the test would find with 80% power at the family's
    first Holm threshold (``alpha / claims``), on the statistic's scale."""
    verdict: str
    """``holds`` (p_adjusted <= alpha), ``does not hold`` (the interval lies wholly at or below 0) or
    ``not shown`` (neither: see ``detectable``)."""
    rank_low: Number = None
    rank_high: Number = None
    """Rank claims: the 95% bootstrap interval of the claimed item's rank."""
    parts: dict[str, Number] = Field(default_factory=dict)
    """The numbers the statistic is made of (per scope, per group, per feature)."""
    goal: str = ""
    """Selection claims: the selections' goal (``best`` or ``worst``)."""


class ClaimsSection(Record):
    """Claims judged together: one Holm adjustment across all of them at ``alpha``."""

    alpha: float
    draws: Count
    correction: str = "Holm across all claims"
    claims: list[ClaimRecord] = Field(default_factory=list)


class SurrogateSettings(Record):
    iterations: int
    learning_rate: float
    depth: int
    border_count: int = 254
    seed: int
    threads: int
    forest_trees: int


class OptionsRecord(Record):
    """The analysis options the numbers were computed with."""

    seed: int
    folds: int
    n_boot: int
    scopes: list[str]
    interaction_rows: int | None
    n_candidates: int
    surrogate: SurrogateSettings
    repeats: int = 1
    forest_repeats: int = 1
    permutations: int = 0
    null_permutations: int = 0
    alpha: float = 0.05
    include_validation: bool = False
    pessimism: float = 0.0
    region_share: float = 0.0
    budget: int | None = None
    """The budget (training steps) of the analysed rows; None: each trial's final row."""


class CurvePoint(Record):
    """One point of a learning curve: a quantity over the configurations of one algorithm x context
    at one budget (each configuration its seeds' mean)."""

    algorithm: str
    context: str
    """``task/direction``."""
    budget: Count
    """Training steps."""
    quantity: str
    """``j_source``, ``j_target``, ``gap`` or the analysis's target."""
    n_configs: Count
    median: Number
    q25: Number
    q75: Number


class BudgetRanking(Record):
    """One algorithm scope fitted at one budget: its score and its hyperparameters' ranking."""

    scope: str
    """The algorithm."""
    budget: Count
    n_configs: Count
    cv_r2: Number
    cv_r2_low: Number = None
    cv_r2_high: Number = None
    p_permutation: Number = None
    informative: bool
    ranking: list[RankingEntry]


class RankAgreement(Record):
    """Whether an algorithm's hyperparameter ranking at a budget agrees with the final budget's.

    ``tau`` is Kendall's tau between the two budgets' mean |SHAP| of the algorithm's hyperparameters
    (full-data surrogates); its interval is the delete-d jackknife over the paired fold models (the
    same held-out configurations at both budgets); ``p_null`` is the exact probability of a tau at
    least this large between two unrelated rankings of as many hyperparameters.
    """

    scope: str
    budget: Count
    final_budget: Count
    features: list[str]
    tau: Number
    tau_low: Number
    tau_high: Number
    p_null: Number
    top_same: bool
    """The top hyperparameter is the same at both budgets."""
    agrees: bool
    """``p_null <= alpha`` and the same top hyperparameter: the budget is a cheap pilot of the final one."""


class LearningSection(Record):
    """What changes over training, where the dataset has rows at several budgets (checkpoints)."""

    budgets: list[int]
    """The budgets (training steps) the rows were measured at."""
    analysed_budget: Count
    """The budget the rest of the summary is at."""
    curves: list[CurvePoint]
    rankings: list[BudgetRanking] = Field(default_factory=list)
    """Each algorithm scope at each budget (empty with ``--no-learning``)."""
    agreement: list[RankAgreement] = Field(default_factory=list)
    """Each budget's ranking against the final budget's, per algorithm."""


class Provenance(Record):
    shaprl_version: str | None
    created: str
    """When the analysis ran (ISO 8601)."""
    command: list[str]
    """The command line that ran it."""


class Summary(Record):
    """The contents of ``summary.json``."""

    schema_version: int = SCHEMA_VERSION
    dataset: str
    provenance: Provenance
    study: StudyDescription
    target: TargetInfo
    options: OptionsRecord
    surrogates: list[SurrogateScore]
    rankings: dict[str, list[RankingEntry]]
    interactions: dict[str, Interactions]
    lr_gamma_grid: dict[str, LrGammaGrid]
    selections: list[Selection]
    skipped: list[Skipped]
    sensitivity: SensitivitySection | None = None
    testbeds: SideBySideSection | None = None
    """The testbeds side by side (:mod:`~shaprl_ray.analysis.testbeds`); None where the rows come from one."""
    methods: dict[str, str] = Field(default_factory=dict)
    """One sentence per statistical method the numbers come from (SHAP values, intervals, nulls, ...)."""
    spaces: dict[str, dict[str, SpaceRange]] = Field(default_factory=dict)
    """Each algorithm's effective space, where selection candidates come from."""
    space_source: str = ""
    """``study.toml`` (its ``[space.*]`` tables) or ``observed`` (the measured ranges)."""
    failures: list[FailureRate] = Field(default_factory=list)
    practice: PracticeSection | None = None
    """The practitioner's questions (:mod:`~shaprl_ray.analysis.practice`); None where the stage did not run."""
    learning: LearningSection | None = None
    """Learning curves and the importance at every budget (:mod:`~shaprl_ray.analysis.learning`);
    None where the rows have one budget."""
    claims: ClaimsSection | None = None
    """Claims about the patterns judged with their uncertainty (:func:`~shaprl_ray.analysis.claims.test_claims`);
    None where none were tested."""
    timing: dict[str, float] = Field(default_factory=dict)
    """Wall times, seconds (the only part that differs between two runs of the same analysis)."""

    def surrogate(self, scope: str) -> SurrogateScore | None:
        """The score of ``scope``'s surrogate, if it was fitted."""
        return next((s for s in self.surrogates if s.scope == scope), None)


VALIDATION_SCHEMA_VERSION = 1
VALIDATION_FILE = "validation.json"


class ValidationArm(Record):
    """One configuration ``shaprl validate`` trained in one context, with the context's K seeds."""

    config_id: str
    arm: str
    """``selected``, ``default`` (SB3's), ``incumbent`` (the best measured) or ``random``."""
    label: str
    algorithm: str
    context: str
    config: dict[str, float | int]
    n_planned: Count
    n_ok: Count
    n_failed: Count
    """Failed trials, and trials whose target could not be computed."""
    mean: Number
    """Mean target over the trials that did not fail."""
    ci95: tuple[Number, Number]
    """t-interval of ``mean`` over those trials."""
    scored_mean: Number
    """Mean target with every failed trial counted as the context's worst value (what the tests use)."""


class ValidatedSelection(Record):
    """A selection in one context: its measured value and its rank among the random controls."""

    scope: str
    goal: str
    algorithm: str
    context: str
    config_id: str
    config: dict[str, float | int]
    predicted: Number
    measured_mean: Number
    ci95: tuple[Number, Number]
    scored_mean: Number
    n_ok: Count
    n_failed: Count
    n_controls: Count
    control_mean: Number
    """Mean of the random controls' scored means."""
    share_of_random_beaten: Number
    """Share of the controls whose scored mean the selection's beats in the predicted direction (ties 1/2)."""
    rank: Number
    """Rank among the controls and itself, 1 = most as predicted (mid-ranks for ties)."""
    default_mean: Number = None
    incumbent_mean: Number = None
    incumbent_recorded: Number = None
    """The incumbent's seed mean in the analysed dataset (its failures counted as the worst value)."""
    conformal_half_width: Number = None
    """Half-width of the analysis's conformal interval for a seed mean in this context (target
    units); None where the analysis ran no practice stage for the scope."""
    within_conformal: bool | None = None
    """Whether ``measured_mean`` lies within ``predicted`` +- ``conformal_half_width``."""


class ValidationVerdict(Record):
    """One pre-planned test of ``shaprl validate``."""

    scope: str
    goal: str
    algorithm: str
    comparison: str
    """``random``, ``default`` or ``incumbent``."""
    hypothesis: str
    test: str
    contexts: Count
    statistic: Number
    p_value: Number
    p_holm: Number
    """``p_value`` Holm-adjusted across every verdict of the report."""
    null: str
    """``exact`` or ``monte carlo``."""
    permutations: int
    """Size of the exact null's permutation set, or the Monte Carlo draws."""
    permutation_seed: int | None
    alpha: float
    as_predicted: bool | None
    """``p_holm < alpha``; None where the test could not be made."""
    failure_rate_selection: Number
    failure_rate_comparison: Number


class ValidationReport(Record):
    """The contents of ``validation.json`` (written by ``shaprl validate``)."""

    schema_version: int = VALIDATION_SCHEMA_VERSION
    analysis: str
    dataset: str | None
    target: str
    lower_is_better: bool
    space_source: str
    """Where the random controls' space came from."""
    seeds: dict[str, list[int]]
    """The K training seeds of each context (every arm of a context gets the same)."""
    complete: bool
    missing_trials: list[str]
    failure_rates: dict[str, Number]
    """Share of failed trials per arm kind."""
    arms: list[ValidationArm]
    selections: list[ValidatedSelection]
    verdicts: list[ValidationVerdict]
    warnings: list[str]
    conformal_level: Number = None
    """Nominal coverage of the analysis's conformal intervals (None: it made none)."""
    conformal_coverage: Number = None
    """Share of the selections' measured means inside their conformal intervals: the intervals'
    coverage on freshly trained configurations (to read against ``conformal_level``)."""
    conformal_n: int = 0
    """How many selection x context means that coverage counts."""
    control_coverage: Number = None
    """Share of the random controls' scored means (failed seeds at the context's worst) inside the
    analysis's surrogate's prediction +- its conformal half-width: the coverage conformal promises,
    on configurations drawn like the study's (the selections, chosen for their predictions, are not)."""
    control_n: int = 0
    """How many random control x context means that coverage counts."""


M = TypeVar("M", bound=BaseModel)


def _write_model(model: BaseModel, path: Path) -> Path:
    """Write ``model`` as JSON to ``path`` whole: a temporary file beside it, then renamed."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(model.model_dump(mode="json"), indent=2, allow_nan=False) + "\n")
    tmp.replace(path)
    return path


Upgrade = Callable[[dict[str, Any]], dict[str, Any]]


def _without_figures(data: dict[str, Any]) -> dict[str, Any]:
    """Version 2 to 3: the report's figure names left the summary (the report keeps its own ``figures/``)."""
    return {k: v for k, v in data.items() if k != "figures"} | {"schema_version": 3}


#: The conformal records' fields of version 3 that re-split the calibration scores to count a coverage.
HELD_OUT_COVERAGE = ("coverage", "coverage_by_cell", "n", "mean_half_width")


def _without_held_out_coverage(data: dict[str, Any]) -> dict[str, Any]:
    """Version 3 to 4: the conformal records lose their held-out coverage (exchangeable scores re-split
    cover at the level by construction; ``shaprl validate`` measures it on its random controls)."""
    practice = data.get("practice")
    if isinstance(practice, dict) and isinstance(practice.get("conformal"), list):
        conformal = [
            {k: v for k, v in c.items() if k not in HELD_OUT_COVERAGE} if isinstance(c, dict) else c
            for c in practice["conformal"]
        ]
        data = {**data, "practice": {**practice, "conformal": conformal}}
    return data | {"schema_version": 4}


#: A summary of an earlier version -> the same summary one version on (what was removed or renamed).
UPGRADES: dict[int, Upgrade] = {2: _without_figures, 3: _without_held_out_coverage}


def _read_model(
    model: type[M],
    path: Path,
    version: int,
    what: str,
    missing: str,
    stale: str = "",
    upgrades: Mapping[int, Upgrade] | None = None,
) -> M:
    """The validated ``model`` in ``path``; a one-line :class:`ShaprlError` for a missing file
    (``missing``), bad JSON, another ``schema_version`` that ``upgrades`` cannot bring to
    ``version`` (``what`` names the schema, ``stale`` says what to do) or a field that breaks the schema."""
    if not path.is_file():
        raise ShaprlError(missing)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ShaprlError(f"{path}: not JSON ({exc})") from None
    found = data.get("schema_version") if isinstance(data, dict) else None
    upgrades = upgrades or {}
    while isinstance(found, int) and found != version and found in upgrades:
        data = upgrades[found](data)
        found = data["schema_version"]
    if isinstance(found, int) and not isinstance(found, bool) and found > version:
        raise ShaprlError(
            f"{path}: {what} schema version {found}, written by a newer shaprl-ray than this one (it reads "
            f"{version}): upgrade shaprl-ray to read it"
        )
    if found != version:
        raise ShaprlError(f"{path}: {what} schema version {found!r}, this shaprl-ray reads {version}{stale}")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise ShaprlError(f"{path}: {'.'.join(str(p) for p in first['loc'])}: {first['msg']}") from None


def write_validation(report: ValidationReport, out: str | os.PathLike) -> Path:
    """Write ``report`` as ``<out>/validation.json`` (written whole: a temporary file, then renamed)."""
    return _write_model(report, Path(out) / VALIDATION_FILE)


def read_validation(out: str | os.PathLike) -> ValidationReport:
    """The validated ``validation.json`` of a validation folder; a one-line :class:`ShaprlError` otherwise."""
    missing = f"{out}: no {VALIDATION_FILE} (run `shaprl validate` first)"
    return _read_model(ValidationReport, Path(out) / VALIDATION_FILE, VALIDATION_SCHEMA_VERSION, "validation", missing)


def write_summary(summary: Summary, out: str | os.PathLike) -> Path:
    """Write ``summary`` as ``<out>/summary.json`` (written whole: a temporary file, then renamed)."""
    return _write_model(summary, Path(out) / SUMMARY_FILE)


def read_summary(analysis_dir: str | os.PathLike) -> Summary:
    """The validated summary of an analysis folder; a one-line :class:`ShaprlError` otherwise."""
    missing = f"{analysis_dir}: no {SUMMARY_FILE} (run `shaprl analyze` first)"
    stale = "; run `shaprl analyze` again"
    return _read_model(Summary, Path(analysis_dir) / SUMMARY_FILE, SCHEMA_VERSION, "summary", missing, stale, UPGRADES)


def json_schema() -> dict[str, Any]:
    """The JSON Schema of ``summary.json``."""
    return Summary.model_json_schema()
