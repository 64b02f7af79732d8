"""The sweep on a real multi-node Ray cluster on one machine: a head with no CPUs (as cluster.yaml's)
and 1-CPU worker nodes (``ray.cluster_utils.Cluster``: each node its own raylet and object store),
driven by ``shaprl sweep --address`` in its own process, as a job's driver would be.

- trials run on both workers; a worker killed without warning mid-sweep and a fresh one added
  lose nothing (every planned row once, all ok, the killed trial started again), and a second
  driver on the same folder is refused while the first runs;
- a worker that cannot see ``--out`` (its own mount of the folder, made with ``unshare``) stops
  the sweep when it joins late, and makes it refuse before training when it is there up front;
- a study with ``resources.gpu`` on a node where torch has no CUDA is refused before training.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from shaprl_ray.store.results import ATTEMPTS_DIR, RESULTS_DIR, ResultStore, read_results

pytestmark = pytest.mark.slow

RAY = Path(sys.executable).parent / "ray"
# A dead node is declared dead within about 2 s of its raylet's death (Ray's default takes 30 s and
# more), so Tune learns of it and retries its trial within the test's time.
HEALTH = {
    "health_check_initial_delay_ms": 0,
    "health_check_period_ms": 500,
    "health_check_timeout_ms": 1000,
    "health_check_failure_threshold": 3,
}
WORKER: dict[str, Any] = {"num_cpus": 1, "object_store_memory": 80 << 20}
# Long enough that a trial is still running when the test acts, short enough for a 2-core machine.
STUDY = {
    "preset": "smoke",
    "algorithms": ["PPO"],
    "tasks": ["InvertedPendulum", "Hopper"],
    "directions": ["mj2pb"],
    "train_steps": 2048,
    "eval_episodes": 2,
}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def make_cluster() -> Iterator[Callable[..., Any]]:
    """``make_cluster(workers=2)``: a head with 0 CPUs and ``workers`` 1-CPU worker nodes."""
    from ray.cluster_utils import Cluster

    made = []

    def make(workers: int = 2) -> Any:
        # Token authentication off for this test cluster: every node, this process and the drivers
        # it starts are one user's processes on this machine, and token mode would create a token
        # in the user's home (~/.ray). Cluster sets RAY_AUTH_MODE=disabled in this process for the
        # cluster's life, so the drivers started below inherit it.
        cluster = Cluster(
            initialize_head=True,
            enable_token_auth=False,
            head_node_args={
                "num_cpus": 0,
                "_system_config": HEALTH,
                "include_dashboard": False,
                "gcs_server_port": free_port(),
                "dashboard_agent_listen_port": free_port(),
            },
        )
        made.append(cluster)
        for _ in range(workers):
            cluster.add_node(**WORKER)
        cluster.wait_for_nodes()
        return cluster

    yield make
    for cluster in made:
        cluster.shutdown()


def driver_env() -> dict[str, str]:
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("RAY_ADDRESS", None)  # CI's head: this test's drivers attach to the test cluster
    return env


def sweep_command(study: Path, out: Path, address: str) -> list[str]:
    command = [sys.executable, "-m", "shaprl_ray", "sweep", "--study", str(study), "--out", str(out)]
    return [*command, "--address", address, "--progress", "log"]


def start_sweep(study: Path, out: Path, address: str) -> subprocess.Popen:
    return subprocess.Popen(
        sweep_command(study, out, address),
        env=driver_env(),
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )


def run_sweep(study: Path, out: Path, address: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(
        sweep_command(study, out, address), env=driver_env(), capture_output=True, text=True, timeout=timeout
    )


def wait_until(condition: Callable[[], Any], timeout: float, what: str, driver: subprocess.Popen | None = None) -> Any:
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if driver is not None and driver.poll() is not None:
            out, err = driver.communicate()
            pytest.fail(f"the sweep ended (exit {driver.returncode}) before {what}:\n{out[-2000:]}\n{err[-3000:]}")
        if time.monotonic() > deadline:
            pytest.fail(f"not within {timeout:.0f} s: {what}")
        time.sleep(0.2)


def rows(out: Path) -> list[Path]:
    return sorted((out / RESULTS_DIR).glob("*.parquet"))


def attempts_on(out: Path, node_id: str) -> set[str]:
    """Trials that started on ``node_id`` (the attempt records the sweep keeps in the folder)."""
    found = set()
    for path in (out / ATTEMPTS_DIR).glob("*/*.json"):
        try:
            if json.loads(path.read_text())["node_id"] == node_id:
                found.add(path.parent.name)
        except (OSError, ValueError):
            continue  # being written
    return found


def finish(driver: subprocess.Popen, timeout: float) -> tuple[str, str]:
    try:
        return driver.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(driver.pid, signal.SIGKILL)
        out, err = driver.communicate()
        pytest.fail(f"the sweep did not end within {timeout:.0f} s:\n{out[-2000:]}\n{err[-3000:]}")


def test_a_worker_killed_mid_sweep_loses_nothing(make_cluster, write_study, tmp_path) -> None:
    cluster = make_cluster(workers=2)
    a, b = sorted(cluster.worker_nodes, key=lambda n: n.node_id)
    study = write_study("kill.toml", **STUDY, configs=4)  # 8 trials on 2 slots
    out = tmp_path / "out"
    driver = start_sweep(study, out, cluster.address)

    def running_on_b_after_one_done() -> set[str]:
        started, done = attempts_on(out, b.node_id), {p.stem for p in rows(out)}
        return started - done if started & done else set()

    # A second driver on the same folder is refused while the first one runs. (Before the victim is
    # chosen: on a loaded machine the refusal takes long enough for the victim to finish.)
    wait_until(lambda: attempts_on(out, b.node_id), 240, "node b starts a trial", driver)
    second = run_sweep(study, out, cluster.address, timeout=120)
    assert second.returncode == 2, second.stderr[-3000:]
    assert "another driver of this cluster is running this folder" in second.stderr.splitlines()[-1]
    # b has finished a trial and runs the next one, which has no row yet: the one the kill cuts off.
    running = wait_until(running_on_b_after_one_done, 240, "node b finishes a trial and starts another", driver)
    victim = sorted(running)[0]
    cluster.remove_node(b, allow_graceful=False)  # SIGKILL its raylet and workers: the instance is gone
    c = cluster.add_node(**WORKER)  # the autoscaler's replacement
    stdout, stderr = finish(driver, 300)
    assert driver.returncode == 0, stdout[-2000:] + stderr[-3000:]

    plan, frame = ResultStore(out).read_plan(), read_results(out)
    assert sorted(frame.trial_id) == sorted(plan.trial_id) and frame.trial_id.is_unique  # none lost, none twice
    assert (frame.status == "ok").all(), frame.error.dropna().tolist()  # the kill was retried, not recorded
    assert set(frame.node_id) <= {a.node_id, b.node_id, c.node_id} and frame.node_id.nunique() >= 2
    cut = frame.set_index("trial_id").loc[victim]
    assert cut.attempts >= 2 and cut.node_id != b.node_id  # started again, elsewhere
    assert not list((out / RESULTS_DIR).glob(".*.tmp"))  # no torn write is left
    assert not [p for p in out.iterdir() if p.name.startswith((".storage-", ".lock"))]  # released
    rerun = run_sweep(study, out, cluster.address)
    assert rerun.returncode == 0 and "8/8 trials have a row (8 ok" in rerun.stdout, rerun.stderr[-3000:]
    assert "this run trained 0 " in rerun.stdout


def start_node_with_its_own_disk(address: str, folder: Path) -> subprocess.Popen:
    """A worker node (``ray start --block``) in its own mount namespace, where ``folder`` is a
    fresh, empty tmpfs: the node's own disk at the path the driver writes to."""
    mount = f'mount -t tmpfs tmpfs "{folder}" && exec "$0" "$@"'
    # each port its own: the other nodes of this machine hold theirs
    ports = ["dashboard-agent-listen-port", "dashboard-agent-grpc-port"]
    ports += ["metrics-export-port", "runtime-env-agent-port"]
    command = ["unshare", "-rm", "sh", "-c", mount, str(RAY), "start", f"--address={address}", "--num-cpus=1"]
    command += ["--block", "--disable-usage-stats", f"--object-store-memory={80 << 20}"]
    command += [f"--{name}={free_port()}" for name in ports]
    log = open(folder.parent / "private-node.log", "w")  # noqa: SIM115  # open for the node's life
    return subprocess.Popen(command, env=driver_env(), stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def stop(process: subprocess.Popen) -> None:
    for sig, wait in ((signal.SIGTERM, 20), (signal.SIGKILL, 10)):
        try:
            os.killpg(process.pid, sig)
            process.wait(timeout=wait)
            return
        except (ProcessLookupError, subprocess.TimeoutExpired):
            continue


def node_ids(cluster: Any) -> set[str]:
    return {n["NodeID"] for n in cluster.global_state.node_table() if n["Alive"]}


@pytest.mark.skipif(
    subprocess.run(["unshare", "-rm", "true"], capture_output=True).returncode != 0,
    reason="no user and mount namespaces here (unshare -rm)",
)
def test_a_node_that_cannot_see_out_trains_nothing(make_cluster, write_study, tmp_path) -> None:
    cluster = make_cluster(workers=1)  # one slot: a node that joins gets the next trial
    (a,) = cluster.worker_nodes
    shared = tmp_path / "shared"
    shared.mkdir()
    out = shared / "out"
    # SAC trials, longer than a Ray worker takes to start: Tune (reusing actors) gives a new node a
    # trial only if its actor is up before a running trial ends and frees its own.
    sac = {**STUDY, "algorithms": ["SAC"], "tasks": ["InvertedPendulum"], "train_steps": 1024}
    study = write_study("private.toml", **sac, configs=6)
    before = node_ids(cluster)
    driver = start_sweep(study, out, cluster.address)
    wait_until(lambda: list((out / ATTEMPTS_DIR).glob("*/*.json")), 180, "the first trial starts", driver)
    private = start_node_with_its_own_disk(cluster.address, shared)  # after the up-front check
    try:
        # Joined after the up-front check: its first trial finds no marker, trains nothing, and
        # the run stops, naming the node.
        wait_until(lambda: len(node_ids(cluster)) > len(before), 60, "the private node joins")
        (u,) = node_ids(cluster) - before
        stdout, stderr = finish(driver, 180)
        assert driver.returncode == 2, stdout[-3000:] + stderr[-3000:]
        last = stderr.strip().splitlines()[-1]
        assert last.startswith(f"shaprl sweep: error: --out {out} is not visible on node(s) ")
        assert f"(node {u[:12]})" in last and "joined during the run" in last
        done = ResultStore(out).inventory()  # the run was stopped: maybe no row yet
        assert done.num_rows < 6 and set(done.column("status").to_pylist()) <= {"ok"}
        assert set(done.column("node_id").to_pylist()) <= {a.node_id}  # only node a trained
        assert not attempts_on(out, u)  # nothing started there
        kept = {p.name: p.stat().st_mtime_ns for p in rows(out)}
        started = ResultStore(out).attempt_counts()
        # With the node there up front, the sweep refuses before it trains anything.
        refused = run_sweep(study, out, cluster.address)
        last = refused.stderr.strip().splitlines()[-1]
        assert refused.returncode == 2, refused.stderr[-3000:]
        assert "is not visible on node(s) " in last and f"(node {u[:12]})" in last and a.node_id[:12] not in last
        assert last.endswith("nothing was trained")
        assert {p.name: p.stat().st_mtime_ns for p in rows(out)} == kept
        assert ResultStore(out).attempt_counts() == started  # not a single trial started
        assert not [p for p in out.iterdir() if p.name.startswith(".storage-")]  # the marker is gone again
    finally:
        stop(private)


def test_a_gpu_study_is_refused_where_torch_has_no_cuda(make_cluster, write_study, tmp_path) -> None:
    cluster = make_cluster(workers=0)
    cluster.add_node(num_cpus=1, num_gpus=1, object_store_memory=80 << 20)  # Ray says GPU; torch is a CPU build
    study = write_study("gpu.toml", **STUDY, configs=1, resources={"cpu": 1, "gpu": 1})
    out = tmp_path / "out"
    proc = run_sweep(study, out, cluster.address, timeout=180)
    last = proc.stderr.strip().splitlines()[-1]
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert re.fullmatch(r"shaprl sweep: error: resources\.gpu = 1: on node \S+, a CPU build of torch \(.+\) .*", last)
    assert "does not see CUDA" in last
    assert not rows(out) and not (out / ATTEMPTS_DIR).exists()  # nothing trained
