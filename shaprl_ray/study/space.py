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
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from ray import tune
from ray.tune.search.sample import Domain

from shaprl_ray.errors import StudyError, check_name
from shaprl_ray.vocab import ALGORITHMS, HYPERPARAMETERS, TABLE1, Range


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


def validate_config(algorithm: str, config: Mapping[str, Any]) -> None:
    """Raise :class:`StudyError` unless ``config`` is a point of ``algorithm``'s Table 1 space.

    ``config`` must give every applicable hyperparameter inside its range (or list); the others
    may be absent or None.
    """
    ranges = restrict(algorithm, {})
    for name in HYPERPARAMETERS:
        value = config.get(name)
        if name not in ranges:
            if value is not None:
                raise StudyError(f"{name}: {algorithm} has no Table 1 hyperparameter {name!r}")
            continue
        if value is None:
            raise StudyError(f"{name}: {algorithm} needs a value")
        ranges[name].narrow(value, name)


def _as_list(values: Any, n: int) -> list[Any]:
    # Domain.sample returns a bare value when size == 1.
    return list(values) if n > 1 else [values]


def _scalar(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value
