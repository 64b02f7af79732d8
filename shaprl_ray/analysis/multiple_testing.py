"""Holm's step-down procedure: a family of tests read together at a family-wise error rate.

:func:`holm_adjusted` gives every p-value of the family its Holm-adjusted value, and
:func:`holm_rejections` says which hypotheses the procedure rejects at a level ``alpha``: those
whose adjusted p-value is at most ``alpha``, so a reported adjusted p-value and its verdict never
disagree.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def holm_adjusted(p_values: Sequence[float | None] | np.ndarray) -> list[float | None]:
    """Holm's adjustment of ``p_values``: the k-th smallest of the m finite ones becomes
    ``max over j <= k of min(1, (m - j) p_(j))`` (j and k from 0). None and NaN stay None and do
    not count in the family; ties keep their order."""
    finite = [(float(p), i) for i, p in enumerate(p_values) if p is not None and np.isfinite(p)]
    out: list[float | None] = [None] * len(p_values)
    running, m = 0.0, len(finite)
    for k, (p, i) in enumerate(sorted(finite)):
        running = max(running, min(1.0, (m - k) * p))
        out[i] = running
    return out


def holm_rejections(p_values: Sequence[float | None] | np.ndarray, alpha: float) -> np.ndarray:
    """Which hypotheses Holm's procedure rejects at family-wise level ``alpha`` (a boolean per
    p-value): an adjusted p-value (:func:`holm_adjusted`) of at most ``alpha``; never one without
    a finite p-value."""
    return np.array([p is not None and p <= alpha for p in holm_adjusted(p_values)], dtype=bool)
