"""The lease that fences a study folder's writers: one driver at a time, and a displaced one stops.

A driver holds the folder's lease in ``<out>/.lock`` (JSON: its holder, a token, its time to live
and expiry, seconds since the epoch). Stores that write under a token (``ResultStore(out,
lease_token=...)``) write only while ``.lock`` holds it, so a driver whose lease was taken over,
and its trials, stop writing at once. How a holder's life is judged is :func:`acquire`'s
docstring; :mod:`shaprl_ray.training.lease` keeps a sweep's lease renewed.

The protocol needs only a folder's primitives (:class:`Folder`), so the store's module imports
this one and not the reverse.
"""

from __future__ import annotations

import fcntl
import io
import json
import logging
import time
import uuid
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

from shaprl_ray.errors import StudyError

logger = logging.getLogger(__name__)

LOCK_FILE = ".lock"
ALIVE_FILE = ".driver-alive"
#: How long a lease lives without renewal, seconds: a driver that died without releasing its lease
#: (kill -9, a lost head) blocks its folder this long, unless its death can be seen sooner
#: (``alive`` in :func:`acquire`).
LOCK_TTL_S = 120.0
#: An object store has no create-only write through pyarrow: a lease is written, then read back
#: after this long (seconds) to see whose write won.
LOCK_SETTLE_S = 2.0


class Folder(Protocol):
    """What the lease needs of a study folder (:class:`~shaprl_ray.store.results.ResultStore`)."""

    root: str
    location: str
    local: bool

    @property
    def fs(self) -> Any: ...

    def path(self, *parts: str) -> str: ...

    def put(self, path: str, data: bytes, create_only: bool = False) -> bool: ...

    def read_bytes(self, path: str) -> bytes | None: ...

    def make_dir(self, folder: str) -> None: ...


def read_lease(folder: Folder) -> dict[str, Any] | None:
    """The lease in ``.lock``, or None; an unreadable one reads as expired, with no token."""
    data = folder.read_bytes(folder.path(LOCK_FILE))
    if data is None:
        return None
    try:
        lease = json.loads(data)
    except ValueError:
        return {"token": None, "expires": 0.0}  # unreadable: nobody can renew it
    return lease if isinstance(lease, dict) else {"token": None, "expires": 0.0}


def check(folder: Folder, token: str) -> None:
    """Raise :class:`StudyError` unless the folder's lease is the one with ``token``."""
    current = read_lease(folder) or {}
    if current.get("token") != token:
        raise StudyError(
            f"{folder.location}: this driver's lease was taken over by another ({describe(current)}); "
            "nothing more is written"
        )


@dataclass
class Lease:
    """A driver's hold on a folder (:func:`acquire`)."""

    folder: Folder
    lease: dict[str, Any]
    ttl_s: float
    alive_file: io.TextIOWrapper | None = None
    """The open file whose ``flock`` says this driver lives, where the folder has one."""

    @property
    def token(self) -> str:
        """What the folder's ``.lock`` holds while this lease is the folder's."""
        return str(self.lease["token"])

    def renew(self) -> None:
        """Push the expiry ``ttl_s`` seconds ahead; :class:`StudyError` if another driver took the
        lease over meanwhile (this one was thought dead: it must stop writing)."""
        current = read_lease(self.folder) or {}
        if current.get("token") != self.lease["token"]:
            raise StudyError(
                f"{self.folder.location}: this driver's lease was taken over by another ({describe(current)})"
            )
        self.lease["expires"] = time.time() + self.ttl_s
        self.folder.put(self.folder.path(LOCK_FILE), json.dumps(self.lease, sort_keys=True).encode())

    def release(self) -> None:
        """End the lease (if it is still this driver's)."""
        try:
            current = read_lease(self.folder) or {}
            if current.get("token") == self.lease["token"]:
                self.folder.fs.delete_file(self.folder.path(LOCK_FILE))
        finally:
            if self.alive_file is not None:
                self.alive_file.close()


def acquire(
    folder: Folder,
    holder: Mapping[str, Any],
    alive: Callable[[Mapping[str, Any]], bool | None] = lambda current: None,
    ttl_s: float = LOCK_TTL_S,
) -> Lease:
    """Take ``folder``'s lease for ``holder`` (what names the driver: host, pid, job); renew it
    with :meth:`Lease.renew` well within ``ttl_s`` seconds and end it with :meth:`Lease.release`.

    Whether a lease's holder lives is judged by what it cannot fake and does not outlive it:

    - on a local or NFS folder the holder keeps an exclusive ``flock`` on ``.driver-alive``
      for as long as it runs, which the kernel (or the NFS server) drops when its process
      dies, whatever its PID namespace or host name: held means alive, refused at once; free,
      with a lease that says it was held on this machine's kernel (its boot id), means dead,
      taken over at once;
    - otherwise by its renewals: a live holder renews every quarter of its ``ttl``, so a lease
      with three quarters or more left is refused, and one that missed a renewal is waited
      out until it expires, then taken over; ``alive`` may say sooner (False: dead, True:
      alive), as a cluster's named actor can.
    """
    live = hold_alive_file(folder)
    if live is False:
        raise StudyError(
            f"{folder.location}: another driver is running this folder ({describe(read_lease(folder) or {})})"
        )
    lease = {
        **holder,
        "token": uuid.uuid4().hex,
        "ttl": ttl_s,
        "expires": time.time() + ttl_s,
        "boot_id": boot_id(),
        "flock": live is not None,
    }
    try:
        return _take(folder, lease, alive, ttl_s, live)
    except BaseException:
        if live is not None:
            live.close()
        raise


def _take(
    folder: Folder,
    lease: dict[str, Any],
    alive: Callable[[Mapping[str, Any]], bool | None],
    ttl_s: float,
    live: io.TextIOWrapper | None,
) -> Lease:
    def judged(current: Mapping[str, Any]) -> bool | None:
        if live is not None and current.get("flock") and current.get("boot_id") == lease["boot_id"]:
            return False  # its flock, on this kernel, is free: its process is gone
        return alive(current)

    path, data = folder.path(LOCK_FILE), json.dumps(lease, sort_keys=True).encode()
    created = folder.put(path, data, create_only=True)
    if not created:
        while True:
            current = read_lease(folder) or {"expires": 0.0}
            left = float(current.get("expires", 0.0)) - time.time()
            if left <= 0 or judged(current) is False:
                break
            if left >= 0.75 * float(current.get("ttl", LOCK_TTL_S)) or judged(current) is True:
                raise StudyError(f"{folder.location}: another driver is running this folder ({describe(current)})")
            logger.warning("%s: waiting %.0f s for a silent driver's lease to expire", folder.location, left)
            time.sleep(left + 0.1)
        logger.warning("%s: taking over the lease of a driver that is gone (%s)", folder.location, describe(current))
        folder.put(path, data)
    # A local create-only write is atomic; a takeover, or any write to an object store, may
    # race with another driver's: wait for a racing write to land, then see whose write won.
    if not (created and folder.local):
        time.sleep(LOCK_SETTLE_S)
        won = read_lease(folder) or {}
        if won.get("token") != lease["token"]:
            raise StudyError(f"{folder.location}: another driver is running this folder ({describe(won)})")
    return Lease(folder, lease, ttl_s, live)


def hold_alive_file(folder: Folder) -> io.TextIOWrapper | Literal[False] | None:
    """An exclusive ``flock`` on ``.driver-alive``, held by the returned open file until it is
    closed (or its process dies); False if another process holds it; None where the folder
    has no such lock (an object store, a file system without ``flock``)."""
    if not folder.local:
        return None
    folder.make_dir(folder.root)
    handle = open(folder.path(ALIVE_FILE), "a")  # noqa: SIM115 (held open while the driver runs)
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        return False
    except OSError:  # ENOLCK, EOPNOTSUPP: a FUSE or SMB mount without locks
        handle.close()
        return None
    return handle


def describe(lease: Mapping[str, Any]) -> str:
    """A lease's holder in words, for the one-line refusal."""
    who = ", ".join(f"{k} {lease[k]}" for k in ("host", "pid", "job", "cluster") if lease.get(k))
    expires = lease.get("expires", 0.0) - time.time()
    left = f"its lease expires in {expires:.0f} s unless renewed" if expires > 0 else "its lease has expired"
    return f"{who or 'unknown holder'}; {left}; remove {LOCK_FILE} only if that driver is surely gone"


def boot_id() -> str | None:
    """This machine's kernel's boot id (Linux), the same in every container on it; None elsewhere."""
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return None
