"""analysis/reproduction_slice.py: the published configurations picked for the reproduction run."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from shaprl_ray.store.importers import published_data

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("reproduction_slice", REPO / "analysis" / "reproduction_slice.py")
assert _spec is not None and _spec.loader is not None
slice_mod = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(slice_mod)
DATA = published_data(REPO)


def test_quantile_positions_are_the_bins_middles() -> None:
    assert slice_mod.quantile_positions(100, 3) == [16, 50, 83]
    assert slice_mod.quantile_positions(6, 3) == [1, 3, 5]
    assert slice_mod.quantile_positions(2, 3) == [0, 1, 1]


def _published(gaps: list[float]) -> pd.DataFrame:
    """A published-style table: one PPO configuration per gap, 3 seeds each (J_target = 100)."""
    rows = []
    for c, gap in enumerate(gaps):
        for rep in range(3):
            rows.append(
                {
                    "algorithm": 0,
                    "learning_rate": 1e-3 * (c + 1),
                    "gamma": 0.9,
                    "clip_range": 0.2,
                    "n_steps": 128.0,
                    "train_reward": 100.0 + gap + rep - 1,
                    "train_reward_std": 1.0,
                    "test_reward": 100.0,
                    "test_reward_std": 2.0,
                    "seed_repetition": rep,
                    "seed_value": 10 * c + rep,
                    "generalization_gap": gap + rep - 1,
                }
            )
    return pd.DataFrame(rows)


def test_select_spreads_over_distinct_gaps_and_keeps_the_seeds() -> None:
    table = _published([0.0, 0.0, 0.0, 0.0, -50.0, 10.0, 300.0])
    picked = slice_mod.select(table, "PPO", 3)
    # distinct mean gaps -50, 0, 10, 300: positions 0, 2, 3 -> -50, 10, 300; the four zeros count once
    assert [p["published_mean_gap"] for p in picked] == [-50.0, 10.0, 300.0]
    first = picked[0]
    assert first["hyperparameters"] == {
        "learning_rate": pytest.approx(5e-3),
        "gamma": 0.9,
        "clip_range": 0.2,
        "n_steps": 128,
    }
    assert isinstance(first["hyperparameters"]["n_steps"], int)
    assert [s["seed"] for s in first["published"]] == [40, 41, 42]
    assert [s["gap"] for s in first["published"]] == [-51.0, -50.0, -49.0]
    assert first["gap_rank"] == "1 of 7 by mean gap"
    with pytest.raises(ValueError, match="3 seeds"):
        slice_mod.select(table.iloc[1:], "PPO", 3)


def test_without_data_it_writes_nothing(tmp_path: Path, capsys) -> None:
    out = tmp_path / "slice.json"
    assert slice_mod.main(["--data", str(tmp_path / "absent"), "--out", str(out)]) == 2
    assert "no published data" in capsys.readouterr().out and not out.exists()


@pytest.mark.skipif(not (DATA / "exp3").is_dir(), reason="the published SHAP-RLROBO data (../shared) is not present")
def test_slice_of_the_published_data_is_the_committed_one(tmp_path: Path) -> None:
    out = tmp_path / "slice.json"
    assert slice_mod.main(["--data", str(DATA), "--out", str(out)]) == 0
    fresh = json.loads(out.read_text())
    assert fresh == json.loads((REPO / "analysis" / "results" / "reproduction_slice.json").read_text())
    configs = fresh["configurations"]
    cells = {(c["algorithm"], c["task"], c["direction"]) for c in configs}
    assert len(configs) == 24 and len(cells) == 8
    for c in configs:
        table = pd.read_csv(DATA / "exp3" / f"combined_{c['source_env']}.csv")
        names = list(c["hyperparameters"])
        mine = table[np.all([np.isclose(table[n], c["hyperparameters"][n], rtol=0, atol=0) for n in names], axis=0)]
        assert sorted(mine["seed_value"]) == sorted(s["seed"] for s in c["published"])
        for s in c["published"]:
            assert s["gap"] == pytest.approx(s["j_source"] - s["j_target"], abs=1e-6)
        assert c["published_mean_gap"] == pytest.approx(float(mine["generalization_gap"].mean()))
    for cell in cells:
        gaps = [c["published_mean_gap"] for c in configs if (c["algorithm"], c["task"], c["direction"]) == cell]
        assert gaps == sorted(gaps) and len(set(gaps)) == 3
