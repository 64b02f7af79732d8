"""One driver per output folder: the folder's lock, held for the whole of a sweep."""

from __future__ import annotations

import _thread
import contextlib
import hashlib
import logging
import os
import signal
import socket
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import ray
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from shaprl_ray.errors import StudyError
from shaprl_ray.store.lease import LOCK_TTL_S, Lease
from shaprl_ray.store.results import ResultStore
from shaprl_ray.study.study import Resources
from shaprl_ray.training.cluster import PROBE_TIMEOUT_S, check_shared_storage

logger = logging.getLogger(__name__)


@ray.remote(num_cpus=0, max_restarts=0)
class _FolderHolder:
    """The named actor that says, cluster-wide, which driver runs a folder; it dies with its driver."""

    def __init__(self, holder: dict[str, Any]) -> None:
        self.holder = holder

    def who(self) -> dict[str, Any]:
        return self.holder


class FolderLock:
    """One driver per output folder.

    Two holds, because drivers meet in two ways. Drivers of one cluster meet at a named actor
    (``shaprl-lock-<hash of the folder>`` in namespace ``shaprl``), created by the driver and
    pinned to its node: a second driver's creation fails while it lives, and Ray ends it with its
    driver, so a killed driver's folder is free as soon as Ray notices. Drivers of different
    clusters (a laptop's embedded Ray, another head, a resubmitted RayJob on a fresh cluster) meet
    at the folder's lease (:meth:`~shaprl_ray.store.results.ResultStore.acquire_lock`), which a
    thread renews; a lease whose holder is seen dead (its ``flock`` on this machine's kernel is
    free, or its actor on this cluster is gone) is taken over at once, any other only once it
    expires. A driver that finds its lease taken over at a renewal stops its run at once.

    The actor is not detached on purpose: a detached one would outlive a killed driver and hold
    the folder until someone removed it by hand.
    """

    def __init__(self, store: ResultStore, ttl_s: float = LOCK_TTL_S) -> None:
        self.store, self.ttl_s = store, ttl_s
        self.name = "shaprl-lock-" + hashlib.sha1(store.location.encode()).hexdigest()[:16]
        self.actor: Any = None
        self.lease: Lease | None = None
        self.lost: StudyError | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _holder(self) -> dict[str, Any]:
        holder: dict[str, Any] = {"host": socket.gethostname(), "pid": os.getpid()}
        if ray.is_initialized():
            context = ray.get_runtime_context()
            holder.update(cluster=context.gcs_address, job=context.get_job_id())
        return holder

    def _alive(self, lease: Mapping[str, Any]) -> bool | None:
        """False where the holder of ``lease`` is a driver of this cluster that is gone (this
        driver holds the cluster's actor); None otherwise: the store judges by the holder's
        ``flock`` and renewals, never by a host name and PID, which a container shares or reuses."""
        if self.actor is not None and lease.get("cluster") == ray.get_runtime_context().gcs_address:
            return False
        return None

    def acquire(self) -> FolderLock:
        holder = self._holder()
        if ray.is_initialized():
            self.actor = self._claim_actor(holder)
        try:
            self.lease = self.store.acquire_lock(holder, alive=self._alive, ttl_s=self.ttl_s)
        except BaseException:
            self._end_actor()
            raise
        self._thread = threading.Thread(target=self._renew, name="shaprl-lease", daemon=True)
        self._thread.start()
        return self

    def _claim_actor(self, holder: dict[str, Any], patience_s: float = 30.0) -> Any:
        """Create the folder's named actor. A name that is taken by an actor that answers means a
        live driver: refused at once. One that does not answer is a dead driver's, which Ray
        removes a moment after it notices the death: try again for up to ``patience_s`` seconds."""
        strategy = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
        deadline = time.monotonic() + patience_s
        while True:
            try:
                actor = _FolderHolder.options(  # type: ignore[attr-defined]
                    name=self.name, namespace="shaprl", scheduling_strategy=strategy
                ).remote(holder)
                ray.get(actor.who.remote(), timeout=PROBE_TIMEOUT_S)
                return actor
            except (ValueError, ray.exceptions.RayActorError):  # the name is taken (or was, a moment ago)
                pass
            try:
                other: Any = ray.get(ray.get_actor(self.name, namespace="shaprl").who.remote(), timeout=5)
            except Exception:  # gone, or going: its driver died
                if time.monotonic() > deadline:
                    raise StudyError(
                        f"{self.store.location}: the lock actor {self.name} of a dead driver is still registered "
                        f"after {patience_s:.0f} s; try again in a minute"
                    ) from None
                time.sleep(1.0)
                continue
            who = ", ".join(f"{k} {other[k]}" for k in ("host", "pid", "job") if other.get(k))
            raise StudyError(f"{self.store.location}: another driver of this cluster is running this folder ({who})")

    def _renew(self) -> None:
        while not self._stop.wait(self.ttl_s / 4):
            try:
                assert self.lease is not None
                self.lease.renew()
            except StudyError as exc:
                self.lost = exc
                logger.error("%s", exc)
                # Stop the run now, not when Tune's fit() returns: Tune ends its trials on SIGINT,
                # and a loop of the driver's own gets a KeyboardInterrupt (hold_folder raises the loss).
                if not self._stop.is_set():
                    _thread.interrupt_main(signal.SIGINT)
                return
            except OSError as exc:  # a storage hiccup: the lease lives on until the next try
                logger.warning("%s: could not renew the lease: %s", self.store.location, exc)

    def _end_actor(self) -> None:
        if self.actor is not None and ray.is_initialized():
            with contextlib.suppress(Exception):
                ray.kill(self.actor)
        self.actor = None

    def release(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self.lease is not None:
            with contextlib.suppress(OSError):
                self.lease.release()
        self._end_actor()


@dataclass(frozen=True)
class Hold:
    """A driver's hold on its folder (:func:`hold_folder`), what its trials carry to check it."""

    token: str
    """The folder lease's token: a trial writes only while ``.lock`` holds it
    (:meth:`~shaprl_ray.store.results.ResultStore.check_lease`)."""
    marker: str | None = None
    """The run's storage marker; None where there was no storage check."""


_HELD: dict[str, Hold] = {}


@contextlib.contextmanager
def hold_folder(
    store: ResultStore, resources: Resources, *, embedded: bool, ttl_s: float = LOCK_TTL_S
) -> Iterator[Hold]:
    """Hold ``store``'s folder for this driver: its :class:`FolderLock` and, on a cluster, a checked
    storage marker (:func:`~shaprl_ray.training.cluster.check_shared_storage`), yielded with the
    lease's token for the trials to check. Re-entrant: :func:`~shaprl_ray.training.sweep.sweep`
    holds the folder, and its :func:`~shaprl_ray.training.sweep.run_plan` reuses the hold.

    A driver whose lease is taken over stops at once: its trials' writes are refused, its run is
    interrupted, and this raises the :class:`StudyError` that says so.

    :param embedded: Ray is the single-node Ray this process started: no storage check
    :param ttl_s: the lease's life without renewal, seconds (renewed every quarter of it)
    """
    if store.location in _HELD:
        yield _HELD[store.location]
        return
    lock = FolderLock(store, ttl_s).acquire()
    assert lock.lease is not None
    marker = None
    try:
        if ray.is_initialized() and not embedded:
            marker = check_shared_storage(store, resources)
        _HELD[store.location] = Hold(token=lock.lease.token, marker=marker)
        try:
            yield _HELD[store.location]
        except (KeyboardInterrupt, StudyError):
            if lock.lost is not None:
                raise lock.lost from None
            raise
        finally:
            del _HELD[store.location]
        if lock.lost is not None:
            raise lock.lost
    finally:
        if marker is not None:
            with contextlib.suppress(OSError):
                store.remove_marker(marker)
        lock.release()
