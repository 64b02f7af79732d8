"""The sweep on a real embedded Ray with real SB3 agents and both engines, at tiny budgets; and the
sweep's scheduling rules (order, chunks, the stored plan, lost trials) without Ray."""

import contextlib
import math
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pyarrow.dataset as pads
import pytest
import torch

from shaprl_ray.common import library_versions
from shaprl_ray.errors import StudyError
from shaprl_ray.store.results import PLAN_FILE, STUDY_FILE, ResultStore, read_results
from shaprl_ray.store.schema import SCHEMA
from shaprl_ray.study.plan import build_plan, plan_row
from shaprl_ray.study.study import SensitivityOptions, load_study, parse_study
from shaprl_ray.training.trial import run_trial
from shaprl_ray.vocab import ALGORITHMS, DIRECTIONS, HYPERPARAMETERS, PAPER_TASKS, applicable


@pytest.mark.slow
def test_one_trial_trains_evaluates_both_engines_and_saves_its_model(tmp_path):
    torch.set_num_threads(2)
    row = plan_row(
        "t",
        "PPO",
        "InvertedPendulum",
        "mj2pb",
        {"learning_rate": 3e-4, "gamma": 0.99, "clip_range": 0.2, "n_steps": 128},
        seed=5,
        train_steps=128,
        eval_episodes=3,
    )
    result = run_trial(row, threads=1, model_dir=tmp_path)[-1]
    assert result["status"] == "ok", result["error"]
    assert torch.get_num_threads() == 1  # the trial pins torch to the CPUs it holds
    assert result["gap"] == pytest.approx(result["j_source"] - result["j_target"])
    assert result["ep_len_source"] > 0 and result["ep_len_target"] > 0 and result["steps_per_s"] > 0
    # InvertedPendulum-v5 pays 1 per step except the one it falls on (episodes this short do fall)
    assert result["j_source"] == pytest.approx(result["ep_len_source"] - 1)
    from stable_baselines3 import PPO

    model = PPO.load(result["model_path"])
    assert model.n_steps == 128 and model.gamma == 0.99
    assert run_trial(row, threads=1)[-1]["j_source"] == result["j_source"]  # same seed, same numbers


@pytest.mark.slow
def test_a_trial_with_sensitivity_records_s_theta_at_its_source_physics(tmp_path):
    import json

    row = plan_row(
        "t",
        "PPO",
        "InvertedPendulum",
        "pb2mj",
        {"learning_rate": 3e-4, "gamma": 0.99, "clip_range": 0.2, "n_steps": 128},
        seed=5,
        train_steps=128,
        eval_episodes=2,
    )
    plain = run_trial(row)[-1]
    assert plain.get("sensitivity") is None  # off unless asked for
    result = run_trial(row, sensitivity=SensitivityOptions(enabled=True, delta=0.1, episodes=3))[-1]
    assert result["status"] == "ok", result["error"]
    detail = json.loads(result["sensitivity_json"])
    assert (
        set(detail["gradient"]) == {"mass", "friction", "gear"} and detail["delta"] == 0.1 and detail["episodes"] == 3
    )
    assert result["sensitivity"] == pytest.approx(math.sqrt(sum(v * v for v in detail["gradient"].values())))
    assert result["j_source"] == plain["j_source"]  # measuring S(theta) leaves the trial's own numbers alone


@pytest.fixture(scope="module")
def smoke(ray_local, tmp_path_factory):
    from shaprl_ray.training.sweep import RunOptions, sweep

    out = tmp_path_factory.mktemp("smoke")
    start = time.perf_counter()
    summary = sweep(load_study("smoke"), out, RunOptions(progress="off"))
    return out, summary, time.perf_counter() - start


@pytest.mark.slow
def test_smoke_study_gives_one_row_per_planned_trial(smoke):
    out, summary, wall = smoke
    plan = ResultStore(out).read_plan()
    frame = read_results(out)
    print(f"smoke study: {len(frame)} trials in {wall:.0f} s")
    assert (out / STUDY_FILE).is_file() and (out / PLAN_FILE).is_file()
    assert summary.planned == summary.ok == summary.ran == len(plan) == 32 and summary.missing == 0
    assert sorted(frame.trial_id) == sorted(plan.trial_id)  # none lost, none twice
    assert (frame.status == "ok").all(), frame.loc[frame.status != "ok", "error"].tolist()
    assert set(frame.algorithm) == set(ALGORITHMS) and set(frame.task) == set(PAPER_TASKS)
    assert set(frame.direction) == set(DIRECTIONS)
    assert len(frame.groupby(["algorithm", "task", "direction"])) == 32
    assert np.allclose(frame.gap, frame.j_source - frame.j_target)
    assert (frame.ep_len_source > 0).all() and (frame.wall_s > 0).all() and (frame.steps_per_s > 0).all()


@pytest.mark.slow
def test_smoke_rows_carry_the_plans_hyperparameters_and_nulls_elsewhere(smoke):
    out, _, _ = smoke
    frame = read_results(out).set_index("trial_id")
    plan = ResultStore(out).read_plan().set_index("trial_id").loc[frame.index]
    for trial_id, row in frame.iterrows():
        for name in HYPERPARAMETERS:
            if name in applicable(row.algorithm):
                assert row[name] == plan.loc[trial_id, name]
            else:
                assert row[name] is None or math.isnan(row[name]), (trial_id, name)
    assert (frame.provenance == "shaprl-ray").all() and (frame.row_kind == "study").all()
    assert (frame.train_steps == 256).all() and (frame.eval_episodes == 2).all()
    for column, version in library_versions().items():
        assert (frame[column] == version).all()
    # The code that trained them: one commit of this checkout (-dirty with uncommitted changes); no image here.
    (commit,) = set(frame.code_commit)
    assert re.fullmatch(r"[0-9a-f]{12}(-dirty)?", commit) and frame.image.isna().all()
    kind = subprocess.run(
        ["git", "cat-file", "-t", commit[:12]], cwd=os.path.dirname(__file__), capture_output=True, text=True
    )
    assert kind.stdout.strip() == "commit"
    assert pads.dataset(out / "results", format="parquet").schema.equals(SCHEMA)


@pytest.mark.slow
def test_smoke_rows_hold_every_checkpoint_and_analyze_reads_any_budget(smoke, tmp_path):
    import json

    from shaprl_ray.cli import main

    out, _, _ = smoke
    rows = read_results(out, budget="all")
    assert rows.trial_id.nunique() == 32 and set(rows.groupby("trial_id").budget.apply(tuple)) == {(64, 128, 192, 256)}
    final = read_results(out).set_index("trial_id")
    last = rows[rows.budget == 256].set_index("trial_id").loc[final.index]
    assert final.j_source.equals(last.j_source)  # the final rows are the 256-step ones
    fast = ["--folds", "3", "--repeats", "2", "--permutations", "19", "--null-permutations", "5", "--no-practice"]
    at_128 = ["--budget", "128", "--scopes", "pooled"]
    assert main(["analyze", str(out), "--out", str(tmp_path / "a"), *at_128, *fast]) == 0
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["options"]["budget"] == 128 and summary["learning"]["budgets"] == [64, 128, 192, 256]
    assert summary["learning"]["analysed_budget"] == 128


@pytest.mark.slow
def test_rerun_trains_nothing_and_another_study_is_refused(smoke):
    from shaprl_ray.training.sweep import RunOptions, sweep

    out, _, _ = smoke
    before = {p.name: p.stat().st_mtime_ns for p in (out / "results").iterdir()}
    summary = sweep(load_study("smoke"), out, RunOptions(progress="off"))
    assert summary.ran == 0 and summary.ok == 32
    assert {p.name: p.stat().st_mtime_ns for p in (out / "results").iterdir()} == before
    with pytest.raises(StudyError, match="different study"):
        sweep(parse_study({"preset": "smoke", "seed": 1}), out, RunOptions(progress="off"))


class _KillWorker:
    """An SB3 activation function whose construction kills the Ray worker (a simulated OOM kill)."""

    def __init__(self, *args, **kwargs):
        os._exit(3)


@pytest.mark.slow
def test_failures_are_rows_and_the_study_goes_on(ray_local, tmp_path, monkeypatch):
    from ray import cloudpickle

    from shaprl_ray.training import sweep
    from shaprl_ray.training.sweep import RunOptions, TrialOptions, run_plan

    monkeypatch.setattr(sweep, "chunk_size", lambda slots: 3)  # two Tuner runs: 3 trials, then 1

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import tests/
    good = {"learning_rate": 1e-3, "gamma": 0.99, "tau": 0.005, "ent_coef": 0.1}
    rows = [
        plan_row("v", "SAC", "Hopper", "mj2pb", good, 1, 200, 1, row_kind="validation"),
        {
            **plan_row(
                "v",
                "PPO",
                "Hopper",
                "mj2pb",
                {"learning_rate": 1e-3, "gamma": 0.99, "clip_range": 0.2, "n_steps": 128},
                1,
                256,
                1,
            ),
            "learning_rate": math.nan,
        },
        plan_row(
            "v",
            "A2C",
            "Hopper",
            "pb2mj",
            {"learning_rate": 1e-3, "gamma": 0.99, "gae_lambda": 0.95, "vf_coef": 0.5},
            1,
            200,
            1,
        ),
        plan_row(
            "v",
            "DDPG",
            "Hopper",
            "mj2pb",
            {"learning_rate": 1e-3, "gamma": 0.99, "tau": 0.005, "buffer_size": 10_000},
            1,
            200,
            1,
        ),
    ]
    sb3 = {
        "A2C": {"policy_kwargs": {"activation_fn": "relu"}},
        "DDPG": {"policy_kwargs": {"activation_fn": _KillWorker}},
    }
    out = f"file://{tmp_path}"  # through pyarrow.fs, as with cloud storage
    assert run_plan(rows, out, TrialOptions(sb3=sb3), RunOptions(retries=1, progress="off")) == 3  # 1 lost
    frame = read_results(tmp_path).set_index("algorithm")
    assert len(frame) == 4
    assert sorted(read_results(out).trial_id) == sorted(frame.trial_id)  # the URI reads back the same rows
    assert frame.loc["SAC", "status"] == "ok" and frame.loc["SAC", "row_kind"] == "validation"
    assert frame.loc["PPO", "status"] == "failed" and frame.loc["PPO", "error"]  # NaN learning rate
    assert frame.loc["PPO", "gap"] is None or math.isnan(frame.loc["PPO", "gap"])
    assert frame.loc["A2C", "status"] == "failed" and "not callable" in frame.loc["A2C", "error"]
    assert (frame.loc[["PPO", "A2C"], "error_kind"] == "trial").all()
    # The worker that died each time is the infrastructure's loss, not the trial's failure.
    assert frame.loc["DDPG", ["status", "error_kind"]].tolist() == ["lost", "worker_died"]
    assert frame.loc["DDPG", "error"].startswith("lost after 2 failure(s) of its worker")  # Tune retried once
    assert frame.loc["DDPG", "attempts"] == 2 and frame.loc["SAC", "attempts"] == 1
    assert frame.loc["SAC", "node_id"] == ray_local.get_runtime_context().get_node_id()
    assert sorted(p.name.split("-20")[0] for p in (tmp_path / "tune").iterdir()) == ["sweep-part1", "sweep-part2"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith((".storage-", ".lock"))]  # released


@pytest.mark.slow
def test_killed_sweep_resumes_without_lost_or_duplicate_trials(tmp_path, write_study):
    study = write_study(
        "kill.toml", preset="smoke", algorithms=["PPO"], tasks=["InvertedPendulum", "Hopper"], configs=2
    )
    out = tmp_path / "out"
    command = [
        sys.executable,
        "-m",
        "shaprl_ray",
        "sweep",
        "--study",
        str(study),
        "--out",
        str(out),
        "--progress",
        "off",
    ]
    driver = subprocess.Popen(command, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 240
        while len(list((out / "results").glob("*.parquet"))) < 2:
            assert driver.poll() is None, "the sweep ended before it could be killed"
            assert time.monotonic() < deadline, "no row files within 240 s"
            time.sleep(0.2)
        os.kill(driver.pid, signal.SIGKILL)  # the driver only; Ray's processes outlive it briefly
        driver.wait()
        time.sleep(3)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(driver.pid, signal.SIGKILL)  # what is left of the killed run's Ray
    done = len(list((out / "results").glob("*.parquet")))
    assert 2 <= done < 8
    rerun = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    assert f"this run trained {8 - done} " in rerun.stdout  # the killed driver's lease was taken over
    frame = read_results(out)
    planned = [r["trial_id"] for r in build_plan(load_study(study))]
    assert sorted(frame.trial_id) == sorted(planned) and frame.trial_id.is_unique
    # Trials cut off by the kill (those running then, at most two) started twice; the rest once.
    assert set(frame.attempts) <= {1, 2} and (frame.attempts == 2).sum() <= 2
    assert not re.search(r"^\[[\d :,-]+ I \d+ \d+\]", rerun.stderr, re.M), rerun.stderr  # no Ray start-up lines


def test_the_longest_trials_run_first_and_the_paper_runs_as_one_tuner_run() -> None:
    from shaprl_ray.training.sweep import chunk_size, longest_first

    rows = build_plan(parse_study({"preset": "smoke"}))
    ordered = longest_first(rows)
    assert [r["algorithm"] for r in ordered] == ["SAC"] * 8 + ["DDPG"] * 8 + ["PPO"] * 8 + ["A2C"] * 8
    assert [r["trial_id"] for r in ordered if r["algorithm"] == "PPO"] == [
        r["trial_id"] for r in rows if r["algorithm"] == "PPO"
    ]  # the plan's order within an algorithm
    # cluster.yaml's head has no CPUs, so a run starts with 0 slots: the paper's 9,600 is still one run
    assert chunk_size(0) >= load_study("paper").n_trials and chunk_size(1000) == 50_000


def test_the_stored_plan_is_trained_and_only_scheduling_keys_may_change(tmp_path, caplog) -> None:
    import pyarrow.parquet as pq

    from shaprl_ray.training.sweep import plan_of

    study = parse_study({"preset": "smoke", "algorithms": ["PPO"], "tasks": ["Hopper"]})
    store = ResultStore(tmp_path)
    assert plan_of(study, store) == (study, build_plan(study))  # a new folder: a new plan, written
    # As if the stored plan had been drawn by another Ray: its draws are kept, not re-derived.
    table = pq.read_table(tmp_path / PLAN_FILE)
    column = table.schema.get_field_index("learning_rate")
    pq.write_table(table.set_column(column, "learning_rate", [[1.5e-4] * len(table)]), tmp_path / PLAN_FILE)
    _, rows = plan_of(parse_study({**study.to_dict(), "retries": 5, "resources": {"cpu": 2, "memory": 1.5}}), store)
    assert [r["learning_rate"] for r in rows] == [1.5e-4] * len(rows)
    assert [r["trial_id"] for r in rows] == [r["trial_id"] for r in build_plan(study)]
    assert "would sample a different plan" in caplog.text
    with pytest.raises(StudyError, match=r"holds a different study \(train_steps is 256 there, 512 here\)"):
        plan_of(parse_study({**study.to_dict(), "train_steps": 512}), store)


def test_new_rows_trained_with_other_libraries_are_reported() -> None:
    import pyarrow as pa

    from shaprl_ray.store.schema import SCHEMA
    from shaprl_ray.training.sweep import version_drift

    def table(rows):
        base = dict.fromkeys(SCHEMA.names)
        return pa.Table.from_pylist([{**base, **r} for r in rows], schema=SCHEMA.remove_metadata())

    old = [{"trial_id": "a", "status": "ok", **library_versions()}]
    same = [*old, {"trial_id": "b", "status": "ok", **library_versions()}]
    other = [*old, {"trial_id": "c", "status": "ok", **{**library_versions(), "torch_version": "9.9"}}]
    assert version_drift(table(old), table(same)) is None
    assert version_drift(table([]), table(other)) is None  # nothing to differ from
    drift = version_drift(table(old), table(other))
    assert drift is not None and "torch 9.9" in drift and f"torch {torch.__version__}" in drift


def test_what_lost_a_trial_is_told_from_rays_error() -> None:
    from ray import exceptions as rex

    from shaprl_ray.training.failures import error_kind

    assert error_kind(rex.RayActorError(preempted=True)) == "preempted"
    # Ray's messages (2.61): a worker's death names the kernel's OOM killer as one possible cause
    died = "The actor is dead because its worker process has died. ... (1) the process was killed by the OOM killer"
    assert error_kind(rex.RayActorError(error_msg=died)) == "worker_died"
    node = "The actor died because its node has died. Node Id: 5e1f..."
    assert error_kind(rex.RayActorError(error_msg=node)) == "node_died"
    monitor = "1 worker(s) were killed due to the node running low on memory. Memory on the node (IP: ...)"
    assert error_kind(rex.RayActorError(error_msg=monitor)) == "oom"
    assert error_kind(rex.OutOfMemoryError("Task was killed due to the node running low on memory")) == "oom"
    assert error_kind(rex.RayTaskError("_train", "Traceback ...", OSError("S3 timeout"))) == "io"
    assert error_kind(rex.RayTaskError("_train", "Traceback ...", KeyError("x"))) == "exception"
    assert error_kind(None) == "exception"


def test_a_trials_memory_is_a_ray_resource() -> None:
    from ray.tune.execution.placement_groups import resource_dict_to_pg_factory

    from shaprl_ray.study.study import Resources

    assert Resources().ray_resources() == {"cpu": 1, "gpu": 0}  # no reservation unless asked
    bundle = resource_dict_to_pg_factory(Resources(cpu=1, memory=1.5).ray_resources()).bundles
    assert bundle == [{"CPU": 1, "memory": 1.5 * 2**30}]  # what Tune asks Ray for (GPU 0 dropped)
    with pytest.raises(StudyError, match=r"resources\.memory: expected a non-negative number"):
        parse_study({"resources": {"memory": -1}})


def test_ray_client_mode_with_a_local_out_is_refused(tmp_path) -> None:
    from shaprl_ray.training.cluster import refuse_client_mode
    from shaprl_ray.training.sweep import RunOptions, sweep

    with pytest.raises(StudyError, match="in Ray Client mode Tune runs on the head"):
        sweep(load_study("smoke"), tmp_path / "out", RunOptions(address="ray://head:10001"))
    assert not (tmp_path / "out").exists()
    refuse_client_mode("ray://head:10001", "s3://bucket/study")  # a URI is the same everywhere


@pytest.mark.slow
def test_rays_start_up_lines_stay_off_the_terminal(tmp_path) -> None:
    # A fresh home: Ray generates its token there and says so on stderr, from C++, before any log
    # level applies. connect_ray keeps it (and every other native INFO line) off the terminal.
    code = "from shaprl_ray.training.cluster import connect_ray; import ray; connect_ray(None, True); ray.shutdown()"
    env = {**os.environ, "HOME": str(tmp_path)}
    for name in ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH"):  # Ray's defaults, as a user has them
        env.pop(name, None)
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / ".ray" / "auth_token").is_file()  # so the notice was there to hide
    assert proc.stderr == "" and proc.stdout == ""


def test_a_dead_drivers_folder_is_free_at_once_and_a_live_ones_is_not(tmp_path) -> None:
    import socket

    from shaprl_ray.training.lease import FolderLock

    code = (
        "import sys, time; from shaprl_ray.store.results import ResultStore; "
        "from shaprl_ray.training.lease import FolderLock; "
        "FolderLock(ResultStore(sys.argv[1])).acquire(); print('held', flush=True); time.sleep(600)"
    )
    holder = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "held\n"
        with pytest.raises(StudyError, match=rf"another driver is running this folder \(host {socket.gethostname()}, "):
            FolderLock(ResultStore(tmp_path)).acquire()  # alive: refused at once, not after its lease
    finally:
        holder.kill()  # kill -9: no release
        holder.wait()
    start = time.monotonic()
    lock = FolderLock(ResultStore(tmp_path)).acquire()  # its process is gone: taken over at once
    assert time.monotonic() - start < 10  # not the lease's 120 s
    lock.release()
    assert not (tmp_path / ".lock").exists()


@pytest.mark.slow
def test_a_trial_out_of_attempts_is_lost_until_retry_lost(tmp_path) -> None:
    from shaprl_ray.training.sweep import RunOptions, plan_of, sweep

    study = parse_study(
        {"preset": "smoke", "algorithms": ["PPO"], "tasks": ["InvertedPendulum"], "directions": ["mj2pb"]}
    )
    store = ResultStore(tmp_path)
    (trial,) = [row["trial_id"] for row in plan_of(study, store)[1]]
    for _ in range(2):  # started twice, cut off twice (its drivers killed): no row
        store.begin_attempt(trial, {"node_id": "gone"})
    summary = sweep(study, tmp_path, RunOptions(max_attempts=2, progress="off"))
    assert (summary.lost, summary.ran, summary.missing) == (1, 0, 0)
    assert summary.line().startswith("1/1 trials have a row (0 ok, 0 failed, 1 lost, 0 missing)")
    row = read_results(tmp_path).iloc[0]
    assert [row.status, row.error_kind, row.attempts] == ["lost", "attempts", 2] and "--retry-lost" in row.error
    summary = sweep(study, tmp_path, RunOptions(max_attempts=2, progress="off"), retry_lost=True)
    assert (summary.ok, summary.lost, summary.ran) == (1, 0, 1)
    row = read_results(tmp_path).iloc[0]
    assert [row.status, row.attempts] == ["ok", 1] and pd.isna(row.error_kind)  # a fresh allowance
