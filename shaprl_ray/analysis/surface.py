"""The surrogate as a function of one algorithm's configuration, in each task x direction context.

The practitioner's questions (:mod:`~shaprl_ray.analysis.tunability`,
:mod:`~shaprl_ray.analysis.fanova`, :mod:`~shaprl_ray.analysis.target_comparison`) are all
questions about a function ``f(theta, context)`` over a search space. They see a fitted surrogate
only through :data:`Predict`: a function from rows in the dataset's columns (the algorithm's
hyperparameters, ``algorithm``, ``task``, ``direction``) to one prediction per row. The pipeline
wraps a CatBoost model and its design matrix into one; a test passes a formula.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd

from shaprl_ray.vocab import CONTEXT, Range

#: Rows in the dataset's columns -> one prediction per row, in target units.
Predict = Callable[[pd.DataFrame], np.ndarray]
#: The name of the mean over every context of the data, beside the ``task/direction`` names.
ALL_CONTEXTS = "all"


def context_names(contexts: pd.DataFrame) -> list[str]:
    """``task/direction`` per row of a (task, direction) frame."""
    return [f"{t}/{d}" for t, d in contexts[list(CONTEXT)].itertuples(index=False)]


def expand(configs: pd.DataFrame, algorithm: str, contexts: pd.DataFrame) -> pd.DataFrame:
    """Every configuration in every context, context fastest (row ``i * len(contexts) + k``)."""
    rep = configs.iloc[np.repeat(np.arange(len(configs)), len(contexts))].reset_index(drop=True)
    tiled = contexts[list(CONTEXT)].iloc[np.tile(np.arange(len(contexts)), len(configs))].reset_index(drop=True)
    return pd.concat([rep, tiled], axis=1).assign(algorithm=algorithm)


def by_context(predict: Predict, configs: pd.DataFrame, algorithm: str, contexts: pd.DataFrame) -> np.ndarray:
    """(configurations, contexts) predictions of ``predict`` for ``configs`` of ``algorithm``."""
    if configs.empty:
        return np.zeros((0, len(contexts)))
    pred = np.asarray(predict(expand(configs.reset_index(drop=True), algorithm, contexts)), dtype=float)
    return pred.reshape(len(configs), len(contexts))


def quantile_grid(r: Range, points: int) -> np.ndarray:
    """``points`` values splitting ``r``'s sampling distribution into equal-probability cells, one at
    each cell's probability midpoint (log-uniform: geometric); a choice's listed values.

    An equally weighted mean over the grid is the midpoint rule for an expectation under the
    distribution Table 1 samples from.
    """
    if r.kind == "choice":
        return np.asarray(r.values, dtype=float)
    u = (np.arange(points) + 0.5) / points
    if r.log:
        return np.exp(np.log(r.low) + u * (np.log(r.high) - np.log(r.low)))
    return r.low + u * (r.high - r.low)


def orientation(lower_is_better: bool) -> float:
    """+1 where lower is better, -1 otherwise: ``orientation * (f(a) - f(b))`` is how much better b is than a."""
    return 1.0 if lower_is_better else -1.0
