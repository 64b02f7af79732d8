"""The results store on object storage: a local S3-compatible server (moto's, on loopback),
reached through pyarrow's S3FileSystem with an endpoint override, exactly as a study on
``s3://bucket/study`` is; and a sweep that writes its rows, models and Tune state there and
resumes from there.

The server is moto's ``moto_server`` that ``SHAPRL_MOTO_SERVER`` names (``.ci/run`` installs
``moto[server]`` into a venv of its own and names it there); it runs offline. Without it these
tests skip.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pyarrow.fs as pafs
import pytest
from synthetic_results import synthetic_rows

from shaprl_ray.errors import StudyError
from shaprl_ray.store import lease as folder_lease
from shaprl_ray.store.results import ResultStore, read_results
from shaprl_ray.study.plan import build_plan
from shaprl_ray.study.study import parse_study

# Named, not looked up on the PATH: moto before 5.2.7 fails pyarrow's multipart uploads.
MOTO = os.environ.get("SHAPRL_MOTO_SERVER")
pytestmark = pytest.mark.skipif(
    not (MOTO and os.access(MOTO, os.X_OK)), reason="no moto_server (SHAPRL_MOTO_SERVER; .ci/run installs one)"
)
BUCKET = "shaprl"
# Dummy credentials for the local server; no instance metadata lookups (there is no EC2 here).
AWS = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_EC2_METADATA_DISABLED": "true"}


@pytest.fixture(scope="module")
def s3() -> Iterator[str]:
    """The query of URIs on a local S3 server with bucket ``shaprl``; the credentials in os.environ."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    log = open(Path(os.environ.get("TMPDIR", "/tmp")) / f"shaprl-moto-{port}.log", "w")  # noqa: SIM115
    server = subprocess.Popen(
        [str(MOTO), "-H", "127.0.0.1", "-p", str(port)], stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )
    saved = {k: os.environ.get(k) for k in AWS}
    os.environ.update(AWS)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/moto-api/", timeout=2)
                break
            except OSError:
                if server.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"moto_server did not come up; see {log.name}") from None
                time.sleep(0.3)
        query = f"endpoint_override=127.0.0.1:{port}&scheme=http&region=us-east-1"
        fs, _ = pafs.FileSystem.from_uri(f"s3://{BUCKET}?{query}&allow_bucket_creation=true")
        fs.create_dir(BUCKET)
        yield query
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=30)
        log.close()


def uri(query: str, name: str) -> str:
    return f"s3://{BUCKET}/{name}?{query}"


def test_the_store_on_s3_writes_reads_and_guards_like_a_folder(s3, monkeypatch) -> None:
    monkeypatch.setattr(folder_lease, "LOCK_SETTLE_S", 0.2)
    location = uri(s3, "unit")
    store = ResultStore(location)
    assert not store.local and store.location == location
    assert store.uri("models", "m.zip") == f"s3://{BUCKET}/unit/models/m.zip?{s3}"  # options stay at the end
    study = parse_study({"preset": "smoke", "algorithms": ["PPO"], "tasks": ["Hopper"], "directions": ["mj2pb"]})
    store.write_plan(study.to_toml(), build_plan(study))
    store.write_plan(study.to_toml(), build_plan(study))  # the same plan: a resume
    other = parse_study({**study.to_dict(), "seed": 1})
    with pytest.raises(StudyError, match="different study or seed"):
        store.write_plan(other.to_toml(), build_plan(other))
    ok, lost = synthetic_rows(configs=2, seeds=1, algorithms=("PPO",), contexts=(("Hopper", "mj2pb"),))
    store.write_row(ok)
    assert not store.write_lost_row(ok, "its node died", "node_died")  # an ok row is never replaced
    assert store.write_lost_row(lost, "its worker died", "worker_died")
    assert store.statuses() == {ok["trial_id"]: "ok", lost["trial_id"]: "lost"}
    assert sorted(read_results(location).trial_id) == sorted([ok["trial_id"], lost["trial_id"]])
    assert [store.begin_attempt("t", {"node_id": "n"}) for _ in range(2)] == [1, 2]
    assert store.attempt_counts() == {"t": 2}
    marker = store.write_marker()
    assert ResultStore(location).sees_marker(marker) and not ResultStore(uri(s3, "elsewhere")).sees_marker(marker)
    store.remove_marker(marker)
    lease = store.acquire_lock({"host": "h1", "pid": 1})
    with pytest.raises(StudyError, match="another driver is running this folder"):
        ResultStore(location).acquire_lock({"host": "h2", "pid": 2})
    lease.renew()
    lease.release()
    assert store.read_lock() is None and store.read_bytes(store.path("no-such-file")) is None


@pytest.mark.slow
def test_a_sweep_on_s3_resumes_from_what_is_there(s3, write_study, tmp_path) -> None:
    study = write_study(
        "s3.toml",
        preset="smoke",
        algorithms=["PPO"],
        tasks=["InvertedPendulum"],
        directions=["mj2pb"],
        configs=2,
        save_models=True,
    )
    location = uri(s3, "sweep")
    command = [sys.executable, "-m", "shaprl_ray", "sweep", "--study", str(study), "--out", location]
    env = {**os.environ, **AWS, "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("RAY_ADDRESS", None)  # an embedded Ray, whose workers get these credentials
    first = subprocess.run([*command, "--progress", "off"], env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr[-3000:]
    assert "2/2 trials have a row (2 ok, 0 failed, 0 missing); this run trained 2 " in first.stdout
    store = ResultStore(location)
    frame = read_results(location).set_index("trial_id")
    assert (frame.status == "ok").all() and (frame.attempts == 1).all()
    fs, _ = pafs.FileSystem.from_uri(location)
    for named in frame.model_path:  # uploaded from the trial's temporary folder
        model = store.model_location(named)
        assert model.startswith(f"s3://{BUCKET}/sweep/models/") and model.endswith(f".zip?{s3}")
        assert fs.get_file_info(pafs.FileSystem.from_uri(model)[1]).size > 0
    tune = fs.get_file_info(pafs.FileSelector(store.path("tune"), recursive=True))
    assert any(i.base_name.startswith("experiment_state") for i in tune)  # Tune's state went there too
    kept, dropped = sorted(frame.index)
    fingerprint = fs.open_input_stream(store.row_path(kept)).read()
    fs.delete_file(store.row_path(dropped))  # as if the run had been cut off before that trial
    second = subprocess.run([*command, "--progress", "off"], env=env, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr[-3000:]
    assert "this run trained 1 " in second.stdout
    assert fs.open_input_stream(store.row_path(kept)).read() == fingerprint  # the finished row untouched
    again = read_results(location).set_index("trial_id")
    assert sorted(again.index) == sorted(frame.index) and again.loc[dropped, "attempts"] == 2
    assert not [i for i in fs.get_file_info(pafs.FileSelector(store.root)) if i.base_name == ".lock"]
