"""The shap-rlrobo importer: published per-seed CSVs -> our Parquet schema."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from shaprl_ray.cli import main
from shaprl_ray.errors import DatasetError
from shaprl_ray.store import importers
from shaprl_ray.store.importers import (
    SHAP_RLROBO_ALGORITHMS,
    SHAP_RLROBO_COLUMNS,
    config_id,
    import_shap_rlrobo,
    published_data,
)
from shaprl_ray.store.results import read_results
from shaprl_ray.vocab import ALGORITHMS, HYPERPARAMETERS

SHARED = published_data(Path(__file__).resolve().parents[1])
# The published data's 3,200 configuration ids, sorted and joined by newlines: what every import
# of it has given since the ids were made, and must give for good.
PUBLISHED_IDS_SHA256 = "376e0d72af99dd6f2676a35ecf9c6522ed4686130f3482139ac3a04af931fbe6"
PPO_HOPPER = {"learning_rate": 0.001, "gamma": 0.9, "clip_range": 0.2, "n_steps": 512}
SAC_PENDULUM = {"learning_rate": 0.0003, "gamma": 0.99, "tau": 0.005, "buffer_size": 100000, "ent_coef": 0.1}


@pytest.fixture
def a_new_hyperparameter(monkeypatch: pytest.MonkeyPatch) -> str:
    """The vocabulary as it would be with one more hyperparameter (SB3's max_grad_norm) appended."""
    grown = (*HYPERPARAMETERS, "max_grad_norm")
    monkeypatch.setattr("shaprl_ray.vocab.HYPERPARAMETERS", grown)
    monkeypatch.setattr(importers, "HYPERPARAMETERS", grown)
    return "max_grad_norm"


def _published_rows(algorithm: int, configs: int = 2, seeds: int = 3) -> list[dict]:
    hp = {
        0: {"clip_range": 0.2, "n_steps": 512.0},
        1: {"gae_lambda": 0.95, "vf_coef": 0.5},
        2: {"tau": 0.005, "buffer_size": 100000.0},
        3: {"tau": 0.005, "ent_coef": 0.1},
    }[algorithm]
    rows = []
    for c in range(configs):
        for s in range(seeds):
            train, test = 100.0 + c, 40.0 + s
            rows.append(
                {
                    "algorithm": algorithm,
                    "learning_rate": 1e-3 * (c + 1),
                    "gamma": 0.9,
                    **hp,
                    "train_reward": train,
                    "train_reward_std": 1.0,
                    "test_reward": test,
                    "test_reward_std": 2.0,
                    "seed_repetition": s,
                    "seed_value": 1000 + s,
                    "generalization_gap": train - test,
                }
            )
    return rows


def _write_csv(folder: Path, env: str, rows: list[dict]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"combined_{env}.csv"
    pd.DataFrame(rows).reindex(columns=list(SHAP_RLROBO_COLUMNS)).to_csv(path, index=False)
    return path


@pytest.fixture
def published(tmp_path: Path) -> Path:
    folder = tmp_path / "shap-rlrobo" / "exp3"
    _write_csv(folder, "Hopper-v5", _published_rows(0) + _published_rows(3))
    _write_csv(folder, "Walker2DMuJoCoEnv-v0", _published_rows(1))
    _write_csv(folder, "Walker2DMuJoCoEnv-v0_averaged", _published_rows(1)[:1])  # seed means: skipped
    return tmp_path / "shap-rlrobo"


def test_import_maps_files_algorithms_and_seeds(published: Path, tmp_path: Path) -> None:
    parts = import_shap_rlrobo(published, tmp_path / "ds")
    assert len(parts) == 2
    d = read_results(tmp_path / "ds")
    assert len(d) == 18
    hop = d[d["task"] == "Hopper"]
    assert set(hop["direction"]) == {"mj2pb"} and set(hop["algorithm"]) == {"PPO", "SAC"}
    # The paper's testbed: pybullet-gym's environments as this project registers them, never the twin.
    assert set(d["testbed"]) == {"pybullet-gym"}
    assert set(d["backend"]) == {"sb3"}  # the paper's script trained with Stable-Baselines3
    assert set(hop["source_env"]) == {"Hopper-v5"} and set(hop["target_env"]) == {"shaprl/HopperPyBulletGym-v0"}
    walker = d[d["task"] == "Walker2d"]
    assert set(walker["direction"]) == {"pb2mj"} and set(walker["algorithm"]) == {"A2C"}
    assert set(walker["source_env"]) == {"shaprl/Walker2dPyBulletGym-v0"}
    import gymnasium as gym

    import shaprl_ray.envs  # noqa: F401  (registers both testbeds' ids)

    assert set(d["source_env"]) | set(d["target_env"]) <= set(gym.registry)
    assert all("combined_Walker2DMuJoCoEnv-v0.csv" in p for p in walker["provenance"])
    # The three seeds of a configuration share its id; configurations and trials are distinct.
    assert d.groupby("config_id").size().eq(3).all() and d["config_id"].nunique() == 6
    assert d["trial_id"].is_unique
    ppo = d[d["algorithm"] == "PPO"]
    assert ppo["tau"].isna().all() and ppo["ent_coef"].isna().all()  # absent, not a sentinel
    assert ppo["n_steps"].tolist() == [512] * 6
    np.testing.assert_allclose(d["gap"], d["j_source"] - d["j_target"])
    assert set(d["train_steps"]) == {100_000} and set(d["status"]) == {"ok"} and set(d["row_kind"]) == {"study"}


def test_a_dataset_imported_before_the_testbed_column_reads_as_the_papers_testbed(
    published: Path, tmp_path: Path
) -> None:
    # What 0.1.0's importer wrote: no testbed column, the twin's ids on the published PyBullet rows.
    import pyarrow as pa
    import pyarrow.parquet as pq

    import_shap_rlrobo(published, tmp_path / "new")
    new = read_results(tmp_path / "new")
    old = tmp_path / "old" / "results"
    old.mkdir(parents=True)
    twin_ids = {f"shaprl/{t}PyBulletGym-v0": f"shaprl/{t}PyBullet-v5" for t in ("Hopper", "Walker2d")}
    legacy = new.drop(columns="testbed").replace(twin_ids)
    native = legacy.head(2).assign(provenance="shaprl-ray", study="native", trial_id=["a", "b"])
    pq.write_table(pa.Table.from_pandas(legacy, preserve_index=False), old / "imported.parquet")
    pq.write_table(pa.Table.from_pandas(native, preserve_index=False), old / "native.parquet")
    back = read_results(tmp_path / "old")
    imported = back[back["study"] != "native"].sort_values("trial_id").reset_index(drop=True)
    expected = new.sort_values("trial_id").reset_index(drop=True)
    pd.testing.assert_frame_equal(imported[expected.columns], expected)
    twin = back[back["study"] == "native"]
    assert set(twin["testbed"]) == {"twin"} and "shaprl/HopperPyBullet-v5" in set(twin["target_env"])


def test_import_through_the_cli(published: Path, tmp_path: Path, capsys) -> None:
    assert main(["import", "shap-rlrobo", str(published / "exp3"), "--out", str(tmp_path / "ds")]) == 0
    assert len(read_results(tmp_path / "ds")) == 18


@pytest.mark.parametrize(
    "env, rows, message",
    [
        ("Hopper-v5", [{k: v for k, v in r.items() if k != "test_reward"} for r in _published_rows(0)], "test_reward"),
        ("Pong-v5", _published_rows(0), "unknown environment"),
        ("Hopper-v5", [{**r, "algorithm": 7} for r in _published_rows(0)], "algorithm codes"),
    ],
)
def test_bad_files_raise_one_line_errors(tmp_path: Path, env: str, rows: list[dict], message: str) -> None:
    folder = tmp_path / "bad"
    folder.mkdir()
    columns = [c for c in SHAP_RLROBO_COLUMNS if c != "test_reward" or "test_reward" in rows[0]]
    pd.DataFrame(rows).reindex(columns=columns).to_csv(folder / f"combined_{env}.csv", index=False)
    with pytest.raises(DatasetError, match=message):
        import_shap_rlrobo(folder, tmp_path / "ds")
    assert main(["import", "shap-rlrobo", str(folder), "--out", str(tmp_path / "ds")]) == 2


def test_empty_folder_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no combined"):
        import_shap_rlrobo(tmp_path, tmp_path / "ds")


def test_the_published_algorithm_codes_are_the_papers_whatever_the_vocabulary_holds(
    published: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The data set's README: 0 PPO, 1 A2C, 2 DDPG, 3 SAC. A mapping that followed ALGORITHMS'
    # positions would change here the day the vocabulary gains or reorders an algorithm.
    assert dict(SHAP_RLROBO_ALGORITHMS) == {0: "PPO", 1: "A2C", 2: "DDPG", 3: "SAC"}
    assert set(SHAP_RLROBO_ALGORITHMS.values()) <= set(ALGORITHMS)
    import_shap_rlrobo(published, tmp_path / "a")
    before = read_results(tmp_path / "a")
    grown = ("TD3", "SAC", "A2C", "PPO", "DDPG")
    monkeypatch.setattr("shaprl_ray.vocab.ALGORITHMS", grown)
    monkeypatch.setattr(importers, "ALGORITHMS", grown, raising=False)
    import_shap_rlrobo(published, tmp_path / "b")
    after = read_results(tmp_path / "b")
    assert after["algorithm"].tolist() == before["algorithm"].tolist()
    assert set(after.loc[after["task"] == "Hopper", "algorithm"]) == {"PPO", "SAC"}


def test_config_ids_are_todays_to_the_byte_and_ignore_a_values_type() -> None:
    assert config_id("Hopper", "mj2pb", "PPO", PPO_HOPPER) == "srr-1afca3c35c4a"
    assert config_id("InvertedPendulum", "pb2mj", "SAC", SAC_PENDULUM) == "srr-efc18696fb70"
    # Absent and None are one thing; 512, 512.0 and numpy's 512 are one value.
    spelled = {**PPO_HOPPER, "n_steps": np.int64(512), "learning_rate": np.float64(0.001), "tau": None}
    assert config_id("Hopper", "mj2pb", "PPO", spelled) == "srr-1afca3c35c4a"
    assert config_id("Hopper", "mj2pb", "PPO", {**PPO_HOPPER, "n_steps": 512.0}) == "srr-1afca3c35c4a"
    assert config_id("Hopper", "mj2pb", "PPO", {**PPO_HOPPER, "n_steps": 128}) != "srr-1afca3c35c4a"
    with pytest.raises(DatasetError, match="unknown hyperparameter"):
        config_id("Hopper", "mj2pb", "PPO", {**PPO_HOPPER, "max_grad_norm": 0.5})


def test_a_new_hyperparameter_changes_no_id_made_before_it(published: Path, tmp_path: Path, request) -> None:
    import_shap_rlrobo(published, tmp_path / "a")
    before = read_results(tmp_path / "a")
    new = request.getfixturevalue("a_new_hyperparameter")
    assert config_id("Hopper", "mj2pb", "PPO", PPO_HOPPER) == "srr-1afca3c35c4a"
    assert config_id("Hopper", "mj2pb", "PPO", {**PPO_HOPPER, new: None}) == "srr-1afca3c35c4a"
    # A configuration that sets it is another configuration, and the value decides which.
    set_once = config_id("Hopper", "mj2pb", "PPO", {**PPO_HOPPER, new: 0.5})
    assert set_once != "srr-1afca3c35c4a" and set_once != config_id("Hopper", "mj2pb", "PPO", {**PPO_HOPPER, new: 1.0})
    import_shap_rlrobo(published, tmp_path / "b")  # the published files lack the new column: it stays absent
    after = read_results(tmp_path / "b")
    assert after["config_id"].tolist() == before["config_id"].tolist()


@pytest.mark.skipif(not SHARED.is_dir(), reason="the published SHAP-RLROBO data (../shared) is not present")
def test_full_published_folder(tmp_path: Path, request) -> None:
    import_shap_rlrobo(SHARED, tmp_path / "ds")
    d = read_results(tmp_path / "ds")
    assert len(d) == 9600
    ids = "\n".join(sorted(set(d["config_id"])))
    assert hashlib.sha256(ids.encode()).hexdigest() == PUBLISHED_IDS_SHA256
    request.getfixturevalue("a_new_hyperparameter")
    import_shap_rlrobo(SHARED, tmp_path / "grown")
    assert read_results(tmp_path / "grown")["config_id"].tolist() == d["config_id"].tolist()
    assert d["config_id"].nunique() == 3200 and d.groupby("config_id").size().eq(3).all()
    assert d.groupby(["task", "direction", "algorithm"]).size().eq(300).all()
    assert set(d["testbed"]) == {"pybullet-gym"}
    assert set(d.loc[d["task"] == "Walker2d", "source_env"]) == {"Walker2d-v5", "shaprl/Walker2dPyBulletGym-v0"}
    assert len(d.groupby(["task", "direction"])) == 8
    np.testing.assert_allclose(d["gap"], d["j_source"] - d["j_target"], atol=1e-6)
    assert (d["provenance"].str.startswith("shap-rlrobo@9dd2ef0:exp3/combined_")).all()
    assert d["twin_version"].isna().all()  # the paper trained in pybullet-gym, not in a twin


def test_the_published_data_is_found_beside_the_checkout_or_where_shaprl_shared_says(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("SHAPRL_SHARED", raising=False)
    assert published_data(tmp_path / "shaprl-ray") == tmp_path / "shared" / "data" / "shap-rlrobo"
    monkeypatch.setenv("SHAPRL_SHARED", str(tmp_path / "elsewhere"))
    assert published_data(tmp_path / "shaprl-ray") == tmp_path / "elsewhere" / "data" / "shap-rlrobo"
