"""The sign-flip permutation test of paired differences: under no difference each pair's (or each
configuration's) difference is as likely negative as positive.

:func:`sign_flip_test` enumerates every sign pattern up to :data:`EXACT_LIMIT` differences (the
exact p) and draws ``permutations`` seeded patterns beyond, where the p counts the observed one
(``(1 + exceed) / (permutations + 1)``), so it never falls below what its draws resolve.
``shaprl validate`` reads it one-sided (is the selection better?), the testbeds' comparison
(:mod:`~shaprl_ray.analysis.testbeds`) two-sided.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

#: Random sign patterns beyond :data:`EXACT_LIMIT` differences.
PERMUTATIONS = 9999
#: Up to this many differences every one of the 2^n sign patterns is enumerated (2^16 = 65,536).
EXACT_LIMIT = 16


def sign_flip_test(
    differences: npt.ArrayLike, seed: int = 0, permutations: int = PERMUTATIONS, two_sided: bool = False
) -> tuple[float, float, str, int]:
    """Is the mean of paired ``differences`` above zero (``two_sided``: away from zero)?

    :return: (mean difference, p-value, ``exact`` or ``monte carlo``, sign patterns used)
    """
    d = np.asarray(differences, dtype=float)
    if d.size == 0:
        return math.nan, math.nan, "exact", 0
    observed = float(d.mean())
    tolerance = 1e-12 * max(1.0, abs(observed))
    extreme = abs(observed) if two_sided else observed

    def exceed(null: np.ndarray) -> np.ndarray:
        return (np.abs(null) if two_sided else null) >= extreme - tolerance

    if d.size <= EXACT_LIMIT:
        patterns = ((np.arange(2**d.size)[:, None] >> np.arange(d.size)) & 1) * 2 - 1
        return observed, float(np.mean(exceed(patterns @ d / d.size))), "exact", 2**d.size
    signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=(permutations, d.size))
    p = float((1 + np.sum(exceed(signs @ d / d.size))) / (permutations + 1))
    return observed, p, "monte carlo", permutations
