"""What the surrogate predicts: the generalization gap, the target return, or a transfer ratio.

``gap``: ``J_source - J_target`` (the paper's ΔJ), in return units; lower is better. A policy that
learned nothing has a gap near zero in both engines, so a low gap alone does not mean it transfers.

``j_target``: the mean return in the transfer engine; higher is better.

``transfer_ratio``: the share of its source performance a policy keeps in the target engine,
measured on normalised scores so that a policy that learned nothing scores 0, not 1::

    score_E  = (J_E - J_random[task]) / (J_ref[task, E] - J_random[task])
    ratio    = clip( max(score_T, 0) / max(score_S, FLOOR), 0, CAP )

with ``J_random`` the return of uniformly random actions (:data:`RANDOM_RETURNS`), ``J_ref`` the
:data:`REFERENCE_QUANTILE` quantile of every return measured in engine ``E`` for that task in the
dataset (as source or as target: the best this study's budget reaches there), ``FLOOR = 0.1``
(a policy must reach a tenth of the reference in its own engine before its ratio can be large)
and ``CAP = 2`` (a policy that barely learned but got lucky in the target cannot dominate the fit).
Higher is better; 1 means it kept all of its source performance.

``sensitivity``: S(theta) = ||grad_omega J||, the physics sensitivity of the policy at its source
physics (:mod:`shaprl_ray.training.policy_sensitivity`), recorded when the study enables it; lower is better
(Theorem 1's first-order step relates |gap| to S(theta) times the distance between the engines' physics).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pandas as pd

from shaprl_ray.errors import DatasetError, check_name
from shaprl_ray.tasks import SPECS
from shaprl_ray.vocab import DIRECTIONS

#: Task -> mean return of uniform random actions (each task's declared
#: :attr:`~shaprl_ray.tasks.spec.TaskSpec.random_return`; one value serves both engines).
RANDOM_RETURNS = {name: spec.random_return for name, spec in SPECS.items()}
REFERENCE_QUANTILE = 0.95
FLOOR = 0.1
CAP = 2.0


@dataclass(frozen=True)
class Target:
    """One quantity the surrogate can explain."""

    name: str
    """The ``--target`` name."""
    label: str
    """Axis label for figures, with the unit."""
    lower_is_better: bool
    """Whether the best configuration minimises it."""
    compute: Callable[[pd.DataFrame], pd.Series]
    """The target's value for every row of a results frame (NaN where unknown)."""


def _gap(frame: pd.DataFrame) -> pd.Series:
    # Prefer the recorded gap; rebuild it where only the two returns are present.
    gap = pd.to_numeric(frame["gap"], errors="coerce")
    return gap.fillna(frame["j_source"] - frame["j_target"])


def _j_target(frame: pd.DataFrame) -> pd.Series:
    return pd.to_numeric(frame["j_target"], errors="coerce")


def _sensitivity(frame: pd.DataFrame) -> pd.Series:
    if "sensitivity" not in frame or frame["sensitivity"].isna().all():
        raise DatasetError("no row has a physics sensitivity; run the study with [sensitivity] enabled = true")
    return pd.to_numeric(frame["sensitivity"], errors="coerce")


def _transfer_ratio(frame: pd.DataFrame) -> pd.Series:
    return transfer_ratio(frame)


TARGETS = {
    t.name: t
    for t in (
        Target("gap", "generalization gap J_source - J_target (return)", True, _gap),
        Target("j_target", "J_target, mean return in the transfer engine", False, _j_target),
        Target("transfer_ratio", "transfer ratio (normalised target / source score)", False, _transfer_ratio),
        Target(
            "sensitivity",
            "physics sensitivity S(theta) = ||dJ/domega|| (return per unit scale)",
            True,
            _sensitivity,
        ),
    )
}


def get_target(name: str) -> Target:
    """The :class:`Target` called ``name``; an :class:`~shaprl_ray.errors.UnknownNameError` otherwise."""
    return TARGETS[check_name("target", name, TARGETS)]


def _engines(direction: pd.Series) -> tuple[pd.Series, pd.Series]:
    source = direction.map({d: engines[0] for d, engines in DIRECTIONS.items()})
    target = direction.map({d: engines[1] for d, engines in DIRECTIONS.items()})
    return source, target


def reference_returns(frame: pd.DataFrame, quantile: float = REFERENCE_QUANTILE) -> dict[tuple[str, str], float]:
    """``J_ref`` per (task, engine): the ``quantile`` of all returns measured in that engine.

    :param frame: the results (columns task, direction, j_source, j_target).
    :param quantile: which quantile counts as "the best this study reaches", in (0, 1].
    """
    source, target = _engines(frame["direction"])
    measured = pd.concat(
        [
            pd.DataFrame({"task": frame["task"], "engine": source, "j": frame["j_source"]}),
            pd.DataFrame({"task": frame["task"], "engine": target, "j": frame["j_target"]}),
        ]
    ).dropna()
    return {key: float(g.quantile(quantile)) for key, g in measured.groupby(["task", "engine"])["j"]}


def normalised_score(j: pd.Series, task: pd.Series, engine: pd.Series, refs: dict[tuple[str, str], float]) -> pd.Series:
    """``(J - J_random) / (J_ref - J_random)``: 0 for random actions, 1 at the reference."""
    unknown = sorted(set(task) - set(RANDOM_RETURNS))
    if unknown:
        raise DatasetError(f"no random-policy return for task(s) {unknown}")
    low = task.map(RANDOM_RETURNS).astype(float)
    high = pd.Series([refs.get((t, e), np.nan) for t, e in zip(task, engine, strict=False)], index=j.index)
    # A reference at or below random means nobody learned the task there: no scale to speak of.
    span = (high - low).where(high - low > 0)
    return (j - low) / span


def transfer_ratio(frame: pd.DataFrame, refs: dict[tuple[str, str], float] | None = None) -> pd.Series:
    """The transfer ratio of every row (see the module docstring); NaN where a return is missing.

    :param frame: the results.
    :param refs: ``J_ref`` per (task, engine); default :func:`reference_returns` of ``frame``.
    """
    refs = reference_returns(frame) if refs is None else refs
    source, target = _engines(frame["direction"])
    s = normalised_score(frame["j_source"], frame["task"], source, refs)
    t = normalised_score(frame["j_target"], frame["task"], target, refs)
    ratio = t.clip(lower=0) / s.clip(lower=FLOOR)
    return ratio.clip(0, CAP)


def target_values(frame: pd.DataFrame, name: str) -> pd.Series:
    """The values of target ``name`` for every row of ``frame``, as floats (NaN where unknown)."""
    return get_target(name).compute(frame).astype(float)
