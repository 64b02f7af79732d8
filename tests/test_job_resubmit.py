"""jobs/*.py under ``ray job submit`` as users run them: a job's driver killed mid-sweep and the same
job submitted again loses and duplicates nothing; a relative path is refused before anything runs.

The submission helpers are tests/test_jobs.py's (the same working dir, excludes and head).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid

import pytest
from ray.job_submission import JobStatus, JobSubmissionClient
from test_jobs import EXCLUDES, RAY, REPO, job, submit

from shaprl_ray import cli
from shaprl_ray.store.results import RESULTS_DIR, TUNE_DIR, ResultStore, read_results


def test_a_relative_path_in_a_ray_job_is_refused_in_one_line(monkeypatch, capsys) -> None:
    ran: list[list[str]] = []

    def main(argv: list[str]) -> int:
        ran.append(argv)
        return 0

    monkeypatch.setattr(cli, "main", main)
    # jobs/sweep.py run by hand (not by Ray's job supervisor): the same checks, before any connection
    monkeypatch.delenv(cli.RAY_JOB_ENV, raising=False)
    assert cli.job_main("sweep", ["--study", "smoke", "--out", "runs/paper"]) == 2
    capsys.readouterr()
    monkeypatch.setenv(cli.RAY_JOB_ENV, "{}")  # what Ray's job supervisor sets for an entrypoint
    assert cli.job_main("sweep", ["--study", "smoke", "--out", "runs/paper"]) == 2
    assert capsys.readouterr().err == (
        "shaprl sweep: error: --out runs/paper: a relative path in a Ray job lands in Ray's temporary copy of the "
        "working dir; give an absolute path on storage every node sees, or a URI such as s3://bucket/study\n"
    )
    assert cli.job_main("sweep", ["--study", "smoke", "--out", "/mnt/shared/p", "--storage", "tune"]) == 2
    assert cli.job_main("validate", ["paper-analysis", "--out", "/mnt/shared/v"]) == 2
    assert "shaprl validate: error: analysis paper-analysis: a relative path" in capsys.readouterr().err
    assert ran == []  # nothing ran
    assert cli.job_main("sweep", ["--study", "paper.toml", "--out", "s3://bucket/paper"]) == 0  # a study file may be
    assert cli.job_main("validate", ["/mnt/shared/a", "--out", "/mnt/shared/v"]) == 0  # shipped in the working dir
    assert ran == [
        ["sweep", "--study", "paper.toml", "--out", "s3://bucket/paper", "--address", "auto"],
        ["validate", "/mnt/shared/a", "--out", "/mnt/shared/v", "--address", "auto"],
    ]
    analyze = subprocess.run(
        [sys.executable, "jobs/analyze.py", "runs/paper", "--out", "/mnt/shared/a"],
        cwd=REPO,
        env={**os.environ, cli.RAY_JOB_ENV: "{}"},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert analyze.returncode == 2
    assert analyze.stderr.startswith("jobs/analyze.py: error: dataset runs/paper: a relative path in a Ray job")


def rows(out) -> int:
    return len(list((out / RESULTS_DIR).glob("*.parquet")))


@pytest.mark.slow
def test_a_killed_job_driver_resubmitted_loses_and_duplicates_nothing(ray_head, write_study, tmp_path) -> None:
    study = write_study(
        "resubmit.toml",
        preset="smoke",
        algorithms=["PPO"],
        tasks=["InvertedPendulum", "Hopper"],
        directions=["mj2pb"],
        configs=4,
        train_steps=2048,
    )
    out = tmp_path / "out"
    submission_id = f"shaprl-test-{uuid.uuid4().hex[:10]}"
    command = [str(RAY), "job", "submit", "--no-wait", "--address", ray_head, "--submission-id", submission_id]
    command += ["--working-dir", str(REPO), "--runtime-env-json", json.dumps({"excludes": EXCLUDES})]
    command += ["--", sys.executable, "jobs/sweep.py", "--study", str(study), "--out", str(out)]
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    subprocess.run(command, check=True, capture_output=True, text=True, timeout=120, env=env)
    client = JobSubmissionClient(ray_head)
    deadline = time.monotonic() + 240
    while rows(out) < 2:  # well into the sweep, trials running
        info = client.get_job_info(submission_id)
        assert info.status in (JobStatus.PENDING, JobStatus.RUNNING), client.get_job_logs(submission_id)[-3000:]
        assert time.monotonic() < deadline, "no rows within 240 s"
        time.sleep(0.5)
    driver = client.get_job_info(submission_id).driver_info
    assert driver is not None and driver.pid
    os.kill(int(driver.pid), signal.SIGKILL)  # the driver only: the head and its workers live on
    while client.get_job_info(submission_id).status not in (JobStatus.FAILED, JobStatus.SUCCEEDED):
        time.sleep(0.5)
    assert client.get_job_info(submission_id).status == JobStatus.FAILED
    time.sleep(5)  # the killed driver's trials are ended by Ray (their owner died) within moments
    done = rows(out)
    assert 2 <= done < 8

    proc, resubmitted = submit(ray_head, "jobs/sweep.py", "--study", str(study), "--out", str(out), timeout=300)
    info, logs = job(ray_head, resubmitted)
    assert proc.returncode == 0 and info.status == "SUCCEEDED", proc.stdout[-4000:] + proc.stderr[-2000:]
    # The killed driver's lock (its lease and its named actor) did not stand in the way, and only
    # what was missing was trained.
    assert f"8/8 trials have a row (8 ok, 0 failed, 0 missing); this run trained {8 - done} " in logs
    plan, frame = ResultStore(out).read_plan(), read_results(out)
    assert sorted(frame.trial_id) == sorted(plan.trial_id) and frame.trial_id.is_unique
    assert (frame.status == "ok").all() and set(frame.attempts) <= {1, 2}
    assert len([p for p in (out / TUNE_DIR).iterdir() if p.is_dir()]) == 2  # one Tune experiment per submission
