"""Ray's token authentication, tested on: the doors of a real head refuse what lacks the token.

The head is conftest's ``ray_head`` (token mode, as Ray 2.61's ``ray start`` runs by default; the
session's token). A Ray cluster runs whatever reaches one of these doors, so each is tried with no
token and with a wrong one, must refuse before anything runs (the request would have written a
marker file and made a job record; neither appears), and must let the same request through with
the token (so the refusals are the token's doing, not a wrong address):

- the job server (the dashboard's HTTP API, which ``ray job submit`` talks to), by raw HTTP and by
  the ``ray job submit`` CLI;
- the head's job agent (HTTP; the job server hands submissions to it), by raw HTTP;
- the GCS (gRPC), by a driver's ``ray.init(address="IP:PORT")``;
- the Ray Client server, by a driver's ``ray.init("ray://IP:PORT")``.

A client without a token is a Ray client with authentication off (it sends no token, as a Ray
before 2.52 or a hand-written request does); a Ray client in token mode with no token at all gives
up before it sends anything, which tests nothing about the server. Every refusal is counted
(conftest's ``refused``): 10 in all, printed in the session's summary. No test needs a head
with authentication off, so none starts one.

The launcher's side (``cluster.yaml``: what the security group admits, where the dashboard listens,
how ``ray up`` ships the token) is checked with Ray's own launcher code, without AWS.
"""

from __future__ import annotations

import copy
import json
import os
import secrets
import shlex
import subprocess
import sys
import time
import urllib.error
import urllib.request
import uuid
from pathlib import Path
from typing import Any

import pytest
import yaml
from conftest import bearer, session_token

REPO = Path(__file__).resolve().parents[1]
RAY = Path(sys.executable).parent / "ray"
CREDENTIALS = ("none", "wrong")
#: What the dashboard's and the agents' token check answers (ray._private.authentication).
HTTP_REFUSAL = {"none": 401, "wrong": 403}

#: An entrypoint's code: writes its marker, so a job that ran leaves a trace.
MARK = "import pathlib, sys; pathlib.Path(sys.argv[1]).write_text('ran')"
#: A driver that connects to the cluster at argv[1] and has a task there write the marker argv[2].
DRIVER = """
import pathlib, sys
import ray
ray.init(address=sys.argv[1], logging_level="ERROR", log_to_driver=False)
@ray.remote
def mark(path):
    pathlib.Path(path).write_text("ran")
ray.get(mark.remote(sys.argv[2]))
"""
#: A job that reports the head's other doors: its RAY_ADDRESS is the GCS (Ray sets it for every
#: job), and the Ray Client server is the process started with ``--address=<that GCS>``.
DOORS = """
import json, os, pathlib, sys
gcs = os.environ["RAY_ADDRESS"]
client = None
for proc in pathlib.Path("/proc").glob("[0-9]*"):
    try:
        args = (proc / "cmdline").read_bytes().decode().split("\\0")
    except OSError:
        continue
    if "ray.util.client.server" in args and f"--address={gcs}" in args:
        opts = dict(a[2:].split("=", 1) for a in args if a.startswith("--") and "=" in a)
        client = f"ray://{opts['host']}:{opts['port']}"
pathlib.Path(sys.argv[1]).write_text("ran")
print("DOORS", json.dumps({"gcs": gcs, "client": client}))
"""


def client_env(credential: str) -> dict[str, str]:
    """The environment of a Ray client that sends no token, a wrong one, or (``"token"``) the session's."""
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_ADDRESS")}
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    if credential == "none":
        env["RAY_AUTH_MODE"] = "disabled"  # such a client sends no token
    elif credential == "wrong":
        env["RAY_AUTH_TOKEN"] = secrets.token_hex(32)
    else:
        env["RAY_AUTH_TOKEN"] = session_token()
    return env


def headers(credential: str) -> dict[str, str]:
    return {"none": {}, "wrong": bearer(secrets.token_hex(32)), "token": bearer(session_token())}[credential]


def http(url: str, credential: str, body: dict[str, Any] | None = None) -> tuple[int, str]:
    """(status, text) of a GET, or a POST of ``body`` as JSON, to ``url`` with CREDENTIAL's header."""
    data = json.dumps(body).encode() if body is not None else None
    request = urllib.request.Request(
        url, data=data, headers={"Content-Type": "application/json", **headers(credential)}
    )
    try:
        with urllib.request.urlopen(request, timeout=30) as response:
            return response.status, response.read().decode()
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode()


def job_submit(url: str, credential: str, submission_id: str, *entrypoint: str) -> subprocess.CompletedProcess:
    """``ray job submit`` (waits for the job, prints its logs) as a client with CREDENTIAL."""
    command = [str(RAY), "job", "submit", "--address", url, "--submission-id", submission_id, "--", *entrypoint]
    return subprocess.run(command, capture_output=True, text=True, timeout=180, env=client_env(credential))


def job_ids(url: str) -> set[str]:
    """Submission ids of every job the head has a record of (asked with the token)."""
    status, text = http(f"{url}/api/jobs/", "token")
    assert status == 200, text
    return {job["submission_id"] for job in json.loads(text)}


def new_id(what: str) -> str:
    return f"shaprl-auth-{what}-{uuid.uuid4().hex[:8]}"


@pytest.fixture(scope="module")
def doors(ray_head: str, tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """The head's doors besides the job server, from a job submitted with the token (which must run)
    and the dashboard's node table: ``gcs`` (IP:PORT), ``client`` (ray://IP:PORT), ``agent`` (URL)."""
    marker = tmp_path_factory.mktemp("doors") / "ran"
    proc = job_submit(ray_head, "token", new_id("doors"), sys.executable, "-c", DOORS, str(marker))
    assert proc.returncode == 0 and marker.read_text() == "ran", proc.stdout[-2000:] + proc.stderr[-2000:]
    found = json.loads(next(line for line in proc.stdout.splitlines() if line.startswith("DOORS ")).split(" ", 1)[1])
    assert found["client"], "the head runs no Ray Client server"
    status, text = http(f"{ray_head}/nodes?view=summary", "token")
    assert status == 200, text
    head = next(n["raylet"] for n in json.loads(text)["data"]["summary"] if n["raylet"]["isHeadNode"])
    return {**found, "agent": f"http://{head['nodeManagerAddress']}:{head['dashboardAgentListenPort']}"}


@pytest.mark.slow
def test_job_server_runs_a_submission_with_the_token_and_refuses_one_without(ray_head, tmp_path, refused) -> None:
    markers: dict[str, Path] = {}
    for credential in CREDENTIALS:
        # The raw request a hand-written client would make: the whole submission in one POST.
        sid = new_id(f"http-{credential}")
        markers[sid] = tmp_path / sid
        entrypoint = shlex.join([sys.executable, "-c", MARK, str(markers[sid])])
        status, text = http(f"{ray_head}/api/jobs/", credential, {"entrypoint": entrypoint, "submission_id": sid})
        assert status == HTTP_REFUSAL[credential], text
        refused("job server", credential)
        # Ray's own CLI: its first request (the version check) is refused, and it stops there.
        sid = new_id(f"cli-{credential}")
        markers[sid] = tmp_path / sid
        proc = job_submit(ray_head, credential, sid, sys.executable, "-c", MARK, str(markers[sid]))
        assert proc.returncode == 1 and "ray.exceptions.AuthenticationError" in proc.stderr, proc.stderr[-2000:]
        refused("job server", credential)
    allowed = new_id("cli-token")
    proc = job_submit(ray_head, "token", allowed, sys.executable, "-c", MARK, str(tmp_path / allowed))
    assert proc.returncode == 0 and (tmp_path / allowed).read_text() == "ran", proc.stderr[-2000:]
    # Nothing of the refused ones ran: the head has no record of them, and no marker appeared.
    ids = job_ids(ray_head)
    assert allowed in ids and not ids & set(markers)
    assert not [sid for sid, marker in markers.items() if marker.exists()]


@pytest.mark.slow
def test_job_agent_refuses_submissions_without_the_token(ray_head, doors, tmp_path, refused) -> None:
    def submit(credential: str) -> tuple[str, int, str]:
        sid = new_id(f"agent-{credential}")
        entrypoint = shlex.join([sys.executable, "-c", MARK, str(tmp_path / sid)])
        status, text = http(
            f"{doors['agent']}/api/job_agent/jobs/", credential, {"entrypoint": entrypoint, "submission_id": sid}
        )
        return sid, status, text

    refused_ids = []
    for credential in CREDENTIALS:
        sid, status, text = submit(credential)
        assert status == HTTP_REFUSAL[credential], text
        refused("job agent", credential)
        refused_ids.append(sid)
    allowed, status, text = submit("token")
    assert status == 200 and json.loads(text)["submission_id"] == allowed, text
    from ray.job_submission import JobStatus, JobSubmissionClient

    client = JobSubmissionClient(ray_head)  # sends the session's token
    assert (
        wait_for(lambda: client.get_job_status(allowed).is_terminal())
        and client.get_job_status(allowed) == JobStatus.SUCCEEDED
    )
    assert (tmp_path / allowed).read_text() == "ran"
    assert not job_ids(ray_head) & set(refused_ids)
    assert not [sid for sid in refused_ids if (tmp_path / sid).exists()]


@pytest.mark.slow
@pytest.mark.parametrize("door", ["gcs", "client"])
def test_drivers_without_the_token_are_refused_before_any_task_runs(doors, door, tmp_path, refused) -> None:
    name = {"gcs": "GCS", "client": "Ray Client"}[door]
    for credential in (*CREDENTIALS, "token"):
        marker = tmp_path / credential
        proc = subprocess.run(
            [sys.executable, "-c", DRIVER, doors[door], str(marker)],
            capture_output=True,
            text=True,
            timeout=120,
            env=client_env(credential),
        )
        if credential == "token" and door == "client" and "Initialization failure from server" in proc.stderr:
            # Past the token check (a refused client fails at its first call, get_cluster_info), the
            # proxy starts a server of this client's own, and that start can fail on a loaded machine
            # (seen twice in 12 runs under a load of 15 to 30 on 2 cores): the door did open.
            assert "AuthenticationError" not in proc.stderr and not marker.exists(), proc.stderr[-2000:]
        elif credential == "token":
            assert proc.returncode == 0 and marker.read_text() == "ran", proc.stderr[-2000:]
        else:
            assert proc.returncode == 1 and "ray.exceptions.AuthenticationError" in proc.stderr, proc.stderr[-2000:]
            assert not marker.exists()
            refused(name, credential)


def wait_for(done: Any, timeout: float = 120) -> bool:
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.5)
    return True


# --- the cluster's doors, as Ray's launcher makes them from cluster.yaml ----------------------------


@pytest.fixture
def config() -> dict[str, Any]:
    return yaml.safe_load((REPO / "cluster.yaml").read_text())


def ray_security_group_rules() -> Any:
    """Ray's ``_create_default_inbound_rules(sgids, extra)``: the rules ``ray up`` authorizes on the
    security group it creates. Compiled from Ray's own source (its module imports boto3, which the
    project does not depend on; these three functions need only itertools)."""
    import ast
    import itertools

    import ray.autoscaler

    source = Path(ray.autoscaler.__file__).parent / "_private" / "aws" / "config.py"
    names = {
        "_create_default_inbound_rules",
        "_create_default_intracluster_inbound_rules",
        "_create_default_ssh_inbound_rules",
    }
    functions: list[ast.stmt] = [
        n for n in ast.parse(source.read_text()).body if isinstance(n, ast.FunctionDef) and n.name in names
    ]
    assert {f.name for f in functions if isinstance(f, ast.FunctionDef)} == names, (
        f"Ray {source} no longer defines {names}"
    )
    namespace: dict[str, Any] = {"itertools": itertools}
    exec(compile(ast.Module(body=functions, type_ignores=[]), str(source), "exec"), namespace)
    return namespace["_create_default_inbound_rules"]


def test_security_group_admits_only_ssh_from_outside_the_cluster(config) -> None:
    # No node type names its own group, so `ray up` creates one and authorizes Ray's default
    # rules plus provider.security_group.IpPermissions on it.
    assert all("SecurityGroupIds" not in t["node_config"] for t in config["available_node_types"].values())
    extra = config["provider"].get("security_group", {}).get("IpPermissions", [])
    rules = ray_security_group_rules()({"sg-cluster"}, extra)
    from_outside = [r for r in rules if r.get("IpRanges") or r.get("Ipv6Ranges") or r.get("PrefixListIds")]
    assert [(r["IpProtocol"], r["FromPort"], r["ToPort"]) for r in from_outside] == [("tcp", 22, 22)]
    inside = [r for r in rules if r not in from_outside]
    assert inside and all(pair["GroupId"] == "sg-cluster" for r in inside for pair in r["UserIdGroupPairs"])


def test_dashboard_listens_on_the_heads_loopback_only(config) -> None:
    from ray.scripts.scripts import start as ray_start

    starts = [shlex.split(part) for cmd in config["head_start_ray_commands"] for part in cmd.split(";")]
    (args,) = [a[2:] for a in starts if a[:2] == ["ray", "start"]]
    params = ray_start.make_context("start", args).params
    # The `ray dashboard` tunnel forwards to localhost on the head, and the container shares the
    # host's network (the launcher runs it with --net=host): loopback is all it needs.
    assert params["dashboard_host"] == "127.0.0.1"


def test_ray_up_ships_the_local_token_and_starts_every_node_in_token_mode(config) -> None:
    # `ray up` sets RAY_AUTH_MODE=<auth_mode> in every node's start commands, and ships the
    # token of the machine it runs on (RAY_AUTH_TOKEN, RAY_AUTH_TOKEN_PATH or ~/.ray/auth_token,
    # made if none exists) as a file mount at ~/.ray/auth_token, where `ray start` finds it.
    from ray.autoscaler._private.commands import _add_auth_token_file_mount

    assert config["auth_mode"] == "token"
    assert "~/.ray/auth_token" not in config["file_mounts"]  # no token in the repository
    shipped = copy.deepcopy(config)
    token_file, digest = _add_auth_token_file_mount(shipped, keep_cluster_auth_token=False)
    try:
        source = Path(shipped["file_mounts"]["~/.ray/auth_token"])
        assert digest and source.read_text().strip() == session_token()  # this machine's token
        assert source.stat().st_mode & 0o077 == 0  # and the head's copy keeps its mode
    finally:
        if token_file is not None:  # a RAY_AUTH_TOKEN value, written to a temporary file
            token_file.close()
