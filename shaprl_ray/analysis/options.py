"""The analysis options, declared once: ``shaprl analyze``, ``jobs/analyze.py`` and the demo derive
their arguments and defaults from :class:`AnalysisOptions` (:func:`add_arguments`, :func:`from_args`).

Importing this module costs no CatBoost, SHAP or scikit-learn: the command line is built from it.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import MISSING, dataclass, field, fields, replace
from typing import Any

from shaprl_ray.analysis.targets import TARGETS
from shaprl_ray.errors import ShaprlError, check_name
from shaprl_ray.vocab import POOL_KEYS, SCOPE_TYPES


def _flag(help: str, flag: str | None = None, **argparse_kwargs: Any) -> dict[str, Any]:
    """Field metadata that makes an option a command-line flag (``--<name>`` unless ``flag``)."""
    return {"help": help, "flag": flag, "argparse": argparse_kwargs}


def _scope_types(text: str) -> tuple[str, ...]:
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated scope types from {', '.join(SCOPE_TYPES)}")
    try:
        for name in names:
            check_name("scope type", name, SCOPE_TYPES)
    except ShaprlError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return names


def _pool_keys(text: str) -> tuple[str, ...]:
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    for name in names:
        check_name("pool key", name, POOL_KEYS)
    return names


@dataclass(frozen=True)
class SurrogateParams:
    """CatBoost settings of every surrogate fit."""

    # 200 rounds of depth-5 trees score within 0.01 R^2 of 300 x depth 6 on the published data
    # and make interaction values ~5x cheaper (their cost grows steeply with depth). These settings
    # were chosen on the published data itself, not by a nested procedure; the summary's methods
    # say so, since its CV scores on that data carry the choice's optimism.
    iterations: int = 200
    """Boosting rounds."""
    learning_rate: float = 0.1
    """Shrinkage per round."""
    depth: int = 5
    """Depth of the symmetric trees."""
    # 64 split candidates instead of CatBoost's 254 make a fit ~40% cheaper and move no scope's CV
    # R^2 on the published data beyond its repeats' spread (benchmarks/bench_surrogate_settings.py).
    border_count: int = 64
    """Split candidates per numeric feature."""
    seed: int = 0
    """Random seed (CatBoost and the folds); the analysis sets it to its own ``seed``."""
    threads: int = 2
    """CPU cores the analysis uses: that many worker processes, each fit single-threaded, so the
    numbers do not depend on it (1: no worker processes)."""
    forest_trees: int = 100
    """Trees of the random forest on the surrogate's own features (the ``rf_same`` baseline)."""


@dataclass(frozen=True)
class PracticeOptions:
    """Knobs of the practitioner's stage (:mod:`~shaprl_ray.analysis.practice`; ``AnalysisOptions.practice``).

    The stage refits nothing the statistics fitted: it reads the algorithm scopes' full-data
    surrogates and every repeat's fold models, and fits only the leave-one-task-out,
    leave-one-direction-out and per-context surrogates and the one compared target the selections'
    return surrogates do not cover (15 fits per algorithm on the published data).
    """

    enabled: bool = field(
        default=True,
        metadata=_flag(
            "skip the practitioner's stage (tunability, fANOVA, transfer, conformal)",
            flag="--no-practice",
            action="store_false",
        ),
    )
    """Run the stage for every algorithm scope."""
    candidates: int = field(
        default=1000,
        metadata=_flag(
            "random-search candidates per coalition of the tunability game", flag="--practice-candidates", metavar="N"
        ),
    )
    """Random-search candidates per coalition of the tunability game, and of the target comparison."""
    grid_points: int = 16
    """fANOVA grid points per continuous range."""
    level: float = field(
        default=0.9,
        metadata=_flag(
            "coverage level of the conformal prediction intervals", flag="--conformal-level", metavar="LEVEL"
        ),
    )
    """Coverage level of the conformal intervals."""
    permutations: int = 999
    """Permutations of Kendall's W and of the cross-context transfer (no refits: cheap)."""
    importance_repeats: int = 3
    """Permutations per fold model and hyperparameter of the permutation importance."""

    def __post_init__(self) -> None:
        for name in ("candidates", "grid_points", "permutations", "importance_repeats"):
            if getattr(self, name) < (2 if name == "grid_points" else 1):
                raise ShaprlError(f"practice {name}: {getattr(self, name)} is too small")
        if not 0 < self.level < 1:
            raise ShaprlError(f"conformal level: {self.level} is not between 0 and 1")


@dataclass(frozen=True)
class AnalysisOptions:
    """Knobs of one analysis (the fields with a ``flag`` are ``shaprl analyze`` options)."""

    target: str = field(default="gap", metadata=_flag("what the surrogate predicts", choices=list(TARGETS)))
    """``gap``, ``j_target``, ``transfer_ratio`` or ``sensitivity`` (:mod:`shaprl_ray.analysis.targets`)."""
    seed: int = field(default=0, metadata=_flag("seed of every random choice of the analysis"))
    """Seed of every random choice (CatBoost, folds, permutations, candidates)."""
    folds: int = field(default=5, metadata=_flag("cross-validation folds, grouped by configuration"))
    """Cross-validation folds K."""
    repeats: int = field(default=5, metadata=_flag("repeats of the K-fold cross-validation, each with new folds"))
    """Repeats R of the K-fold cross-validation: R x K fold models per scope, the paired tests'
    folds and the ensemble behind the intervals and the pessimistic selection."""
    forest_repeats: int = 2
    """How many of the repeats also fit the two random-forest baselines (on the same folds); each
    forest costs 2-8 CatBoost fits, and 2 x K paired folds already decide their comparison."""
    permutations: int = field(
        default=19, metadata=_flag("label permutations of the cross-validation's permutation test")
    )
    """Permutations of the test of the CV score (each a K-fold refit)."""
    # The null refits measure the scale of an importance under the null; whether a feature matters
    # is tested on held-out configurations (heldout_importance), so ten refits are enough.
    null_permutations: int = field(
        default=10, metadata=_flag("permutations (each a refit) per feature of the importance null")
    )
    """Refits per feature with that feature permuted across configurations: the null of its mean |SHAP|."""
    n_boot: int = field(
        default=200,
        metadata=_flag(
            "draws from the intervals' normal approximation for the rank intervals", flag="--bootstrap", metavar="N"
        ),
    )
    """Draws from the jackknife's normal approximation of the importances, whose ranks give the rank intervals."""
    alpha: float = 0.05
    """Level of every test (permutation, null with Holm's correction, paired comparison)."""
    scopes: tuple[str, ...] = field(
        default=SCOPE_TYPES,
        metadata=_flag(f"comma-separated scope types to fit, from {','.join(SCOPE_TYPES)}", type=_scope_types),
    )
    """Which scope types get a surrogate (a subset of :data:`~shaprl_ray.vocab.SCOPE_TYPES`)."""
    include_validation: bool = field(
        default=False, metadata=_flag("analyse the rows of `shaprl validate` too", action="store_true")
    )
    budget: int | None = field(
        default=None,
        metadata=_flag(
            "analyse the rows measured at this many training steps (a checkpoint) (default: each trial's final row)",
            metavar="STEPS",
            type=int,
        ),
    )
    """The budget (training steps) of the rows the surrogates are fitted on; None: each trial's final row."""
    learning: bool = field(
        default=True,
        metadata=_flag(
            "skip the algorithm scopes at the dataset's other budgets (the importance's learning curve)",
            flag="--no-learning",
            action="store_false",
        ),
    )
    """Where the rows have several budgets: also fit each algorithm scope at every other budget."""
    """Whether rows of kind ``validation`` enter the analysis beside the study's rows."""
    pool: tuple[str, ...] = field(
        default=(),
        metadata=_flag(
            f"comma-separated keys the rows may differ in, each then a feature, from {','.join(POOL_KEYS)}",
            type=_pool_keys,
        ),
    )
    """What the rows may differ in (:data:`~shaprl_ray.vocab.POOL_KEYS`): testbed, budget, twin version, backend;
    each is then a categorical feature (:mod:`shaprl_ray.analysis.pooling`). Default: none."""
    interaction_rows: int | None = 1000
    """Rows per algorithm whose interaction values are computed (a seeded subsample; None: all)."""
    n_candidates: int = 4000
    """Random-search candidates per algorithm when selecting (before the trust region)."""
    pessimism: float = 1.0
    """Selections rank candidates by the fold models' mean plus this many of their SDs (the worse side)."""
    region_share: float = 0.01
    """Share of the ranked candidates (at least 10) whose ranges make the near-optimal region."""
    surrogate: SurrogateParams = field(default_factory=SurrogateParams)
    """CatBoost settings."""
    practice: PracticeOptions = field(default_factory=PracticeOptions)
    """The practitioner's stage (its fields with a ``flag`` are ``shaprl analyze`` options too)."""

    def __post_init__(self) -> None:
        check_name("target", self.target, TARGETS)
        if not self.scopes:
            raise ShaprlError(f"scopes: name at least one scope type of {', '.join(SCOPE_TYPES)}")
        for scope_type in self.scopes:
            check_name("scope type", scope_type, SCOPE_TYPES)
        for name in ("folds", "repeats", "n_boot", "n_candidates"):
            if getattr(self, name) < (2 if name == "folds" else 1):
                raise ShaprlError(f"{name}: {getattr(self, name)} is too small")
        if not 1 <= self.forest_repeats <= self.repeats:
            raise ShaprlError(f"forest_repeats: {self.forest_repeats} is not between 1 and repeats ({self.repeats})")
        if self.budget is not None and self.budget < 1:
            raise ShaprlError(f"budget: {self.budget} training steps; a budget is at least 1")
        if self.permutations < 2 or self.null_permutations < 2:
            raise ShaprlError("permutations and null_permutations: at least 2 each (a null needs a spread)")
        if 1 / (self.permutations + 1) > self.alpha:
            needed = math.ceil(1 / self.alpha - 1 - 1e-9)
            raise ShaprlError(
                f"permutations: {self.permutations} cannot give a permutation p at or below alpha {self.alpha} "
                f"(the least is 1/{self.permutations + 1}); use at least {needed}"
            )


def _cli_fields(cls: type = AnalysisOptions) -> list[Any]:
    return [f for f in fields(cls) if "help" in f.metadata]


def _default(f: Any) -> Any:
    return f.default_factory() if f.default is MISSING else f.default


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one flag per command-line field of :class:`AnalysisOptions` and of its
    :class:`PracticeOptions`, with its default and help."""
    for owner, f in [
        *((AnalysisOptions, f) for f in _cli_fields()),
        *((PracticeOptions, f) for f in _cli_fields(PracticeOptions)),
    ]:
        default = _default(f)
        kwargs: dict[str, Any] = dict(f.metadata["argparse"])
        if "action" not in kwargs:
            kwargs.setdefault("type", type(default))
        shown = ",".join(default) if isinstance(default, tuple) else default
        parser.add_argument(
            f.metadata["flag"] or f"--{f.name.replace('_', '-')}",
            dest=_dest(owner, f.name),
            default=default,
            help=f"{f.metadata['help']}"
            + ("" if kwargs.get("action") == "store_false" or default is None else f" (default: {shown})"),
            **kwargs,
        )


def _dest(owner: type, name: str) -> str:
    return f"practice_{name}" if owner is PracticeOptions else name


def from_args(args: argparse.Namespace, **overrides: Any) -> AnalysisOptions:
    """The options a parsed command line asks for (fields :func:`add_arguments` added), plus ``overrides``."""
    values: dict[str, Any] = {f.name: getattr(args, f.name) for f in _cli_fields()}
    practice = {f.name: getattr(args, _dest(PracticeOptions, f.name)) for f in _cli_fields(PracticeOptions)}
    values["practice"] = replace(PracticeOptions(), **practice)
    return replace(AnalysisOptions(), **{**values, **overrides})


def fast(**overrides: Any) -> AnalysisOptions:
    """The same analysis with few folds, repeats, permutations, candidates and trees: seconds, not minutes."""
    quick: dict[str, Any] = {
        "folds": 3,
        "repeats": 2,
        "forest_repeats": 1,
        "permutations": 19,  # the fewest with which p_permutation can reach 0.05
        "null_permutations": 5,
        "n_boot": 50,
        "n_candidates": 300,
        "interaction_rows": 60,
        "surrogate": SurrogateParams(iterations=80, forest_trees=30, threads=1),
        "practice": fast_practice(),
    }
    return replace(AnalysisOptions(), **{**quick, **overrides})


def fast_practice() -> PracticeOptions:
    """The practitioner's stage in seconds, not minutes: the tests' and the demo's settings."""
    return PracticeOptions(candidates=150, grid_points=6, permutations=99, importance_repeats=1)
