"""Which rows one analysis may pool: rows made in different testbeds, at different budgets, in
different twin versions or by different backends' learners measure different things, and pooling
them silently would explain the difference between the setups as if it were the hyperparameters'.

:func:`pool` labels every row with the keys of :data:`~shaprl_ray.vocab.POOL_KEYS`:

- ``testbed``: ``twin`` or ``pybullet-gym`` (the row's own column);
- ``train_budget``: ``"<train_steps> steps x <eval_episodes> episodes"`` (the trial's; a checkpoint's
  ``budget`` column is another thing: an analysis reads one budget's rows);
- ``twin_version``: a twin row's physics version from its ``twin_version`` column where the
  dataset has one, ``"unknown"`` where it is null or absent (never taken for a known version),
  ``"n/a"`` for rows of the other testbed, whose PyBullet side is no twin;
- ``backend``: ``sb3`` or ``sbx`` (the row's own column; ``sb3`` where a dataset has none, as
  :func:`~shaprl_ray.store.schema.migrate` reads every row from before it).

A key on which the rows differ raises :class:`~shaprl_ray.errors.DatasetError` naming the groups,
unless the analysis was asked to pool it (``shaprl analyze --pool testbed``); then it is a
categorical feature of every surrogate whose rows differ in it
(:data:`~shaprl_ray.analysis.surrogate.CATEGORICAL`), and SHAP says how much it moves the target.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import pandas as pd

from shaprl_ray.errors import DatasetError
from shaprl_ray.vocab import POOL_KEYS

UNKNOWN = "unknown"
NOT_A_TWIN = "n/a"


def labels(frame: pd.DataFrame) -> pd.DataFrame:
    """The :data:`~shaprl_ray.vocab.POOL_KEYS` of every row of ``frame``, as strings."""

    def count(v: Any) -> str:
        return "?" if pd.isna(v) else f"{int(v):,}"

    train_budget = [
        f"{count(s)} steps x {count(e)} episodes"
        for s, e in zip(frame["train_steps"], frame["eval_episodes"], strict=True)
    ]
    twin = frame["testbed"] == "twin"
    if "twin_version" in frame:
        version = pd.Series([UNKNOWN if pd.isna(v) else str(v) for v in frame["twin_version"]], index=frame.index)
    else:
        version = pd.Series(UNKNOWN, index=frame.index)
    backend = frame["backend"].fillna("sb3").astype(str) if "backend" in frame else pd.Series("sb3", index=frame.index)
    return pd.DataFrame(
        {
            "testbed": frame["testbed"].astype(str),
            "train_budget": pd.Series(train_budget, index=frame.index, dtype=object),
            "twin_version": version.where(twin, NOT_A_TWIN),
            "backend": backend,
        },
        index=frame.index,
    )


def pool(frame: pd.DataFrame, allowed: Iterable[str] = ()) -> pd.DataFrame:
    """``frame`` with its rows' :func:`labels` as columns, if its rows may be analysed together.

    :param allowed: the keys the rows may differ in (``AnalysisOptions.pool``)
    """
    allowed = set(allowed)
    unknown = allowed - set(POOL_KEYS)
    if unknown:
        raise DatasetError(f"cannot pool {sorted(unknown)}; poolable: {', '.join(POOL_KEYS)}")
    keys = labels(frame)
    for key in POOL_KEYS:
        # Twin versions are compared among twin rows: the other testbed's "n/a" is no version.
        values = keys.loc[keys["testbed"] == "twin", key] if key == "twin_version" else keys[key]
        counts = values.value_counts().sort_index()
        if len(counts) > 1 and key not in allowed:
            groups = ", ".join(f"{value} ({n} rows)" for value, n in counts.items())
            raise DatasetError(
                f"the rows come from different {key}s: {groups}; analyse them apart, or pass "
                f"--pool {key} to pool them with {key} as a feature"
            )
    return frame.assign(**{key: keys[key] for key in POOL_KEYS})
