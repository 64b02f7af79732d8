"""The cluster a sweep runs on: the Ray connection, and the checks made before any trial trains.

- **Shared storage.** Trials write their rows from whichever node runs them. A local ``out`` is
  used only if every node sees it: the driver writes a marker with a nonce, a zero-CPU probe
  pinned to each node reads it back (:func:`check_shared_storage`), and a node that joins later
  checks it before its first trial (the sweep's trainable), which then reports :data:`UNSHARED`
  and :class:`UnsharedNodeStopper` ends the run. Either way one line names the nodes.
- **CUDA** (:func:`check_cuda`): with ``resources.gpu > 0``, torch must see a GPU where a trial runs.
- **The connection** (:func:`connect_ray`): an embedded local Ray or a cluster's; Ray Client with
  a local ``out`` is refused (:func:`refuse_client_mode`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import socket
import sys
import tempfile
from collections.abc import Iterator, Mapping
from typing import Any

import ray
from ray import tune
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from shaprl_ray.errors import StudyError
from shaprl_ray.store.results import ResultStore, is_uri
from shaprl_ray.study.study import Resources

logger = logging.getLogger(__name__)

#: How long the up-front probes wait, seconds: a node's first task starts a Ray worker process,
#: which took 61 s on a 2-core machine at load 25 (several Ray instances starting workers at once).
PROBE_TIMEOUT_S = 300.0
#: Ray's native code logs INFO lines (such as its notice that it generated an authentication
#: token) straight to the driver's stderr while it starts; :func:`connect_ray` keeps them off it.
_NATIVE_INFO = re.compile(r"^\[\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} I \d+ \d+\] ")
#: A trial's report when its node cannot see ``out``: it trained nothing, and the run stops.
UNSHARED = "unshared"


def refuse_client_mode(address: str | None, location: str) -> None:
    """Ray Client (``ray://``) runs Tune's driver side on the head, not here: its callbacks would
    write where this process cannot see, so a local ``out`` (``location``) is refused."""
    if address and address.startswith("ray://") and not is_uri(location):
        raise StudyError(
            f"--address {address}: in Ray Client mode Tune runs on the head, not here, so a local --out "
            f"({location}) would be read and written in two places; submit a Ray job instead "
            "(jobs/sweep.py), or give a URI --out"
        )


def _sees(location: str, marker: str) -> tuple[bool, str]:
    """The probe: whether this node sees ``marker`` in ``location``, and the node's host name."""
    return ResultStore(location).sees_marker(marker), socket.gethostname()


def check_shared_storage(store: ResultStore, resources: Resources, timeout_s: float = PROBE_TIMEOUT_S) -> str:
    """Check that every node that can run a trial sees ``store``'s folder; return the marker's name.

    The driver writes a marker with a nonce; a zero-CPU task pinned to each alive node with room
    for a trial reads it back. A node with a disk of its own (a
    local ``out`` without a shared file system) does not see it: :class:`StudyError` names every
    such node, and the marker is removed. Nodes that join later check the marker before their
    first trial (the sweep's trainable). Object storage (a URI) is checked the same way, which also
    catches a node without credentials for it.
    """
    marker = store.write_marker()
    # The driver's own node is probed too: on one host with several nodes (or a driver attached
    # to a node with a mount of its own) the driver's view proves nothing about the node's.
    nodes = [
        n
        for n in ray.nodes()
        if n["Alive"]
        and n["Resources"].get("CPU", 0) >= resources.cpu
        and n["Resources"].get("GPU", 0) >= resources.gpu
    ]
    probe = ray.remote(num_cpus=0, max_retries=0)(_sees)
    refs = {
        n["NodeID"]: probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote(
            store.location, marker
        )
        for n in nodes
    }
    blind: dict[str, str] = {}
    for node in nodes:
        try:
            seen, host = ray.get(refs[node["NodeID"]], timeout=timeout_s)
        except Exception as exc:  # a node that cannot even run the probe cannot be trusted with rows
            seen, host = False, f"{node['NodeManagerHostname']}, unreachable: {type(exc).__name__}"
        if not seen:
            blind[node["NodeID"]] = host
    if blind:
        store.remove_marker(marker)
        raise StudyError(not_visible_message(store, blind, "nothing was trained"))
    return marker


def not_visible_message(store: ResultStore, nodes: Mapping[str, str], then: str) -> str:
    """The one line naming the ``nodes`` (node id -> host name) that cannot see ``store``'s folder,
    ending with ``then`` (what became of the run)."""
    named = ", ".join(f"{host} (node {node_id[:12]})" for node_id, host in sorted(nodes.items(), key=lambda kv: kv[1]))
    return (
        f"--out {store.location} is not visible on node(s) {named}: every node that trains must see it "
        f"(a shared file system mounted at the same path, or a URI such as s3://bucket/study); {then}"
    )


class UnsharedNodeStopper(tune.Stopper):
    """The run's Tune stopper: it stops the whole run as soon as a trial reports :data:`UNSHARED`
    (its node, one that joined after the up-front storage check, cannot see ``out``)."""

    def __init__(self) -> None:
        self.unshared: dict[str, str] = {}
        """Node id -> host name of every node that reported it cannot see ``out``."""

    def __call__(self, trial_id: str, result: dict[str, Any]) -> bool:
        if result.get("status") == UNSHARED:
            self.unshared[result["node_id"]] = result["hostname"]
        return False

    def stop_all(self) -> bool:
        return bool(self.unshared)


def _cuda_probe() -> dict[str, Any]:
    import torch

    return {
        "cuda": torch.cuda.is_available(),
        "torch": torch.__version__,
        "torch_cuda": torch.version.cuda,
        "devices": torch.cuda.device_count(),
        "host": socket.gethostname(),
    }


def check_cuda(gpu: float, wait_s: float) -> dict[str, Any]:
    """Check, before any trial, that torch sees CUDA on a node where a trial holding ``gpu`` GPUs runs.

    A task holding the trial's GPUs asks torch there. It raises :class:`StudyError` when no node
    with a GPU takes it within ``wait_s`` seconds (the cluster has none and cannot launch one),
    or when torch there does not see CUDA (a CPU build of torch, as the CPU image has, or no
    driver). Returns what torch said.
    """
    probe = ray.remote(num_cpus=0, num_gpus=gpu, max_retries=0)(_cuda_probe)
    if not ray.cluster_resources().get("GPU"):
        logger.warning("no GPU in the cluster yet; waiting up to %.0f s for a node with one", wait_s)
    ref = probe.remote()
    try:
        info = ray.get(ref, timeout=wait_s)
    except ray.exceptions.GetTimeoutError:
        ray.cancel(ref, force=True)
        raise StudyError(
            f"resources.gpu = {gpu:g}: no node with a GPU took a task within {wait_s:.0f} s; the cluster has "
            "none and launched none (cluster.yaml's gpu_worker type, or the RayJob's GPU group)"
        ) from None
    if not info["cuda"]:
        build = f"a CPU build of torch ({info['torch']})" if not info["torch_cuda"] else f"torch {info['torch']}"
        raise StudyError(
            f"resources.gpu = {gpu:g}: on node {info['host']}, {build} does not see CUDA; run the CUDA "
            "image there (cluster.yaml's gpu_worker type) or set resources.gpu = 0"
        )
    return info


def connect_ray(address: str | None, quiet: bool) -> bool:
    """Connect to Ray; True if this call started it (and should shut it down).

    :param address: a cluster to attach to; None starts an embedded local Ray
    :param quiet: keep the workers' output off the driver's terminal (a progress bar owns it)
    """
    if ray.is_initialized():
        if address and address != "auto":
            context = ray.get_runtime_context()
            if address.removeprefix("ray://").split(":")[0] not in context.gcs_address:
                logger.warning("Ray is already connected to %s; not to --address %s", context.gcs_address, address)
        return False
    with _without_rays_native_info():
        if address:
            try:
                ray.init(address=address, logging_level=logging.WARNING)
            except ConnectionError as exc:
                reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise StudyError(f"--address {address}: no Ray cluster reachable ({reason})") from None
        else:
            # "local": never attach to some other Ray that happens to run on this machine.
            # A free dashboard port leaves 8265 to a `ray start` head (jobs go there, not here).
            ray.init(
                address="local",
                include_dashboard=False,
                dashboard_port=free_port(),
                logging_level=logging.WARNING,
                log_to_driver=not quiet,
            )
    return True


@contextlib.contextmanager
def _without_rays_native_info() -> Iterator[None]:
    """Hold this process's stderr (file descriptor 2) in a file while Ray starts, then pass on all
    but Ray's native INFO lines: they come from C++ before any log level applies (setting
    ``RAY_BACKEND_LOG_LEVEL`` only adds a line saying so)."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            held.seek(0)
            lines = held.read().decode(errors="replace").splitlines(True)
            kept = [line for line in lines if not _NATIVE_INFO.match(line)]
            if kept:
                sys.stderr.write("".join(kept))
                sys.stderr.flush()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]
