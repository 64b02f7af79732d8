"""Shared fixtures: an embedded Ray for the session, a real Ray head for job tests, study files."""

from __future__ import annotations

import atexit
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

# Token authentication on, as Ray 2.61 has it by default and a user's `ray start` runs it: the
# heads the tests start, the embedded Ray and every client share one token. It is the session's
# own (a fresh file that RAY_AUTH_TOKEN_PATH names) unless the environment names one, as .ci/run
# does for its head, so the tests never read or write ~/.ray/auth_token. Set at import, before
# any test imports Ray: Ray reads the mode and the token once per process. The mode is forced, not
# defaulted: a developer's RAY_AUTH_MODE=disabled would turn the lock's tests into no-ops.
os.environ["RAY_AUTH_MODE"] = "token"
if not (os.environ.get("RAY_AUTH_TOKEN") or os.environ.get("RAY_AUTH_TOKEN_PATH")):
    _token_dir = tempfile.mkdtemp(prefix="shaprl-test-token-")  # mode 0700
    atexit.register(shutil.rmtree, _token_dir, True)
    _token_file = Path(_token_dir) / "auth_token"
    _token_file.write_text(secrets.token_hex(32))  # what `ray get-auth-token --generate` writes
    _token_file.chmod(0o600)
    os.environ["RAY_AUTH_TOKEN_PATH"] = str(_token_file)

# The model key that seals saved models (shaprl_ray.store.trust): the session's own, so the tests
# never make or read ~/.config/shaprl-ray/model-key; subprocesses inherit it.
if not os.environ.get("SHAPRL_MODEL_KEY_FILE"):
    _key_dir = tempfile.mkdtemp(prefix="shaprl-test-key-")
    atexit.register(shutil.rmtree, _key_dir, True)
    os.environ["SHAPRL_MODEL_KEY_FILE"] = str(Path(_key_dir) / "model-key")

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def session_token() -> str:
    """The token this session's Ray and clients use, by Ray's precedence (RAY_AUTH_TOKEN, then the
    file RAY_AUTH_TOKEN_PATH names; Ray strips the file's surrounding whitespace too)."""
    return os.environ.get("RAY_AUTH_TOKEN") or Path(os.environ["RAY_AUTH_TOKEN_PATH"]).read_text().strip()


def bearer(token: str) -> dict[str, str]:
    """The HTTP header with which Ray's clients send a token."""
    return {"Authorization": f"Bearer {token}"}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def dashboard_up(url: str) -> bool:
    """Whether the dashboard (the job server) at ``url`` answers a request that carries this
    session's token. Only a token-mode head with the same token does: a head with authentication
    off refuses (401) every request that carries a token, a token-mode head with another token
    answers 403."""
    request = urllib.request.Request(f"{url}/api/version", headers=bearer(session_token()))
    try:
        with urllib.request.urlopen(request, timeout=2) as response:
            return response.status == 200
    except OSError:  # refused, not listening yet, or an HTTPError (401, 403)
        return False


#: Requests that a Ray door refused for want of the right token, as (door, credential) pairs; the
#: session's summary counts them (the figure .ci/run's log shows).
REFUSED = pytest.StashKey[list[tuple[str, str]]]()


def pytest_configure(config: pytest.Config) -> None:
    config.stash[REFUSED] = []


def pytest_terminal_summary(terminalreporter: Any, config: pytest.Config) -> None:
    refused = config.stash.get(REFUSED, [])
    if refused:
        doors = ", ".join(f"{door} {n}" for door, n in sorted(Counter(door for door, _ in refused).items()))
        terminalreporter.write_line(f"token authentication: {len(refused)} unauthenticated requests refused ({doors})")


@pytest.fixture
def refused(request: pytest.FixtureRequest) -> Callable[[str, str], None]:
    """``refused(door, credential)``: count one request that a Ray door refused (see :data:`REFUSED`)."""
    return lambda door, credential: request.config.stash[REFUSED].append((door, credential))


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
    """Dashboard URL of a real Ray head with token authentication on: RAY_ADDRESS, one at
    127.0.0.1:8265, or one started here. A head is used only if it answers this session's token
    (:func:`dashboard_up`), so never one with authentication off or someone else's token.

    A head started here runs under ``ray start --block`` in its own process group, which the
    fixture ends at teardown (``ray stop`` would also stop other Ray instances on the machine).
    It inherits this session's RAY_AUTH_MODE=token and token, and its start-up chatter goes to a
    log file, not the terminal.
    """
    env_url = os.environ.get("RAY_ADDRESS", "")
    for url in (env_url, "http://127.0.0.1:8265"):
        if url.startswith("http") and dashboard_up(url):
            yield url
            return
    port, dashboard_port, agent_port, client_port = free_port(), free_port(), free_port(), free_port()
    url = f"http://127.0.0.1:{dashboard_port}"
    # Its own temp dir (short: its sockets' paths must stay under 108 bytes), kept afterwards as
    # /tmp/ray is. Ray gives a job's driver the cluster named in <temp dir>/ray_current_cluster,
    # which every `ray start` on the machine overwrites: in the shared /tmp/ray, a Ray started
    # meanwhile (another session's) would get this head's job drivers, and refuse their token.
    temp_dir = tempfile.mkdtemp(prefix="shaprl-ray-", dir="/tmp")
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
            # and its own Ray Client port, for the same reason (the default is 10001)
            f"--ray-client-server-port={client_port}",
            f"--temp-dir={temp_dir}",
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
