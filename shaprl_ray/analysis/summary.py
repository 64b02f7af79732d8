"""``summary.json``: the numbers of one analysis, as one typed schema.

The analysis builds a :class:`Summary` and writes it once; every reader (the report, ``shaprl
validate``, the Ray jobs, the README generator) reads it back through :func:`read_summary`, which
validates it, rather than through hand-typed keys. A number that could not be measured (a NaN) is
``null`` in the file and None here. :data:`SCHEMA_VERSION` changes whenever a field is renamed or
removed (adding a field keeps it); a summary of another version is refused with one line.

:func:`json_schema` gives the file's JSON Schema.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError

from shaprl_ray.errors import ShaprlError

SCHEMA_VERSION = 1
SUMMARY_FILE = "summary.json"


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


class SurrogateScore(Record):
    """Out-of-fold scores of one scope's surrogate and of its baselines, on the same folds."""

    scope: str
    scope_type: str
    target: str
    n_rows: Count
    n_configs: Count
    folds: Count
    cv_r2: Number
    cv_mae: Number
    rf_cv_r2: Number
    rf_cv_mae: Number
    constant_cv_r2: Number
    constant_cv_mae: Number
    informative: bool
    seed_variance_fraction: Number
    r2_ceiling: Number
    seeds_per_config: Number
    features: list[str]
    expected_value: Number


class RankingEntry(Record):
    feature: str
    mean_abs_shap: Number
    ci_low: Number
    ci_high: Number
    rank: Count
    rank_ci_low: Number
    rank_ci_high: Number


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
    learning_rate_edges: list[float]
    gamma_edges: list[float]
    mean: list[list[Number]]
    count: list[list[int]]


class ClosestMeasured(Record):
    """The measured configuration nearest to a selection in one context."""

    task: str
    direction: str
    config_id: str
    config: dict[str, float | int]
    distance: Number
    measured: Number
    n_seeds: Count


class Selection(Record):
    """A configuration a surrogate selects (the paper's Pattern 4)."""

    scope: str
    goal: str
    algorithm: str
    config: dict[str, float | int]
    predicted: Number
    by_context: dict[str, Number]
    expected_value: Number
    shap: dict[str, Number]
    closest: list[ClosestMeasured]


class Skipped(Record):
    what: str
    why: str


class Correlation(Record):
    """S(theta) against the gap in a set of rows (:mod:`shaprl_ray.analysis.sensitivity`)."""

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


class SurrogateSettings(Record):
    iterations: int
    learning_rate: float
    depth: int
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
    figures: list[str] = Field(default_factory=list)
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


def write_validation(report: ValidationReport, out: str | os.PathLike) -> Path:
    """Write ``report`` as ``<out>/validation.json`` (written whole: a temporary file, then renamed)."""
    path = Path(out) / VALIDATION_FILE
    tmp = path.with_name(f".{VALIDATION_FILE}.tmp")
    tmp.write_text(json.dumps(report.model_dump(mode="json"), indent=2, allow_nan=False) + "\n")
    tmp.replace(path)
    return path


def read_validation(out: str | os.PathLike) -> ValidationReport:
    """The validated ``validation.json`` of a validation folder; a one-line :class:`ShaprlError` otherwise."""
    path = Path(out) / VALIDATION_FILE
    if not path.is_file():
        raise ShaprlError(f"{out}: no {VALIDATION_FILE} (run `shaprl validate` first)")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ShaprlError(f"{path}: not JSON ({exc})") from None
    version = data.get("schema_version") if isinstance(data, dict) else None
    if version != VALIDATION_SCHEMA_VERSION:
        raise ShaprlError(
            f"{path}: validation schema version {version!r}, this shaprl-ray reads {VALIDATION_SCHEMA_VERSION}"
        )
    try:
        return ValidationReport.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise ShaprlError(f"{path}: {'.'.join(str(p) for p in first['loc'])}: {first['msg']}") from None


def write_summary(summary: Summary, out: str | os.PathLike) -> Path:
    """Write ``summary`` as ``<out>/summary.json`` (written whole: a temporary file, then renamed)."""
    path = Path(out) / SUMMARY_FILE
    tmp = path.with_name(f".{SUMMARY_FILE}.tmp")
    tmp.write_text(json.dumps(summary.model_dump(mode="json"), indent=2, allow_nan=False) + "\n")
    tmp.replace(path)
    return path


def read_summary(analysis_dir: str | os.PathLike) -> Summary:
    """The validated summary of an analysis folder; a one-line :class:`ShaprlError` otherwise."""
    path = Path(analysis_dir) / SUMMARY_FILE
    if not path.is_file():
        raise ShaprlError(f"{analysis_dir}: no {SUMMARY_FILE} (run `shaprl analyze` first)")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ShaprlError(f"{path}: not JSON ({exc})") from None
    version = data.get("schema_version") if isinstance(data, dict) else None
    if version != SCHEMA_VERSION:
        raise ShaprlError(
            f"{path}: summary schema version {version!r}, this shaprl-ray reads {SCHEMA_VERSION}; "
            "run `shaprl analyze` again"
        )
    try:
        return Summary.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise ShaprlError(f"{path}: {where}: {first['msg']}") from None


def json_schema() -> dict[str, Any]:
    """The JSON Schema of ``summary.json``."""
    return Summary.model_json_schema()
