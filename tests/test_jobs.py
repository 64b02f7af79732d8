"""jobs/*.py as real Ray jobs: ``ray job submit`` to a Ray head (tests/conftest.py's ``ray_head``).

The head has token authentication on, as a user's ``ray start`` has it; every client here (the
``ray job submit`` CLI, JobSubmissionClient, the state API) sends the session's token, which Ray
reads from RAY_AUTH_TOKEN_PATH (set by conftest, or by .ci/run for its head). What happens
without the token is tests/test_auth.py's.

Each job uploads the repository as its working dir, exactly as the job scripts' docstrings say,
and writes to an absolute path on this machine (the one node of the test cluster).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from ray.job_submission import JobDetails, JobSubmissionClient
from synthetic_results import write_synthetic

from shaprl_ray import cli
from shaprl_ray.store.results import ResultStore, read_results

REPO = Path(__file__).resolve().parents[1]
RAY = Path(sys.executable).parent / "ray"
# Local state that must not be uploaded with the working dir (the venv alone is GBs).
EXCLUDES = [".venv", "runs", ".git", "**/__pycache__", ".pytest_cache", "*.egg-info", ".gl", ".whl"]


def submit(url: str, script: str, *args: str, timeout: float) -> tuple[subprocess.CompletedProcess, str]:
    """``ray job submit`` SCRIPT ARGS and wait for the job; return the CLI's result and the job's id.

    The entrypoint names this interpreter rather than ``python``: a head someone else started
    may have a PATH whose ``python`` lacks the project (on the cluster, the image's is the venv's).
    """
    submission_id = f"shaprl-test-{uuid.uuid4().hex[:10]}"
    command = [
        str(RAY),
        "job",
        "submit",
        "--address",
        url,
        "--submission-id",
        submission_id,
        "--working-dir",
        str(REPO),
        "--runtime-env-json",
        json.dumps({"excludes": EXCLUDES}),
        "--",
        sys.executable,
        script,
        *args,
    ]
    deadline = time.monotonic() + timeout
    for _ in range(10):
        try:
            proc = subprocess.run(
                command,
                capture_output=True,
                text=True,
                timeout=max(1.0, deadline - time.monotonic()),
                env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"},
            )
        except subprocess.TimeoutExpired:
            subprocess.run([str(RAY), "job", "stop", "--address", url, submission_id], capture_output=True, timeout=60)
            raise
        # A head just started may not have registered its job agent yet; no job was created.
        if "No available agent to submit job" not in proc.stderr:
            return proc, submission_id
        time.sleep(2)
    pytest.fail(
        f"{url} accepts no jobs: its job agent is down (another Ray on this machine may hold the "
        f"agent's port, 52365 by default)\n{proc.stderr[-2000:]}"
    )


def job(url: str, submission_id: str) -> tuple[JobDetails, str]:
    """The job's final info and its logs (the entrypoint's stdout and stderr)."""
    client = JobSubmissionClient(url)
    return client.get_job_info(submission_id), client.get_job_logs(submission_id)


def test_job_main_attaches_to_the_jobs_cluster_unless_told_otherwise(monkeypatch) -> None:
    calls: list[list[str]] = []

    def main(argv: list[str]) -> int:
        calls.append(argv)
        return 0

    monkeypatch.setattr(cli, "main", main)
    assert cli.job_main("sweep", ["--study", "smoke", "--out", "s3://b/x"]) == 0
    assert cli.job_main("validate", ["/mnt/a", "--out", "/mnt/o", "--address=ray://head:10001"]) == 0
    assert cli.job_main("sweep", ["--address", "10.0.0.1:6379", "--study", "smoke", "--out", "/mnt/o"]) == 0
    assert calls == [
        ["sweep", "--study", "smoke", "--out", "s3://b/x", "--address", "auto"],
        ["validate", "/mnt/a", "--out", "/mnt/o", "--address=ray://head:10001"],
        ["sweep", "--address", "10.0.0.1:6379", "--study", "smoke", "--out", "/mnt/o"],
    ]


@pytest.mark.parametrize("script, command", [("jobs/sweep.py", "sweep"), ("jobs/validate.py", "validate")])
def test_job_scripts_are_their_cli_commands(script, command) -> None:
    proc = subprocess.run([sys.executable, script, "--help"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.startswith(f"usage: shaprl {command} "), proc.stderr


@pytest.mark.slow
def test_sweep_job_trains_every_planned_trial_on_the_cluster(ray_head, write_study, tmp_path) -> None:
    from ray.util.state import list_actors

    study = write_study(
        "tiny.toml", preset="smoke", algorithms=["PPO"], tasks=["InvertedPendulum"], directions=["mj2pb"], configs=1
    )
    out = tmp_path / "sweep"
    proc, submission_id = submit(ray_head, "jobs/sweep.py", "--study", str(study), "--out", str(out), timeout=150)
    info, logs = job(ray_head, submission_id)
    assert proc.returncode == 0 and info.status == "SUCCEEDED", proc.stdout[-4000:] + proc.stderr[-2000:]
    plan, frame = ResultStore(out).read_plan(), read_results(out)
    assert len(plan) == 1
    assert sorted(frame.trial_id) == sorted(plan.trial_id)  # one row per planned trial
    assert (frame.status == "ok").all(), frame.error.tolist()
    assert f"shaprl sweep: {out}: 1/1 trials have a row (1 ok, 0 failed, 0 missing)" in logs
    # The trial ran on the head's cluster (--address auto), not on a Ray the job started itself.
    assert info.driver_info is not None, "the job's driver never connected to the cluster"
    actors = list_actors(address=ray_head, filters=[("job_id", "=", info.driver_info.id)], limit=100)
    # Tune's trainable actor; Ray names it by its qualified name on some platforms.
    assert "ImplicitFunc" in {a.class_name.rsplit(".", 1)[-1] for a in actors}


@pytest.mark.slow
def test_analyze_job_writes_a_summary_with_surrogates(ray_head, tmp_path) -> None:
    data = write_synthetic(tmp_path / "data", configs=6, seeds=2, algorithms=("PPO", "SAC"))
    out = tmp_path / "analysis"
    proc, submission_id = submit(
        ray_head,
        "jobs/analyze.py",
        str(data),
        "--out",
        str(out),
        "--folds",
        "3",
        "--bootstrap",
        "20",
        "--scopes",
        "pooled",
        "--no-report",
        "--num-cpus",
        "1",
        timeout=150,
    )
    info, logs = job(ray_head, submission_id)
    assert proc.returncode == 0 and info.status == "SUCCEEDED", proc.stdout[-4000:] + proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert [(s["scope"], s["n_rows"]) for s in summary["surrogates"]] == [("pooled", 2 * 2 * 6 * 2)]
    assert "pooled: cv_r2 " in logs and f"summary: {out}/summary.json" in logs


@pytest.mark.slow
def test_bad_study_fails_the_job_with_one_error_line(ray_head, write_study, tmp_path) -> None:
    study = write_study("bad.toml", algorithms=["PPO", "TD3"])
    out = tmp_path / "never"
    proc, submission_id = submit(ray_head, "jobs/sweep.py", "--study", str(study), "--out", str(out), timeout=120)
    info, logs = job(ray_head, submission_id)
    assert proc.returncode == 1  # `ray job submit` exits 1 when the job failed
    assert info.status == "FAILED" and "exit code 2" in (info.message or ""), info.message
    # What the entrypoint printed, after Ray's own "Running entrypoint for job ..." line: one line.
    printed = logs.split(f"Running entrypoint for job {submission_id}", 1)[1].splitlines()[1:]
    assert printed == [
        "shaprl sweep: error: bad.toml: algorithms: TD3 has no declared space; add [space.TD3] with a distribution "
        "per hyperparameter (the paper's: PPO, A2C, DDPG, SAC)"
    ]
    assert not out.exists()
