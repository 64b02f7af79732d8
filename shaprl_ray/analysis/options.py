"""The analysis options, declared once: ``shaprl analyze``, ``jobs/analyze.py`` and the demo derive
their arguments and defaults from :class:`AnalysisOptions` (:func:`add_arguments`, :func:`from_args`).

Importing this module costs no CatBoost, SHAP or scikit-learn: the command line is built from it.
"""

from __future__ import annotations

import argparse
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
    # and make interaction values ~5x cheaper (their cost grows steeply with depth).
    iterations: int = 200
    """Boosting rounds."""
    learning_rate: float = 0.1
    """Shrinkage per round."""
    depth: int = 5
    """Depth of the symmetric trees."""
    seed: int = 0
    """Random seed (CatBoost and the folds); the analysis sets it to its own ``seed``."""
    threads: int = 2
    """CPU threads per fit; fixed so results do not depend on the machine."""
    forest_trees: int = 100
    """Trees of the random-forest baseline."""


@dataclass(frozen=True)
class AnalysisOptions:
    """Knobs of one analysis (the fields with a ``flag`` are ``shaprl analyze`` options)."""

    target: str = field(default="gap", metadata=_flag("what the surrogate predicts", choices=list(TARGETS)))
    """``gap``, ``j_target``, ``transfer_ratio`` or ``sensitivity`` (:mod:`shaprl_ray.analysis.targets`)."""
    seed: int = field(default=0, metadata=_flag("seed of every random choice of the analysis"))
    """Seed of every random choice (CatBoost, folds, bootstrap, subsample, random search)."""
    folds: int = field(default=5, metadata=_flag("cross-validation folds, grouped by configuration"))
    """Cross-validation folds K."""
    n_boot: int = field(
        default=200, metadata=_flag("bootstrap replicates over configurations", flag="--bootstrap", metavar="N")
    )
    """Bootstrap replicates over configurations."""
    scopes: tuple[str, ...] = field(
        default=SCOPE_TYPES,
        metadata=_flag(f"comma-separated scope types to fit, from {','.join(SCOPE_TYPES)}", type=_scope_types),
    )
    """Which scope types get a surrogate (a subset of :data:`~shaprl_ray.vocab.SCOPE_TYPES`)."""
    pool: tuple[str, ...] = field(
        default=(),
        metadata=_flag(
            f"comma-separated keys the rows may differ in, each then a feature, from {','.join(POOL_KEYS)}",
            type=_pool_keys,
        ),
    )
    """What the rows may differ in (:data:`~shaprl_ray.vocab.POOL_KEYS`): testbed, budget, twin version;
    each is then a categorical feature (:mod:`shaprl_ray.analysis.pooling`). Default: none."""
    interaction_rows: int | None = 1000
    """Rows per algorithm whose interaction values are computed (a seeded subsample; None: all)."""
    n_candidates: int = 4000
    """Random-search candidates per algorithm when selecting."""
    surrogate: SurrogateParams = field(default_factory=SurrogateParams)
    """CatBoost settings."""
    report: bool = True
    """Render the HTML report and figures."""

    def __post_init__(self) -> None:
        check_name("target", self.target, TARGETS)
        if not self.scopes:
            raise ShaprlError(f"scopes: name at least one scope type of {', '.join(SCOPE_TYPES)}")
        for scope_type in self.scopes:
            check_name("scope type", scope_type, SCOPE_TYPES)


def _cli_fields() -> list[Any]:
    return [f for f in fields(AnalysisOptions) if "help" in f.metadata]


def _default(f: Any) -> Any:
    return f.default_factory() if f.default is MISSING else f.default


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add one flag per command-line field of :class:`AnalysisOptions`, with its default and help."""
    for f in _cli_fields():
        default = _default(f)
        kwargs: dict[str, Any] = {"type": type(default), **f.metadata["argparse"]}
        shown = ",".join(default) if isinstance(default, tuple) else default
        parser.add_argument(
            f.metadata["flag"] or f"--{f.name.replace('_', '-')}",
            dest=f.name,
            default=default,
            help=f"{f.metadata['help']} (default: {shown})",
            **kwargs,
        )


def from_args(args: argparse.Namespace, **overrides: Any) -> AnalysisOptions:
    """The options a parsed command line asks for (fields :func:`add_arguments` added), plus ``overrides``."""
    values: dict[str, Any] = {f.name: getattr(args, f.name) for f in _cli_fields()}
    return replace(AnalysisOptions(), **values, **overrides)


def fast(**overrides: Any) -> AnalysisOptions:
    """The same analysis with few folds, bootstrap replicates, candidates and trees: seconds, not minutes."""
    quick: dict[str, Any] = {
        "folds": 3,
        "n_boot": 30,
        "n_candidates": 300,
        "interaction_rows": 60,
        "surrogate": SurrogateParams(iterations=80, forest_trees=30),
    }
    return replace(AnalysisOptions(), **{**quick, **overrides})
