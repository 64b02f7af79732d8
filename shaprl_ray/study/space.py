"""The paper's search space (Table 1), as Ray Tune domains.

Every algorithm has four hyperparameters: two shared (``learning_rate``, ``gamma``, both
log-uniform) and two of its own (uniform, or a choice from a list)::

    PPO   learning_rate, gamma, clip_range U(0.1, 0.3),   n_steps  in [128, 512, 1024, 2048]
    A2C   learning_rate, gamma, gae_lambda U(0.9, 0.99),  vf_coef  U(0.25, 1.0)
    DDPG  learning_rate, gamma, tau U(0.001, 0.01),       buffer_size in [1e4, 1e5, 1e6]
    SAC   learning_rate, gamma, tau U(0.001, 0.01),       ent_coef U(0.01, 0.2)

    learning_rate loguniform(1e-4, 1e-2), gamma loguniform(0.8, 0.999)

The ranges themselves are :data:`shaprl_ray.vocab.TABLE1`. A study may narrow a range
(``[space.PPO] n_steps = [128, 512]``) but never leave Table 1: :func:`restrict` and
:func:`validate_config` raise :class:`StudyError` naming the field. Sampling goes through Ray
Tune's own ``Domain.sample`` with an explicit RNG, so a plan is a pure function of the study's seed.

An algorithm beyond the paper's four (any class of Stable-Baselines3 or sb3-contrib, such as TD3 or
TQC) has no Table 1: a study declares its space (:func:`declared_space`), a distribution and
bounds for each hyperparameter, within what its constructor accepts (:data:`ACCEPTS`); the
hyperparameters it leaves out keep the class's defaults (:func:`~shaprl_ray.vocab.class_defaults`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from ray import tune
from ray.tune.search.sample import Domain

from shaprl_ray.common import to_python
from shaprl_ray.errors import StudyError, check_name
from shaprl_ray.vocab import (
    ALGORITHMS,
    HYPERPARAMETERS,
    INTEGER_HYPERPARAMETERS,
    TABLE1,
    Range,
    class_defaults,
)

#: What the SB3 constructors accept for each hyperparameter column: (lowest, highest, whether the
#: lowest itself is refused). A declared space's bounds must lie inside.
ACCEPTS: Mapping[str, tuple[float, float, bool]] = {
    "learning_rate": (0.0, math.inf, True),
    "gamma": (0.0, 1.0, True),
    "clip_range": (0.0, math.inf, True),
    "n_steps": (1, math.inf, False),
    "gae_lambda": (0.0, 1.0, False),
    "vf_coef": (0.0, math.inf, False),
    "tau": (0.0, 1.0, True),
    "buffer_size": (1, math.inf, False),
    "ent_coef": (0.0, math.inf, False),
}


def declared_space(algorithm: str, table: Mapping[str, Any], field: str = "space") -> dict[str, Range]:
    """The search space a study declares for an algorithm beyond Table 1: per hyperparameter,
    ``{ loguniform = [low, high] }``, ``{ uniform = [low, high] }`` or ``{ choice = [values] }``.

    Raises :class:`StudyError` naming the field for a hyperparameter the class's constructor does
    not take or the dataset has no column for, a malformed distribution, or a bound outside
    :data:`ACCEPTS`.
    """
    defaults = class_defaults(algorithm)
    if not table:
        raise StudyError(f"{field}.{algorithm}: declare at least one hyperparameter's distribution")
    ranges = {}
    for name, value in table.items():
        where = f"{field}.{algorithm}.{name}"
        if name not in defaults:
            takes = ", ".join(defaults)
            raise StudyError(f"{where}: not a hyperparameter of {algorithm} with a dataset column; it takes {takes}")
        declared = Range.declared(value, where, integer=name in INTEGER_HYPERPARAMETERS)
        low, high, open_low = ACCEPTS[name]
        numbers = declared.values or (declared.low, declared.high)
        bad = [v for v in numbers if not (low < v if open_low else low <= v) or v > high]
        if bad:
            side = "(" if open_low else "["
            value = to_python(bad[0])
            raise StudyError(f"{where}: {value!r} lies outside what {algorithm} accepts, {side}{low:g}, {high:g}]")
        ranges[name] = declared
    return ranges


def domain(value_range: Range) -> Domain:
    """The Ray Tune domain that samples ``value_range``."""
    if value_range.kind == "choice":
        return tune.choice(list(value_range.values))
    if value_range.log:
        return tune.loguniform(value_range.low, value_range.high)
    return tune.uniform(value_range.low, value_range.high)


def restrict(algorithm: str, narrowed: Mapping[str, Any], field: str = "space") -> dict[str, Range]:
    """Table 1 of ``algorithm`` with some ranges narrowed (see :meth:`Range.narrow`).

    :param narrowed: hyperparameter -> ``[low, high]``, a list of allowed values or one value
    :param field: prefix of error messages (the study file's table)
    """
    check_name("algorithm", algorithm, ALGORITHMS)
    ranges = dict(TABLE1[algorithm])
    for name, value in narrowed.items():
        where = f"{field}.{algorithm}.{name}"
        if name not in ranges:
            raise StudyError(f"{where}: {algorithm} has no Table 1 hyperparameter {name!r}; it has {', '.join(ranges)}")
        ranges[name] = ranges[name].narrow(value, where)
    return ranges


def sample(ranges: Mapping[str, Range], n: int, rng: np.random.Generator) -> list[dict[str, Any]]:
    """``n`` configurations drawn from ``ranges`` with ``rng``, one hyperparameter after the other.

    Each configuration is a dict of Python scalars (ints for the list-valued hyperparameters).
    """
    columns = {name: _as_list(domain(r).sample(size=n, random_state=rng), n) for name, r in ranges.items()}
    return [{name: _scalar(columns[name][i]) for name in ranges} for i in range(n)]


def sample_table1(algorithm: str, n: int, seed: int = 0) -> list[dict[str, Any]]:
    """``n`` configurations of ``algorithm`` from the full Table 1 space."""
    return sample(restrict(algorithm, {}), n, np.random.default_rng(seed))


def validate_config(algorithm: str, config: Mapping[str, Any], ranges: Mapping[str, Range] | None = None) -> None:
    """Raise :class:`StudyError` unless ``config`` is a point of ``algorithm``'s Table 1 space
    (or of ``ranges``, the space a study declared for an algorithm beyond Table 1).

    ``config`` must give every applicable hyperparameter inside its range (or list); the others
    may be absent or None.
    """
    declared = ranges is not None
    ranges = dict(ranges) if ranges is not None else restrict(algorithm, {})
    for name in HYPERPARAMETERS:
        value = config.get(name)
        if name not in ranges:
            if value is not None:
                raise StudyError(f"{name}: {algorithm} has no Table 1 hyperparameter {name!r}")
            continue
        if value is None:
            raise StudyError(f"{name}: {algorithm} needs a value")
        if not declared:
            ranges[name].narrow(value, name)
        elif not ranges[name].contains(value):
            raise StudyError(f"{name}: {value!r} leaves {algorithm}'s declared range {ranges[name].describe()}")


def _as_list(values: Any, n: int) -> list[Any]:
    # Domain.sample returns a bare value when size == 1.
    return list(values) if n > 1 else [values]


def _scalar(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value
