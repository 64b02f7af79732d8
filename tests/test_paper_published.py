"""The paper's claims judged with their uncertainty (``analysis/paper_published.py``)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("paper_published", REPO / "analysis" / "paper_published.py")
assert _spec is not None and _spec.loader is not None
paper = importlib.util.module_from_spec(_spec)
sys.modules["paper_published"] = paper  # its dataclasses look their module up
_spec.loader.exec_module(paper)


def _shap(out: Path, slope: float, configs: int = 40, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    x = np.repeat(rng.uniform(0.8, 0.999, configs), 3)
    frame = pd.DataFrame(
        {
            "config_id": np.repeat([f"c{i}" for i in range(configs)], 3),
            "x:gamma": x,
            "shap:gamma": slope * (x - x.mean()) + rng.normal(0, 1, len(x)),
        }
    )
    (out / "shap").mkdir(parents=True, exist_ok=True)
    frame.to_parquet(out / "shap" / "PPO.parquet")


def test_a_clear_direction_holds_with_an_interval_and_a_bootstrap_p(tmp_path: Path) -> None:
    _shap(tmp_path, slope=200.0)
    d = paper._direction(tmp_path, "PPO", "gamma")
    assert d.rho > 0.8 and 0 < d.low <= d.rho <= d.high
    # no resample of the configurations turns the sign: the p the draws resolve, no smaller
    assert d.p(+1) == 1 / (paper.CLAIM_DRAWS + 1) and d.p(-1) > 0.99


def test_a_direction_lost_in_noise_names_what_it_could_have_detected(tmp_path: Path) -> None:
    _shap(tmp_path, slope=0.0)
    d = paper._direction(tmp_path, "PPO", "gamma")
    assert d.low < 0 < d.high and 0.05 < d.p(+1) < 0.95
    # 40 configurations: a rank correlation of about 2.8 / sqrt(40) could have been told from 0
    assert 0.2 < d.detectable() < 0.8
