"""Two testbeds (the twin, the paper's own PyBullet environments) and the paper's protocol, end to end:
ids, environments, studies, plans, trials, rows, the pooling guard and the side-by-side report."""

from __future__ import annotations

import subprocess
import sys
from collections import deque
from pathlib import Path
from types import SimpleNamespace
from typing import Any, cast

import gymnasium as gym
import pandas as pd
import pytest
from synthetic_results import synthetic_rows

import shaprl_ray.envs as envs
from shaprl_ray.analysis.options import fast
from shaprl_ray.analysis.pipeline import load, run_analysis
from shaprl_ray.analysis.pooling import pool
from shaprl_ray.errors import DatasetError, ShaprlError, StudyError
from shaprl_ray.report.page import render_report
from shaprl_ray.store.results import ResultStore
from shaprl_ray.store.schema import failed_row, validate_rows
from shaprl_ray.study.plan import build_plan, plan_row
from shaprl_ray.study.study import load_study, parse_study
from shaprl_ray.training.trial import PaperEarlyStop, build_agent, evaluate_paper, run_trial, train_paper
from shaprl_ray.vocab import PAPER_TASKS, TASKS, TESTBEDS, env_id, env_testbed, tasks_in

ROOT = Path(__file__).resolve().parents[1]
PPO = {"learning_rate": 3e-4, "gamma": 0.99, "clip_range": 0.2, "n_steps": 128}


# --- ids and environments ----------------------------------------------------------------------------
def test_each_testbed_names_its_own_pybullet_ids_and_shares_mujocos() -> None:
    assert tasks_in("twin") == TASKS and tasks_in("pybullet-gym") == PAPER_TASKS
    assert env_id("Hopper", "pybullet", "pybullet-gym") == "shaprl/HopperPyBulletGym-v0"
    for task in TASKS:
        assert env_id(task, "mujoco") == env_id(task, "mujoco", "pybullet-gym") == f"{task}-v5"
        assert env_id(task, "pybullet") == f"shaprl/{task}PyBullet-v5"  # two arguments: the twin
        for testbed in TESTBEDS:
            if task not in tasks_in(testbed):
                with pytest.raises(StudyError, match=f"task {task} has no environment in testbed '{testbed}'"):
                    env_id(task, "pybullet", testbed)
                continue
            pb = env_id(task, "pybullet", testbed)
            assert pb in gym.registry  # importing shaprl_ray.envs registers both testbeds
            assert env_testbed(f"{task}-v5", pb) == env_testbed(pb, f"{task}-v5") == testbed
    with pytest.raises(ShaprlError, match="testbed"):
        env_id("Hopper", "pybullet", "pybulletgym")
    with pytest.raises(StudyError, match="no testbed"):
        env_testbed("Hopper-v5", "Hopper-v5")


def test_make_env_makes_the_testbeds_environment_and_refuses_physics_where_it_has_none() -> None:
    paper: Any = envs.make_env("Hopper", "pybullet", testbed="pybullet-gym")
    twin: Any = envs.make_env("Hopper", "pybullet")
    assert paper.spec.id == "shaprl/HopperPyBulletGym-v0" and twin.spec.id == "shaprl/HopperPyBullet-v5"
    assert paper.action_space.high.max() == 1.0 and twin.action_space.high.max() == 1.0
    assert paper.unwrapped.dt == pytest.approx(0.0165) and twin.unwrapped.dt == pytest.approx(0.008)
    with pytest.raises(StudyError, match="no physics scales"):
        envs.make_env("Hopper", "pybullet", physics={"mass": 1.1}, testbed="pybullet-gym")
    # MuJoCo is the same environment in both testbeds, physics scales included.
    heavy: Any = envs.make_env("Hopper", "mujoco", physics={"mass": 2.0}, testbed="pybullet-gym").unwrapped
    base: Any = envs.make_env("Hopper", "mujoco").unwrapped
    assert heavy.model.body_mass.sum() == pytest.approx(2 * base.model.body_mass.sum())


# --- studies and plans -------------------------------------------------------------------------------
def test_a_study_chooses_testbed_and_protocol_and_its_plan_names_the_environments() -> None:
    default = load_study("smoke")
    assert (default.testbed, default.protocol) == ("twin", "fixed")
    original = load_study("paper-original")
    assert (original.testbed, original.protocol, original.n_trials) == ("pybullet-gym", "paper", 9600)
    study = parse_study({"preset": "smoke", "tasks": ["Walker2d"], "testbed": "pybullet-gym", "protocol": "paper"})
    assert parse_study(__import__("tomllib").loads(study.to_toml())) == study
    rows = build_plan(study)
    assert {(r["direction"], r["source_env"], r["target_env"]) for r in rows} == {
        ("mj2pb", "Walker2d-v5", "shaprl/Walker2dPyBulletGym-v0"),
        ("pb2mj", "shaprl/Walker2dPyBulletGym-v0", "Walker2d-v5"),
    }
    # The same study seed draws the same configurations and seeds in either testbed.
    twin = build_plan(parse_study({"preset": "smoke", "tasks": ["Walker2d"]}))
    keep = ("trial_id", "config_id", "seed", "learning_rate", "gamma")
    assert [{k: dict(r)[k] for k in keep} for r in rows] == [{k: dict(r)[k] for k in keep} for r in twin]


def test_a_task_its_testbed_lacks_is_refused_in_one_line_before_anything_trains(tmp_path: Path) -> None:
    """Reacher has a twin and no pybullet-gym port: a study asking for it there ends at the study file."""
    with pytest.raises(StudyError, match=r"tasks: testbed pybullet-gym has no environment for Reacher; its tasks are"):
        parse_study({"preset": "smoke", "tasks": ["Hopper", "Reacher"], "testbed": "pybullet-gym"})
    rows = build_plan(parse_study({"preset": "smoke", "tasks": ["Reacher"], "directions": ["pb2mj"]}))
    assert {(r["source_env"], r["target_env"]) for r in rows} == {("shaprl/ReacherPyBullet-v5", "Reacher-v5")}
    study = tmp_path / "reacher.toml"
    study.write_text('preset = "smoke"\nname = "reacher"\ntasks = ["Reacher"]\ntestbed = "pybullet-gym"\n')
    argv = [sys.executable, "-m", "shaprl_ray", "sweep", "--study", str(study), "--out", str(tmp_path / "out")]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "has no environment for Reacher" in done.stderr and not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "keys, message",
    [
        (
            {"testbed": "pybullet_gym"},
            r"bad.toml: testbed: unknown value 'pybullet_gym' \(did you mean 'pybullet-gym'\?\)",
        ),
        ({"protocol": "original"}, "protocol: unknown value 'original'"),
        ({"testbed": 1}, "testbed: unknown value 1"),
        (
            {"testbed": "pybullet-gym", "sensitivity": {"enabled": True}},
            "sensitivity.enabled: .* have no physics scales",
        ),
    ],
)
def test_bad_testbed_or_protocol_names_the_field(keys: dict, message: str) -> None:
    with pytest.raises(StudyError, match=message):
        parse_study({"preset": "smoke", **keys}, source="bad.toml")


def test_sensitivity_in_the_papers_testbed_is_allowed_where_the_source_is_mujoco() -> None:
    study = parse_study(
        {"preset": "smoke", "testbed": "pybullet-gym", "directions": ["mj2pb"], "sensitivity": {"enabled": True}}
    )
    assert study.sensitivity.enabled


def test_a_failed_row_of_a_plan_row_records_its_testbed() -> None:
    row = plan_row("t", "PPO", "Hopper", "pb2mj", PPO, 1, 100, 1, testbed="pybullet-gym")
    failed = failed_row({**row, "provenance": "shaprl-ray"}, "worker died")
    assert validate_rows([failed]).column("testbed").to_pylist() == ["pybullet-gym"]


# --- trials --------------------------------------------------------------------------------------------
def test_an_mj2pb_trial_trains_the_same_mujoco_policy_in_both_testbeds() -> None:
    rows = {
        testbed: run_trial(plan_row("t", "PPO", "InvertedPendulum", "mj2pb", PPO, 5, 256, 3, testbed=testbed))[-1]
        for testbed in TESTBEDS
    }
    assert [r["status"] for r in rows.values()] == ["ok", "ok"], [r["error"] for r in rows.values()]
    assert {t: r["testbed"] for t, r in rows.items()} == {t: t for t in TESTBEDS}
    assert rows["twin"]["j_source"] == rows["pybullet-gym"]["j_source"]
    assert rows["twin"]["target_env"] != rows["pybullet-gym"]["target_env"]
    validate_rows(rows.values())


def test_the_papers_early_stop_ends_training_after_three_plateaus_of_five_notes() -> None:
    def stop_step(returns) -> int | None:
        callback = PaperEarlyStop(check_freq=1000)
        episodes: deque = deque(maxlen=100)
        callback.model = cast(Any, SimpleNamespace(ep_info_buffer=episodes))  # what the callback reads of SB3
        for step in range(1, 100_001):
            callback.n_calls = step
            if step % 500 == 0:
                episodes.append({"r": returns(step)})
            if not callback._on_step():
                return step
        return None

    assert stop_step(lambda step: 1000.0) == 7000  # notes at 1k..5k, plateaus at 5k, 6k, 7k
    assert stop_step(lambda step: step / 1000) is None  # rising by 1 a note: never a plateau
    # Rising to 10 at 10k, then flat: the notes (mean of the last 5 episodes) are 9 at 10k, 9.7 at 11k,
    # 10 from 12k; the first window without a rise is 12k..16k, the third plateau is at 18k.
    assert stop_step(lambda step: min(step, 10_000) / 1000) == 18_000
    assert stop_step(lambda step: 1000 + 0.004 * step / 1000) == 7000  # 0.004 a note is no rise (min_delta 0.005)
    assert stop_step(lambda step: 1000 + 0.006 * step / 1000) is None


@pytest.mark.parametrize("direction", ["mj2pb", "pb2mj"])
def test_the_paper_protocol_evaluates_in_the_training_environment_itself(direction: str) -> None:
    # Every 1000 steps the EvalCallback runs 5 episodes in the training environment: through the
    # Monitor SB3 trains through for mj2pb (as the script's gymnasium env), beneath it for pb2mj (its
    # gym env behind SB3's own Monitor); the final source evaluation goes on in that same env.
    row: dict[str, Any] = {
        **plan_row("t", "PPO", "InvertedPendulum", direction, PPO, 3, 2000, 4, testbed="pybullet-gym")
    }
    row["testbed"] = "pybullet-gym"
    made: list[Any] = []
    model = build_agent(row, {}, "cpu", made)
    monitor = made[0].envs[0]
    train_paper(model, row, made[0])
    assert model.num_timesteps == 2048  # 16 rollouts of 128; too short for the early stop (7 checks)
    if direction == "mj2pb":  # the callback's 2 x 5 episodes went through the training Monitor too
        assert monitor.get_total_steps() >= model.num_timesteps + 10
    else:  # beneath it: the Monitor saw the training steps only
        assert monitor.get_total_steps() == model.num_timesteps
    before = len(monitor.get_episode_rewards())
    evaluate_paper(model, row, made)
    assert len(monitor.get_episode_rewards()) - before == (4 if direction == "mj2pb" else 0)
    assert row["gap"] == pytest.approx(row["j_source"] - row["j_target"])
    for env in made:
        env.close()


# --- the pooling guard and the side-by-side report --------------------------------------------------
def _two_testbeds(path: Path, shift: float = 200.0) -> Path:
    """Synthetic twin rows and the same configurations in the paper's testbed with a larger gap."""
    twin = synthetic_rows(configs=8, seeds=2, algorithms=("PPO", "A2C"))
    paper = [
        {
            **r,
            "study": "synthetic-paper",
            "testbed": "pybullet-gym",
            "target_env": "shaprl/HopperPyBulletGym-v0" if r["direction"] == "mj2pb" else "Hopper-v5",
            "source_env": "Hopper-v5" if r["direction"] == "mj2pb" else "shaprl/HopperPyBulletGym-v0",
            "gap": r["gap"] + shift,
            "j_source": r["j_source"] + shift,
        }
        for r in twin
    ]
    for r in twin:
        if r["direction"] == "pb2mj":
            r["source_env"], r["target_env"] = "shaprl/HopperPyBullet-v5", "Hopper-v5"
    store = ResultStore(path)
    store.write_rows(twin, name="twin")
    store.write_rows(paper, name="paper")
    return path


def test_rows_of_two_testbeds_are_refused_unless_pooled(tmp_path: Path) -> None:
    data = _two_testbeds(tmp_path / "data")
    with pytest.raises(
        DatasetError, match=r"different testbeds: pybullet-gym \(64 rows\), twin \(64 rows\).*--pool testbed"
    ):
        load(data, "gap")
    frame, _, _, _ = load(data, "gap", pool_keys=("testbed",))
    assert set(frame["testbed"]) == set(TESTBEDS) and len(frame) == 128
    cli = subprocess.run(
        [sys.executable, "-m", "shaprl_ray", "analyze", str(data), "--out", str(tmp_path / "a")],
        capture_output=True,
        text=True,
    )
    assert cli.returncode == 2 and len(cli.stderr.strip().splitlines()) == 1 and "--pool testbed" in cli.stderr
    assert not (tmp_path / "a" / "summary.json").exists()


def test_budgets_and_twin_versions_are_refused_too_and_unknown_is_never_a_version() -> None:
    rows = pd.DataFrame(
        {
            "testbed": ["twin", "twin", "pybullet-gym"],
            "train_steps": [100_000, 100_000, 100_000],
            "eval_episodes": [10, 10, 10],
            "twin_version": [None, "2", "2"],
        }
    )
    with pytest.raises(DatasetError, match=r"different twin_versions: 2 \(1 rows\), unknown \(1 rows\);"):
        pool(rows, ("testbed",))
    pooled = pool(rows, ("testbed", "twin_version"))
    assert pooled["twin_version"].tolist() == ["unknown", "2", "n/a"]  # the paper's testbed has no twin
    same = rows.assign(twin_version=["2", "2", None])
    assert set(pool(same, ("testbed",))["twin_version"]) == {"2", "n/a"}
    budgets = rows.iloc[:2].assign(train_steps=[100_000, 5_000], twin_version="2")
    with pytest.raises(DatasetError, match=r"different train_budgets: 100,000 steps x 10 episodes \(1 rows\), 5,000"):
        pool(budgets)
    assert pool(budgets, ("train_budget",))["train_budget"].nunique() == 2
    with pytest.raises(DatasetError, match="cannot pool"):
        pool(rows, ("seed",))


def test_a_pooled_analysis_has_the_testbed_as_a_feature_and_the_report_sets_them_side_by_side(tmp_path: Path) -> None:
    data = _two_testbeds(tmp_path / "data")
    summary = run_analysis(data, tmp_path / "a", fast(pool=("testbed",)))
    render_report(summary, tmp_path / "a")
    pooled = summary.surrogate("pooled")
    assert pooled is not None and pooled.features is not None and "testbed" in pooled.features and pooled.informative
    # The paper's testbed adds 200 to every gap: the testbed explains a share of it, and ranks near the top.
    ranking = {r.feature: r for r in summary.rankings["pooled"]}
    assert (ranking["testbed"].mean_abs_shap or 0) > 25
    for s in summary.selections:  # selections average over the testbeds, their contexts stay task/direction
        assert set(s.by_context) == {"Hopper/mj2pb", "Hopper/pb2mj"}
    page = (tmp_path / "a" / "report.html").read_text()
    assert "Testbeds side by side" in page and (tmp_path / "a" / "figures" / "testbeds.png").stat().st_size > 0
    twin_only = run_analysis(tmp_path / "data" / "results" / "twin.parquet", tmp_path / "b", fast())
    render_report(twin_only, tmp_path / "b")
    alone = twin_only.surrogate("pooled")
    assert alone is not None and "testbed" not in (alone.features or [])
    assert "Testbeds side by side" not in (tmp_path / "b" / "report.html").read_text()


# --- the reproduction scripts ------------------------------------------------------------------------
def _script(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "analysis" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


SLICE: dict[str, Any] = {
    "configurations": [
        {
            "algorithm": "PPO",
            "task": "InvertedPendulum",
            "direction": "mj2pb",
            "source_env": "InvertedPendulum-v5",
            "target_env": "InvertedPendulumMuJoCoEnv-v0",
            "hyperparameters": {"learning_rate": 0.003, "gamma": 0.95, "clip_range": 0.2, "n_steps": 128},
        }
    ]
}


@pytest.mark.slow
def test_the_reproduction_runs_real_studies_in_both_testbeds_and_resumes(tmp_path: Path) -> None:
    import json

    from shaprl_ray.store.importers import config_id
    from shaprl_ray.store.results import read_results

    (tmp_path / "slice.json").write_text(json.dumps(SLICE))
    args = ["--slice", str(tmp_path / "slice.json"), "--out", str(tmp_path / "runs"), "--train-steps", "256"]
    args += ["--eval-episodes", "2", "--seeds", "pybullet-gym=1,twin=1", "--workers", "1"]
    run = [sys.executable, str(ROOT / "analysis" / "reproduction_run.py"), *args]
    assert subprocess.run(run, capture_output=True, text=True).returncode == 0
    rows = read_results(tmp_path / "runs" / "combined")
    assert sorted(rows["testbed"]) == ["pybullet-gym", "twin"] and set(rows["status"]) == {"ok"}
    study = load_study(tmp_path / "runs" / "studies" / "repro-pybullet-gym-PPO-InvertedPendulum-mj2pb-0.toml")
    assert (study.testbed, study.protocol, study.configs) == ("pybullet-gym", "paper", 1)
    hp: dict[str, Any] = dict.fromkeys(("gae_lambda", "vf_coef", "tau", "buffer_size", "ent_coef"))
    hp.update(SLICE["configurations"][0]["hyperparameters"])
    assert set(rows["config_id"]) == {config_id("InvertedPendulum", "mj2pb", "PPO", hp)}  # the importer's id
    assert rows["learning_rate"].tolist() == [0.003, 0.003]
    assert rows["j_source"].nunique() == 1  # one MuJoCo policy, two target environments
    again = subprocess.run(run, capture_output=True, text=True)
    assert again.returncode == 0 and "this run trained 0" in (tmp_path / "runs" / "logs" / "worker-0.log").read_text()


def test_the_stratified_permutation_test_holm_and_power() -> None:
    import numpy as np

    compare = _script("reproduction_compare")
    same = [(np.array([1.0, 2.0, 3.0]), np.array([1.0, 2.0, 3.0]))] * 3
    assert compare.stratified_permutation_p(same) == 1.0
    shifted = [(np.array([0.0, 1.0, 2.0]), np.array([10.0, 11.0, 12.0]))] * 3
    # Exact: 20^3 exchanges; only the observed one and its mirror are as extreme.
    assert compare.stratified_permutation_p(shifted) == pytest.approx(2 / 20**3)
    assert compare.stratified_difference(shifted) == pytest.approx(10.0)
    low, high = compare.bootstrap_interval(shifted)
    assert 8 <= low <= 10 <= high <= 12
    # Pooled seed variance 1 (each group: values -1, 0, 1): se = sqrt((1/3 + 1/3) * 3) / 3.
    unit = [(np.array([-1.0, 0.0, 1.0]), np.array([-1.0, 0.0, 1.0]))] * 3
    assert compare.detectable_difference(unit) == pytest.approx((1.959964 + 0.841621) * np.sqrt(2) / 3)
    assert compare.holm_adjusted([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    share = compare.abs_gap_share([(np.array([100.0, -100.0]), np.array([10.0, -10.0]))] * 2)
    assert share["share"] == pytest.approx(0.1) and share["low"] == share["high"] == pytest.approx(0.1)


def test_the_comparison_finds_a_shifted_quantity_and_passes_the_others(tmp_path: Path) -> None:
    import numpy as np

    compare = _script("reproduction_compare")
    rng = np.random.default_rng(0)
    rows = []
    for c in range(3):
        for source, testbed, seeds in (
            ("published", "pybullet-gym", 3),
            ("runs", "pybullet-gym", 3),
            ("runs", "twin", 2),
        ):
            for s in range(seeds):
                j_source = 100 * c + rng.normal(0, 5)
                j_target = 50 + rng.normal(0, 5) + (200 if source == "runs" and testbed == "pybullet-gym" else 0)
                j_target += 0 if testbed == "pybullet-gym" else j_source - 50  # the twin: no gap
                rows.append(
                    {
                        "source": source,
                        "testbed": testbed,
                        "status": "ok",
                        "config_id": f"c{c}",
                        "seed": s,
                        "algorithm": "PPO",
                        "task": "Hopper",
                        "direction": "pb2mj",
                        "j_source": j_source,
                        "j_target": j_target,
                        "gap": j_source - j_target,
                        "wall_s": 10.0,
                        "steps_per_s": 100.0,
                        "train_steps": 1000,
                        "eval_episodes": 10,
                    }
                )
    frame = pd.DataFrame(rows)
    slice_ = {"configurations": [{"algorithm": "PPO", "task": "Hopper", "direction": "pb2mj"}]}
    result = compare.compare(frame[frame["source"] == "published"], frame[frame["source"] == "runs"], slice_)
    verdict = {e["quantity"]: e["reproduces"] for e in result["reproduction"]}
    assert verdict == {"j_source": True, "j_target": False, "gap": False}
    side = result["side_by_side"][0]
    assert side["twin_seeds"] == 6 and side["paper_testbed_seeds"] == 9
    assert side["engine_share"]["share"] < 0.2  # the twin's gap is noise, the paper testbed's is 200
    text = compare.markdown(result, "python analysis/reproduction_compare.py")
    assert "PPO Hopper pb2mj J_target: reproduced higher by" in text and "| YES |" in text


def test_rows_written_before_twin_version_read_as_version_1_only_in_the_twin_testbed(tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from shaprl_ray.store.results import read_results

    rows = []
    for testbed in TESTBEDS:
        row = plan_row("old", "PPO", "Hopper", "mj2pb", PPO, 1, 100, 1, testbed=testbed)
        rows.append({**row, "trial_id": testbed, "testbed": testbed, "status": "ok", "provenance": "shaprl-ray"})
    (tmp_path / "results").mkdir()
    pq.write_table(pa.Table.from_pylist(rows), tmp_path / "results" / "old.parquet")  # no twin_version column
    back = read_results(tmp_path).set_index("trial_id")["twin_version"]
    assert back["twin"] == "1" and back.isna()["pybullet-gym"]
    assert (
        run_trial(plan_row("t", "PPO", "Hopper", "mj2pb", PPO, 1, 64, 1, testbed="pybullet-gym"))[-1]["twin_version"]
        is None
    )
