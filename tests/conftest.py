"""Shared fixtures: an embedded Ray for the session, a real Ray head for job tests, study files."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

# Token authentication off for the heads the tests start and their clients alike, as .ci/run does
# (they must agree, and Ray reads the mode once per process): Ray's default token mode refuses to
# start a head without ~/.ray/auth_token and answers 401 to plain HTTP probes.
os.environ.setdefault("RAY_AUTH_MODE", "disabled")

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def dashboard_up(url: str) -> bool:
    try:
        with urllib.request.urlopen(f"{url}/api/version", timeout=2) as response:
            return response.status == 200
    except OSError:
        return False


#: A folder of this name holds summaries that a test makes broken on purpose.
INVALID = "deliberately-invalid"


@pytest.fixture(scope="session", autouse=True)
def every_contract_file_matches_its_schema(tmp_path_factory: pytest.TempPathFactory):
    """After the session, every summary.json, validation.json, study.toml and plan.parquet any test produced must
    validate against its schema, as their readers see them."""
    yield
    import tomllib

    from shaprl_ray.analysis.summary import read_summary, read_validation
    from shaprl_ray.errors import ShaprlError
    from shaprl_ray.store.results import ResultStore
    from shaprl_ray.study.study import parse_study

    problems = []
    base = tmp_path_factory.getbasetemp()
    checks = [
        ("summary.json", lambda path: read_summary(path.parent)),
        ("validation.json", lambda path: read_validation(path.parent)),
        ("study.toml", lambda path: parse_study(tomllib.loads(path.read_text()), source=str(path))),
        ("plan.parquet", lambda path: ResultStore(path.parent).read_plan_table()),
    ]
    for name, check in checks:
        for path in base.rglob(name):
            if INVALID in path.parts:
                continue
            try:
                check(path)
            except ShaprlError as exc:
                problems.append(f"{path}: {exc}")
    assert not problems, "contract files that break their schema:\n" + "\n".join(problems)


@pytest.fixture(scope="session")
def ray_local():
    """An embedded Ray with 2 CPUs, shared by the session's tests and shut down at its end."""
    import ray

    ray.init(
        address="local",
        num_cpus=2,
        include_dashboard=False,
        dashboard_port=free_port(),
        logging_level="WARNING",
        log_to_driver=False,
    )
    yield ray
    ray.shutdown()


@pytest.fixture(scope="session")
def ray_head():
    """Dashboard URL of a real Ray head: RAY_ADDRESS, one at 127.0.0.1:8265, or one started here.

    A head started here runs under ``ray start --block`` in its own process group, which the
    fixture ends at teardown (``ray stop`` would also stop other Ray instances on the machine).
    """
    env_url = os.environ.get("RAY_ADDRESS", "")
    for url in (env_url, "http://127.0.0.1:8265"):
        if url.startswith("http") and dashboard_up(url):
            yield url
            return
    port, dashboard_port, agent_port = free_port(), free_port(), free_port()
    url = f"http://127.0.0.1:{dashboard_port}"
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}", "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("RAY_ADDRESS", None)
    # open for the head's whole life (closed in the finally below), not a with-block
    log = open(Path(os.environ.get("TMPDIR", "/tmp")) / f"shaprl-ray-head-{dashboard_port}.log", "w")  # noqa: SIM115
    head = subprocess.Popen(
        [
            str(BIN / "ray"),
            "start",
            "--head",
            "--block",
            "--num-cpus=2",
            f"--port={port}",
            f"--dashboard-port={dashboard_port}",
            "--include-dashboard=true",
            # its own job agent port: another Ray on the machine may hold the default 52365
            f"--dashboard-agent-listen-port={agent_port}",
        ],
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 90
        while not dashboard_up(url):
            if head.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"ray head did not come up; see {log.name}")
            time.sleep(1)
        yield url
    finally:
        for sig, wait in ((signal.SIGTERM, 30), (signal.SIGKILL, 10)):
            try:
                os.killpg(head.pid, sig)
                head.wait(timeout=wait)
                break
            except (ProcessLookupError, subprocess.TimeoutExpired):
                continue
        log.close()


@pytest.fixture
def write_study(tmp_path: Path) -> Callable[..., Path]:
    """Write a study file from keyword arguments: ``write_study(name="x", configs=1, ...)``.

    Values go out as TOML (tables as ``[key]`` sections); the file's path is returned.
    """
    from shaprl_ray.study.study import dump_toml

    def write(filename: str = "study.toml", **keys: Any) -> Path:
        path = tmp_path / filename
        path.write_text(dump_toml(keys))
        return path

    return write
