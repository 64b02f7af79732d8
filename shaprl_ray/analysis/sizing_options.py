"""The options of sizing a study (:mod:`~shaprl_ray.analysis.sizing`) and ``shaprl size``'s flags.

Importing this module costs no CatBoost, SHAP or scikit-learn: the command line is built from it.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field, replace

from shaprl_ray.analysis.options import AnalysisOptions
from shaprl_ray.analysis.targets import TARGETS
from shaprl_ray.errors import ShaprlError
from shaprl_ray.vocab import SCOPE_TYPES


@dataclass(frozen=True)
class Targets:
    """What a study must reach, and where."""

    tau: float = 0.8
    """Kendall's tau of the hyperparameter ranking against the truth, at least."""
    top1: float = 0.8
    """Probability that the top hyperparameter is the true top one, at least."""
    informative: float | None = None
    """Probability that the scope is informative, at least (None: no target)."""
    scopes: tuple[str, ...] = ("algorithm",)
    """Scope types (``pooled``, ``algorithm``, ``task_direction``) or scope names (``PPO``, ``Hopper/mj2pb``)."""

    def __post_init__(self) -> None:
        for name in ("tau", "top1", "informative"):
            value = getattr(self, name)
            if value is not None and not -1 <= value <= 1:
                raise ShaprlError(f"target {name}: {value} is outside [-1, 1]")
        if not self.scopes:
            raise ShaprlError("targets: name at least one scope or scope type")


@dataclass(frozen=True)
class SizingOptions:
    """Knobs of one sizing (the analysis's own for every fit and test)."""

    analysis: AnalysisOptions = field(default_factory=AnalysisOptions)
    """Target, seed, scopes, folds, repeats, permutations, alpha and surrogate settings."""
    targets: Targets = field(default_factory=Targets)
    replicates: int = 8
    """Subsamples per size for the rankings."""
    informative_replicates: int = 1
    """Of those, how many get the informative test, at every other size of configurations and at the
    fewest and most seeds (each test is 120 fits at the analysis's defaults: the dearest part)."""
    null_permutations: int = 10
    """Null refits per hyperparameter of every scope on the full dataset (the floor's mean)."""
    configs: tuple[int, ...] = ()
    """Configurations per cell to subsample (default: N, N/sqrt 2, N/2, ... down to 5)."""
    seeds: tuple[int, ...] = ()
    """Seeds per configuration to subsample (default: 1 to S)."""
    extrapolate: float = 4.0
    """The curves go up to this many times the dataset's configurations per cell."""
    max_seeds: int | None = None
    """The curves go up to this many seeds per configuration (default: twice the dataset's)."""
    draws: int = 200
    """Bootstrap draws of the importance model (its intervals)."""
    studies: int = 300
    """Simulated studies per size and draw (the model's Monte Carlo)."""

    def __post_init__(self) -> None:
        if self.null_permutations < 2:
            raise ShaprlError(f"null permutations: {self.null_permutations}; at least 2 (a floor needs a spread)")
        if self.replicates < 2 or not 0 <= self.informative_replicates <= self.replicates:
            raise ShaprlError("replicates: at least 2, and informative replicates between 0 and replicates")
        if self.extrapolate < 1:
            raise ShaprlError(f"extrapolate: {self.extrapolate} is below 1 (the dataset's own size)")
        if self.max_seeds is not None and self.max_seeds < 1:
            raise ShaprlError(f"max seeds: {self.max_seeds} is below 1")
        if self.draws < 20 or self.studies < 50:
            raise ShaprlError("draws: at least 20; studies: at least 50")


def _names(text: str) -> tuple[str, ...]:
    names = tuple(name.strip() for name in text.split(",") if name.strip())
    if not names:
        raise argparse.ArgumentTypeError("expected comma-separated names")
    return names


def _scope_types(text: str) -> tuple[str, ...]:
    names = _names(text)
    unknown = [n for n in names if n not in SCOPE_TYPES]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown scope type(s) {', '.join(unknown)}; valid: {', '.join(SCOPE_TYPES)}")
    return names


def _counts(text: str) -> tuple[int, ...]:
    try:
        return tuple(sorted({int(v) for v in _names(text)}))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers, got {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``shaprl size``'s flags, with :class:`SizingOptions`' defaults."""
    d, t = SizingOptions(), Targets()
    parser.add_argument(
        "--target", choices=list(TARGETS), default=d.analysis.target, help="what the surrogate predicts"
    )
    parser.add_argument(
        "--budget",
        type=int,
        default=None,
        metavar="STEPS",
        help="size from the rows at this many training steps (default: each trial's final row)",
    )
    parser.add_argument("--tau", type=float, default=t.tau, help="Kendall tau to reach (default: %(default)s)")
    parser.add_argument("--top1", type=float, default=t.top1, help="top-1 agreement to reach (default: %(default)s)")
    parser.add_argument(
        "--informative", type=float, default=None, metavar="P", help="also reach this probability of informative"
    )
    parser.add_argument(
        "--target-scopes",
        type=_names,
        default=t.scopes,
        metavar="SCOPES",
        help="scope types or scopes (PPO, Hopper/mj2pb) that must reach the targets (default: algorithm)",
    )
    parser.add_argument(
        "--scopes",
        type=_scope_types,
        default=d.analysis.scopes,
        help=f"scope types to estimate, from {','.join(SCOPE_TYPES)} (default: all)",
    )
    parser.add_argument(
        "--replicates", type=int, default=d.replicates, help="subsamples per size (default: %(default)s)"
    )
    parser.add_argument(
        "--informative-replicates",
        type=int,
        default=d.informative_replicates,
        metavar="N",
        help="of those, tested for informative at every other size (default: %(default)s; 0: none)",
    )
    parser.add_argument(
        "--configs", type=_counts, default=(), help="configurations per cell to subsample (default: N down to 5)"
    )
    parser.add_argument(
        "--seeds", type=_counts, default=(), help="seeds per configuration to subsample (default: 1 to S)"
    )
    parser.add_argument(
        "--extrapolate",
        type=float,
        default=d.extrapolate,
        metavar="X",
        help="curves up to X times the dataset's configurations (default: %(default)s)",
    )
    parser.add_argument(
        "--max-seeds", type=int, default=None, help="curves up to this many seeds (default: twice the dataset's)"
    )
    parser.add_argument(
        "--draws", type=int, default=d.draws, help="bootstrap draws of the intervals (default: %(default)s)"
    )
    parser.add_argument(
        "--null-permutations",
        type=int,
        default=d.null_permutations,
        metavar="N",
        help="null refits per hyperparameter that measure its floor (default: %(default)s)",
    )
    parser.add_argument("--seed", type=int, default=d.analysis.seed, help="seed of the subsamples and every fit")
    parser.add_argument("--threads", type=int, default=d.analysis.surrogate.threads, help="worker processes")
    parser.add_argument("--out", default="size.json", help="JSON file to write (default: %(default)s)")


def from_args(args: argparse.Namespace) -> SizingOptions:
    """The options a parsed ``shaprl size`` command line asks for."""
    base = SizingOptions().analysis
    analysis = replace(
        base,
        target=args.target,
        budget=args.budget,
        seed=args.seed,
        scopes=args.scopes,
        surrogate=replace(base.surrogate, threads=args.threads),
    )
    return SizingOptions(
        analysis=analysis,
        targets=Targets(tau=args.tau, top1=args.top1, informative=args.informative, scopes=args.target_scopes),
        replicates=args.replicates,
        informative_replicates=args.informative_replicates,
        configs=args.configs,
        seeds=args.seeds,
        extrapolate=args.extrapolate,
        max_seeds=args.max_seeds,
        draws=args.draws,
        null_permutations=args.null_permutations,
    )
