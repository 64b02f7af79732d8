"""S(theta) against the measured gap: does the physics sensitivity of a policy go with its transfer gap?

The dataset's rows carry S(theta) when their study enabled ``[sensitivity]``
(:mod:`shaprl_ray.training.sensitivity` measures it); this module relates it to the gap, per task x
direction. The SHAP analysis of S(theta) as a target is the pipeline's own
(:func:`shaprl_ray.analysis.pipeline.analyse_sensitivity`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from shaprl_ray.analysis.summary import ContextCorrelation, Correlation, SensitivitySection, SensitivitySettings
from shaprl_ray.analysis.targets import target_values


def sensitivity_relation(frame: pd.DataFrame, out: Path) -> SensitivitySection:
    """Spearman rank correlation of S(theta) with the measured gap and |gap|, per task x direction.

    Writes the per-row pairs to ``out/sensitivity.parquet``.
    """
    from scipy import stats

    rows = frame[["trial_id", "algorithm", "task", "direction", "sensitivity"]].copy()
    rows["gap"] = target_values(frame, "gap")
    rows = rows[np.isfinite(rows["sensitivity"].astype(float)) & np.isfinite(rows["gap"])].reset_index(drop=True)
    rows.to_parquet(out / "sensitivity.parquet", index=False)

    def correlate(group: pd.DataFrame) -> dict[str, float | int]:
        entry: dict[str, float | int] = {"n": len(group)}
        for name, y in (("gap", group["gap"]), ("abs_gap", group["gap"].abs())):
            if len(group) >= 3 and group["sensitivity"].nunique() > 1:
                rho, p = stats.spearmanr(group["sensitivity"], y)
            else:
                rho, p = np.nan, np.nan
            entry[f"spearman_{name}"], entry[f"p_{name}"] = float(rho), float(p)
        return entry

    settings = None
    if frame["sensitivity_json"].notna().any():
        first = json.loads(frame["sensitivity_json"].dropna().iloc[0])
        settings = SensitivitySettings(delta=first["delta"], episodes=first["episodes"])
    return SensitivitySection(
        settings=settings,
        pooled=Correlation.model_validate(correlate(rows)),
        by_context=[
            ContextCorrelation.model_validate({"task": t, "direction": d, **correlate(g)})
            for (t, d), g in rows.groupby(["task", "direction"])
        ],
    )
