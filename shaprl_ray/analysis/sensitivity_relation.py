"""S(theta) against the measured gap: does the physics sensitivity of a policy go with its transfer gap?

The dataset's rows carry S(theta) when their study enabled ``[sensitivity]``
(:mod:`shaprl_ray.training.policy_sensitivity` measures it). Theorem 1's Taylor step is a first-order
approximation, ``|gap| ~ S(theta) ||omega_S - omega_T||`` for a small physics change, not a bound,
and S is in return units: it grows with the source return J_source, and so does |gap|. So the
relation is tested per task x direction only (contexts differ tenfold in return scale), in three
forms, each with its p-value Holm-adjusted across the contexts:

- Spearman's rho of S and |gap| (the raw relation, confounded by J_source);
- the partial Spearman correlation of S and |gap| given J_source (ranks, then the residuals of a
  linear fit on J_source's ranks; t-test with n - 3 degrees of freedom);
- the elasticity ``S / |J_source|`` (return change per relative physics change, per unit return)
  against the relative gap ``|gap| / |J_source|``, which the approximation predicts to go together.
  The two share their denominator, which correlates ratios of unrelated quantities, so its p-value
  comes from permuting S within the context (Monte Carlo, :data:`PERMUTATIONS`, seeded): the null
  keeps the shared denominator.

Where the rows carry ``sensitivity_se``, the count of S values below twice their standard error
(indistinguishable from evaluation noise) is reported too. The SHAP analysis of S(theta) as a
target is the pipeline's own (:func:`shaprl_ray.analysis.pipeline.analyse_sensitivity`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from shaprl_ray.analysis.multiple_testing import holm_adjusted
from shaprl_ray.analysis.summary import ContextCorrelation, Correlation, SensitivitySection, SensitivitySettings
from shaprl_ray.analysis.targets import target_values

#: Monte Carlo permutations of the elasticity test's null.
PERMUTATIONS = 999


def partial_spearman(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[float, float]:
    """Spearman correlation of ``x`` and ``y`` given ``z``, and its two-sided p-value.

    Pearson's correlation of the residuals of rank(x) and rank(y) after a linear fit on rank(z);
    the p-value is the t-test with n - 3 degrees of freedom.
    """
    n = len(x)
    if n < 4:
        return np.nan, np.nan
    rx, ry, rz = (stats.rankdata(v) for v in (x, y, z))
    design = np.column_stack([np.ones(n), rz])
    ex = rx - design @ np.linalg.lstsq(design, rx, rcond=None)[0]
    ey = ry - design @ np.linalg.lstsq(design, ry, rcond=None)[0]
    if np.allclose(ex, 0) or np.allclose(ey, 0):
        return np.nan, np.nan
    r = float(np.clip(np.corrcoef(ex, ey)[0, 1], -1.0, 1.0))
    if abs(r) == 1.0:
        return r, 0.0
    t = r * np.sqrt((n - 3) / (1 - r * r))
    return r, float(2 * stats.t.sf(abs(t), n - 3))


def elasticity_relation(
    s: np.ndarray, gap: np.ndarray, j_source: np.ndarray, rng: np.random.Generator, permutations: int = PERMUTATIONS
) -> tuple[float, float]:
    """Spearman's rho of ``S / |J_source|`` and ``|gap| / |J_source|``, and its two-sided
    permutation p-value (S permuted across the rows, the denominators kept)."""
    if len(s) < 3 or np.unique(s).size < 2:
        return np.nan, np.nan
    scale = np.abs(j_source)
    ry = stats.rankdata(np.abs(gap) / scale)
    ry = (ry - ry.mean()) / np.linalg.norm(ry - ry.mean())

    def rho(values: np.ndarray) -> np.ndarray:
        rx = stats.rankdata(values / scale, axis=-1)
        rx = rx - rx.mean(axis=-1, keepdims=True)
        return (rx @ ry) / np.linalg.norm(rx, axis=-1)

    observed = float(rho(s[None, :])[0])
    null = rho(np.stack([rng.permutation(s) for _ in range(permutations)]))
    p = (1 + np.sum(np.abs(null) >= abs(observed) - 1e-12)) / (permutations + 1)
    return observed, float(p)


def sensitivity_relation(frame: pd.DataFrame, out: Path, seed: int = 0) -> SensitivitySection:
    """S(theta) against |gap| per task x direction (see the module docstring).

    Writes the per-row pairs to ``out/sensitivity.parquet``.

    :param seed: seed of the elasticity test's permutations.
    """
    rows = frame[["trial_id", "algorithm", "task", "direction", "sensitivity", "sensitivity_se", "j_source"]].copy()
    rows["gap"] = target_values(frame, "gap")
    rows["sensitivity"] = rows["sensitivity"].astype(float)
    rows["j_source"] = rows["j_source"].astype(float)
    rows = rows[np.isfinite(rows["sensitivity"]) & np.isfinite(rows["gap"])].reset_index(drop=True)
    rows.to_parquet(out / "sensitivity.parquet", index=False)

    def raw(group: pd.DataFrame) -> dict[str, float | int | None]:
        entry: dict[str, float | int | None] = {"n": len(group)}
        for name, y in (("gap", group["gap"]), ("abs_gap", group["gap"].abs())):
            if len(group) >= 3 and group["sensitivity"].nunique() > 1:
                rho, p = stats.spearmanr(group["sensitivity"], y)
            else:
                rho, p = np.nan, np.nan
            entry[f"spearman_{name}"], entry[f"p_{name}"] = float(rho), float(p)
        se = group["sensitivity_se"].astype(float)
        if se.notna().any():
            entry["n_below_2se"] = int((group["sensitivity"] < 2 * se).sum())
        return entry

    def adjusted(group: pd.DataFrame, rng: np.random.Generator) -> dict[str, float | int | None]:
        entry = raw(group)
        g = group[np.isfinite(group["j_source"]) & (group["j_source"] != 0)]
        s, gap, j = (g[c].to_numpy(dtype=float) for c in ("sensitivity", "gap", "j_source"))
        entry["partial_spearman_abs_gap"], entry["p_partial"] = partial_spearman(s, np.abs(gap), j)
        entry["elasticity_spearman"], entry["p_elasticity"] = elasticity_relation(s, gap, j, rng)
        return entry

    entries = [
        {"task": t, "direction": d, **adjusted(g, np.random.default_rng([seed, i]))}
        for i, ((t, d), g) in enumerate(rows.groupby(["task", "direction"]))
    ]
    for key in ("p_abs_gap", "p_partial", "p_elasticity"):
        for entry, p in zip(entries, holm_adjusted([e[key] for e in entries]), strict=True):
            entry[f"{key}_holm"] = p

    settings = None
    if frame["sensitivity_json"].notna().any():
        first = json.loads(frame["sensitivity_json"].dropna().iloc[0])
        settings = SensitivitySettings(delta=first["delta"], episodes=first["episodes"])
    return SensitivitySection(
        settings=settings,
        pooled=Correlation.model_validate(raw(rows)),
        by_context=[ContextCorrelation.model_validate(e) for e in entries],
        permutations=PERMUTATIONS,
        permutation_seed=seed,
    )
