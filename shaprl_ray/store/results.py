"""The results store: the one module that knows a study's output folder.

An output folder is a local path or a URI (``s3://bucket/study``, ``gs://...``, ``file://...``);
both go through the same ``pyarrow.fs`` code::

    <out>/study.toml           the resolved study (written once, with the plan)
    <out>/plan.parquet         the plan, one row per planned trial (the plan's schema)
    <out>/command.txt          the command lines that ran on this folder, one per line, with a time
    <out>/results/             one Parquet file per finished trial, <trial_id>.parquet: a row per
                               checkpoint (its ``budget``), the final row last
    <out>/results/.corrupt/    row files that could not be read, moved aside under names of their
                               own (their trials rerun, with a fresh allowance of attempts)
    <out>/models/              trained SB3 models, if the study saves them
    <out>/tune/                Ray Tune's experiment state (the default storage path)
    <out>/.row-locks/          a lock file per trial whose row was written (``_row_guard``)

Who writes what: a trial's row file is written by the Tune worker that ran it, atomically (write
a hidden temporary, fsync, rename, fsync the folder; an object store's PUT is atomic by itself),
so readers and crashes never see half a file. A row file is the only record that a trial is done.

The module's length is the study folder's contract in one place: every file's layout, the atomic
and create-only writes, the row guard, the quarantine and the one reader of the dataset. The
lease that fences writers (``.lock``, ``.driver-alive``) is :mod:`shaprl_ray.store.lease`.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import io
import json
import logging
import os
import re
import shlex
import socket
import threading
import time
import urllib.parse
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from shaprl_ray.errors import DatasetError, StudyError
from shaprl_ray.store import lease
from shaprl_ray.store.schema import (
    PLAN_COLUMNS,
    PLAN_SCHEMA,
    RENAMED,
    SCHEMA,
    check_table,
    lost_row,
    migrate,
    validate_rows,
)
from shaprl_ray.store.trust import model_fields
from shaprl_ray.vocab import FINISHED

logger = logging.getLogger(__name__)

#: Which rows of a dataset to read: each trial's ``"final"`` row, ``"all"`` of them, or those at a
#: number of training steps.
Budget = Literal["final", "all"] | int

STUDY_FILE = "study.toml"
PLAN_FILE = "plan.parquet"
COMMAND_FILE = "command.txt"
RESULTS_DIR = "results"
CORRUPT_DIR = ".corrupt"
LOCKS_DIR = ".row-locks"
MODELS_DIR = "models"
TUNE_DIR = "tune"
ATTEMPTS_DIR = "attempts"
MARKER_PREFIX = ".storage-"

#: ``flock`` excludes other processes; the threads of one process (a driver's callbacks) take this too.
_THREAD_LOCK = threading.Lock()


def is_uri(path: str | os.PathLike) -> bool:
    """Whether ``path`` names a URI (``s3://...``, ``file://...``) rather than a local path."""
    return "://" in str(path)


#: The user info of a URI (``s3://KEY:SECRET@bucket/...``, pyarrow's form for S3 credentials).
_USERINFO = re.compile(r"(?P<scheme>[a-z][a-z0-9+.-]*://)(?P<key>[^/@\s:?#]*):(?P<secret>[^/@\s?#]*)@", re.I)
#: Where pyarrow's S3 file system (the AWS SDK's default chain) reads credentials.
_S3_ENV = ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY")


def redact(text: str) -> str:
    """``text`` with the credentials of every URI in it (``s3://KEY:SECRET@bucket``) replaced by ``***``."""
    return _USERINFO.sub(lambda m: f"{m['scheme']}***:***@", text)


def adopt_credentials(out: str | os.PathLike) -> str | os.PathLike:
    """``out`` without the credentials its URI carries (``s3://KEY:SECRET@bucket/study``), which
    move to this process's environment (``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``), where
    pyarrow and the workers of a Ray this process starts read them: a URI is copied into rows
    (``model_path``), ``command.txt``, Tune's state and messages, credentials never are.
    :class:`StudyError` if they are not an S3 URI's, or the environment holds others."""
    match = _USERINFO.match(str(out)) if is_uri(out) else None
    if match is None:
        return out
    where = redact(str(out))
    if match["scheme"].lower() != "s3://":
        raise StudyError(f"{where}: credentials in a URI are read for s3:// only; give them through the environment")
    given = dict(zip(_S3_ENV, (urllib.parse.unquote(match["key"]), urllib.parse.unquote(match["secret"])), strict=True))
    clash = [name for name, value in given.items() if os.environ.get(name, value) != value]
    if clash:
        raise StudyError(f"{where}: the URI's credentials differ from {' and '.join(clash)} in the environment")
    os.environ.update(given)
    return match["scheme"] + str(out)[match.end() :]


def check_writable_folder(out: str | os.PathLike, flag: str = "out") -> None:
    """:class:`StudyError` in one line, before anything is written, where the local folder ``out``
    cannot be one to write: empty, a file, below a file, or in a folder this user cannot write.
    A URI is checked by its first write."""
    text = str(out)
    if not text.strip():
        raise StudyError(f"{flag} is empty; name a folder (. for this one)")
    if is_uri(text):
        return
    path = Path(os.path.abspath(text))
    if path.exists() and not path.is_dir():
        raise StudyError(f"{flag} {text}: is a file, not a folder")
    existing = path
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise StudyError(f"{flag} {text}: lies below the file {existing}")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise StudyError(f"{flag} {text}: {existing} is read-only for this user")


def filesystem(out: str | os.PathLike) -> tuple[pafs.FileSystem, str]:
    """(filesystem, path inside it) of a local folder or a URI such as ``s3://bucket/prefix``."""
    if is_uri(out):
        fs, root = pafs.FileSystem.from_uri(str(out))
        return fs, root.rstrip("/")
    # abspath, not resolve(): a symlink on the driver (/mnt/shared -> /efs/fs-...) must stay the
    # path every node knows, not become a target that workers may not have.
    return pafs.LocalFileSystem(), os.path.abspath(out)


class ResultStore:
    """A study's output folder (see the module docstring for its layout).

    :param out: local folder or URI; a local one is resolved to an absolute path
    :param lease_token: write only while the folder's lease is this one (see :meth:`check_lease`)
    """

    def __init__(self, out: str | os.PathLike, lease_token: str | None = None) -> None:
        out = adopt_credentials(out)
        self.fs, self.root = filesystem(out)
        #: Where set, the token of the folder's lease this store writes under: rows, models and
        #: attempts are written only while ``.lock`` holds it (:meth:`check_lease`), so a driver
        #: whose lease was taken over, and its trials, stop writing at once.
        self.lease_token = lease_token
        #: The folder as users and rows name it: an absolute path, or the URI as given.
        self.location = str(out).rstrip("/") if is_uri(out) else self.root
        # A URI's options (``?endpoint_override=...&region=...``) follow its path, not the folder's.
        self._base, self._query = self.location.split("?", 1) if "?" in self.location else (self.location, "")
        self._base = self._base.rstrip("/")
        #: Local files need an fsync to survive a power cut; an object store's PUT is durable.
        self.local = isinstance(self.fs, pafs.LocalFileSystem)

    def __repr__(self) -> str:
        return f"ResultStore({self.location!r})"

    # --- paths ---------------------------------------------------------------------------------
    def path(self, *parts: str) -> str:
        """A path inside the folder, in the store's file system."""
        return "/".join([self.root, *parts])

    def uri(self, *parts: str) -> str:
        """A path inside the folder as users name it (what a row records, e.g. ``model_path``); a
        URI keeps its options at the end."""
        return "/".join([self._base, *parts]) + (f"?{self._query}" if self._query else "")

    def row_path(self, trial_id: str) -> str:
        return self.path(RESULTS_DIR, f"{trial_id}.parquet")

    @property
    def tune_dir(self) -> str:
        """Ray Tune's default storage path for this folder (a path or URI Tune understands)."""
        return self.uri(TUNE_DIR)

    # --- atomic writes -------------------------------------------------------------------------
    def put(self, path: str, data: bytes, create_only: bool = False) -> bool:
        """Write ``data`` to ``path`` so that it appears whole or not at all; True if it was written.

        :param create_only: leave a file already at ``path`` alone (return False). On a local or
            NFS folder this is atomic (a hard link, which fails if the name exists); an object
            store's check and PUT are two requests, so there the caller must hold the folder's lock.
        """
        folder, name = path.rsplit("/", 1)
        if create_only and not self.local and self.exists(path):
            return False
        self.make_dir(folder)
        target = f"{folder}/.{name}.{uuid.uuid4().hex}.tmp" if self.local else path
        with self.fs.open_output_stream(target) as stream:
            stream.write(data)
        if not self.local:
            return True
        try:
            _fsync(target)
            if create_only:
                try:
                    os.link(target, path)
                except FileExistsError:
                    return False
                except OSError as exc:
                    if exc.errno not in _NO_HARD_LINKS:
                        raise
                    raise StudyError(
                        f"{folder}: its file system has no hard links (a gcsfuse or SMB mount?), which the "
                        "create-only writes of rows, plans and leases need; give the bucket's URI (gs://, s3://) "
                        "instead of its mount, or a local or NFS folder"
                    ) from None
            else:
                self.fs.move(target, path)
            _fsync(folder)
        finally:
            if os.path.exists(target):
                os.unlink(target)
        return True

    def make_dir(self, folder: str) -> None:
        """Create ``folder`` and its missing parents; on a local disk each new folder's entry is
        fsynced into its parent, so a file written into it survives a power cut with its path."""
        if not self.local:
            self.fs.create_dir(folder, recursive=True)
            return
        missing = []
        while not os.path.isdir(folder):
            missing.append(folder)
            folder = os.path.dirname(folder)
        if not missing:
            return
        os.makedirs(missing[0], exist_ok=True)
        for created in reversed(missing):
            _fsync(os.path.dirname(created))

    def exists(self, path: str) -> bool:
        return self.fs.get_file_info(path).type == pafs.FileType.File

    def read_bytes(self, path: str) -> bytes | None:
        """The bytes of the file at ``path``, or None if there is none."""
        try:
            with self.fs.open_input_stream(path) as stream:
                return bytes(stream.read())
        except FileNotFoundError:
            return None
        except OSError:
            if not self.exists(path):  # object stores say "not found" as a plain OSError
                return None
            raise

    # --- the study and its plan ----------------------------------------------------------------
    def has_plan(self) -> bool:
        return self.exists(self.path(PLAN_FILE))

    def write_plan(self, study_toml: str, rows: Sequence[Mapping[str, Any]]) -> None:
        """Write ``study.toml`` and ``plan.parquet``, or check that the plan already there is this one.

        A different plan in the same folder means another study (or seed): mixing their rows would
        corrupt both, so that raises :class:`StudyError` before anything is written.
        """
        table = pa.Table.from_pylist([{k: r[k] for k in PLAN_COLUMNS} for r in rows], schema=PLAN_SCHEMA)
        if not self.has_plan():
            self.refuse_foreign_content("a sweep")
        if self.has_plan() or not self.put(self.path(PLAN_FILE), _parquet_bytes(table), create_only=True):
            if not self.read_plan_table().equals(table):
                raise StudyError(f"{self.location}: holds the plan of a different study or seed; choose another --out")
            return
        # The plan first, create-only: of two drivers racing on an empty folder one plan wins, and
        # the study file always describes the plan that is there.
        self.put(self.path(STUDY_FILE), study_toml.encode())

    def refuse_foreign_content(self, what: str) -> None:
        """:class:`StudyError` where this folder, which has no plan yet, holds what ``what`` (a
        sweep, an import) must not overwrite or mix with: a ``study.toml`` of the user's (the
        sweep writes its resolved study there), or another dataset's rows."""
        if self.exists(self.path(STUDY_FILE)):
            raise StudyError(
                f"{self.location}: holds a {STUDY_FILE} but no plan (a file of yours?); {what} would replace it "
                f"with its resolved study: move it, or choose another --out"
            )
        if self.row_files():
            raise StudyError(
                f"{self.location}: holds rows of another dataset (an import) and no plan; a folder holds one "
                f"study: choose another --out for {what}"
            )

    def read_plan_table(self) -> pa.Table:
        """The stored plan in today's plan schema (plans of earlier versions migrated)."""
        try:
            table = pq.read_table(self.path(PLAN_FILE), filesystem=self.fs)
        except (OSError, pa.ArrowInvalid) as exc:
            raise DatasetError(f"{self.location}: cannot read {PLAN_FILE}: {exc}") from None
        table = table.rename_columns([RENAMED.get(name, name) for name in table.column_names])
        missing = [c for c in PLAN_COLUMNS if c not in table.column_names]
        if missing:
            raise DatasetError(f"{self.location}: {PLAN_FILE} lacks column(s) {missing}")
        try:
            table = table.select(list(PLAN_COLUMNS)).cast(PLAN_SCHEMA)
            check_table(table, PLAN_SCHEMA)
        except (pa.ArrowInvalid, DatasetError) as exc:
            raise DatasetError(f"{self.location}: {PLAN_FILE}: {exc}") from None
        return table

    def read_plan(self) -> pd.DataFrame:
        """The plan written next to the study's results."""
        return self.read_plan_table().to_pandas()

    def read_study_file(self) -> str | None:
        """The stored ``study.toml`` (text), or None where the folder has none (an imported dataset)."""
        path = self.path(STUDY_FILE)
        if not self.exists(path):
            return None
        with self.fs.open_input_stream(path) as stream:
            data = bytes(stream.read())
        try:
            return data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise StudyError(
                f"{self.location}/{STUDY_FILE}: not UTF-8 text (byte {exc.start}): the stored study is corrupted; "
                "restore it from a copy, or choose another --out"
            ) from None

    def record_command(self, argv: Sequence[str]) -> None:
        """Append the command line that is about to run on this folder to ``command.txt``."""
        path = self.path(COMMAND_FILE)
        before = b""
        if self.exists(path):
            with self.fs.open_input_stream(path) as stream:
                before = bytes(stream.read())
        line = f"{time.strftime('%Y-%m-%dT%H:%M:%S%z')} {redact(shlex.join(argv))}\n"
        self.put(path, before + line.encode())

    # --- result rows ---------------------------------------------------------------------------
    def write_row(self, row: Mapping[str, Any]) -> bool:
        """Validate a trial's only row and write it as ``results/<trial_id>.parquet`` (see :meth:`write_trial`)."""
        return self.write_trial([row])

    def write_trial(self, rows: Sequence[Mapping[str, Any]]) -> bool:
        """Validate one trial's rows (one per checkpoint, the final row last) and write them as
        ``results/<trial_id>.parquet`` in one atomic write, unless the trial has a finished row
        (``ok`` or ``failed``): that one is never replaced, so of two live attempts of a trial the
        first to finish keeps its row. True if written."""
        if not rows or len({r["trial_id"] for r in rows}) != 1:
            raise ValueError("write_trial takes the rows of one trial")
        table = validate_rows(rows)
        budget, steps = table.column("budget")[-1].as_py(), table.column("train_steps")[-1].as_py()
        if budget != steps:
            raise ValueError(f"{rows[-1]['trial_id']}: the last row must be the final one (budget = train_steps)")
        written = self._write_unless_finished(rows[0]["trial_id"], _parquet_bytes(table))
        if not written:
            logger.warning(
                "%s: trial %s has a finished row already; this attempt's is dropped", self, rows[0]["trial_id"]
            )
        return written

    def write_rows(self, rows: Iterable[Mapping[str, Any]], name: str) -> str:
        """Validate ``rows`` and write them as one file ``results/<name>.parquet`` (an importer's part)."""
        path = self.path(RESULTS_DIR, f"{name}.parquet")
        self.put(path, _parquet_bytes(validate_rows(rows)))
        return path

    def write_lost_row(self, row: Mapping[str, Any], error: str, error_kind: str) -> bool:
        """Record that the infrastructure lost ``row``'s trial (:func:`~shaprl_ray.store.schema.lost_row`),
        unless it has a finished row: an ``ok`` or ``failed`` row is never replaced; an earlier
        ``lost`` row is (its attempts and error are older). True if written."""
        data = _parquet_bytes(validate_rows([lost_row(row, error, error_kind)]))
        return self._write_unless_finished(row["trial_id"], data)

    def _write_unless_finished(self, trial_id: str, data: bytes) -> bool:
        """Write ``data`` as ``trial_id``'s row file unless a finished row is there; the check and
        the write are one step for every writer of the folder (:meth:`_row_guard`)."""
        path = self.row_path(trial_id)
        self.check_lease()
        with self._row_guard(trial_id):
            if self.exists(path):
                status = self.row_status(trial_id)
                if status in FINISHED:
                    return False
                if status is None:  # unreadable: keep it as evidence, as the inventory would
                    self._quarantine_if_unusable(path)
            self.put(path, data)
        return True

    @contextlib.contextmanager
    def _row_guard(self, trial_id: str) -> Iterator[None]:
        """Hold ``trial_id``'s row against every other writer while it is checked and written.

        Locally (and on NFS, where Linux maps it to a lock the server keeps) this is an exclusive
        ``flock`` on ``.row-locks/<trial_id>``, which the kernel drops when its process dies,
        so a killed writer never blocks a trial. An object store has no lock: its writers are the
        one driver holding the folder's lease and that driver's trials, and the check and the PUT
        there are two requests.
        """
        if not self.local:
            yield
            return
        folder = self.path(LOCKS_DIR)
        self.make_dir(folder)
        with _THREAD_LOCK, open(f"{folder}/{trial_id}", "a") as handle:
            fcntl.flock(handle, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)

    def has_row(self, trial_id: str) -> bool:
        return self.exists(self.row_path(trial_id))

    def row_status(self, trial_id: str) -> str | None:
        """The status of ``trial_id``'s final row (its file's last), or None if it has none (or it is
        unreadable)."""
        try:
            table = pq.read_table(self.row_path(trial_id), filesystem=self.fs, columns=["status"])
        except (OSError, pa.ArrowInvalid):
            return None
        return table.column("status")[-1].as_py() if len(table) else None

    def row_files(self) -> list[str]:
        """The row files under ``results/``, sorted; hidden temporaries and the corrupt folder skipped."""
        return _parquet_files(self.fs, self.path(RESULTS_DIR))

    def statuses(self) -> dict[str, str]:
        """trial_id -> status of every trial with a row file (see :meth:`inventory`)."""
        table = self.inventory()
        return dict(zip(table.column("trial_id").to_pylist(), table.column("status").to_pylist(), strict=True))

    def inventory(self) -> pa.Table:
        """Every trial's final row, in today's schema (an empty table if there is none).

        A row file that cannot be read or breaks the schema (a disk that lied, a file copied in by
        hand) is moved to ``results/.corrupt/``: its trial counts as missing, so the next sweep
        trains it again instead of every later resume failing on it.
        """
        files = self.row_files()
        if files:
            try:
                table = _read_tables(self.fs, files)
                check_table(table)
                return at_budget(table, "final")
            except (OSError, pa.ArrowInvalid, pa.ArrowTypeError, DatasetError):
                files = [f for f in files if not self._quarantine_if_unusable(f)]
        return at_budget(_read_tables(self.fs, files), "final") if files else SCHEMA.empty_table()

    def fingerprint(self) -> str:
        """SHA-256 of every row file's name and bytes: equal fingerprints, equal datasets."""
        digest = hashlib.sha256()
        for path in self.row_files():
            digest.update(path.rsplit("/", 1)[1].encode())
            with self.fs.open_input_stream(path) as stream:
                digest.update(stream.read())
        return digest.hexdigest()

    def remove_rows(self, trial_ids: Iterable[str]) -> None:
        """Delete the row files of ``trial_ids`` (to retrain failed trials)."""
        for trial_id in trial_ids:
            self.fs.delete_file(self.row_path(trial_id))

    # --- attempts ------------------------------------------------------------------------------
    def begin_attempt(self, trial_id: str, info: Mapping[str, Any]) -> int:
        """Record that ``trial_id`` starts once more (``info``: where, when); return its attempts so far,
        this one included."""
        self.check_lease()
        name = f"{time.strftime('%Y%m%dT%H%M%S')}-{uuid.uuid4().hex[:12]}.json"
        self.put(self.path(ATTEMPTS_DIR, trial_id, name), json.dumps(dict(info), sort_keys=True).encode())
        return self.attempts(trial_id)

    def attempts(self, trial_id: str) -> int:
        """Starts of ``trial_id`` recorded so far, over every run on this folder."""
        selector = pafs.FileSelector(self.path(ATTEMPTS_DIR, trial_id), allow_not_found=True)
        return sum(1 for i in self.fs.get_file_info(selector) if i.type == pafs.FileType.File)

    def attempt_counts(self) -> dict[str, int]:
        """trial_id -> starts recorded so far, for every trial that ever started (one listing)."""
        selector = pafs.FileSelector(self.path(ATTEMPTS_DIR), allow_not_found=True, recursive=True)
        counts: dict[str, int] = {}
        prefix = self.path(ATTEMPTS_DIR) + "/"
        for info in self.fs.get_file_info(selector):
            if info.type == pafs.FileType.File and info.path.startswith(prefix):
                trial_id = info.path[len(prefix) :].split("/", 1)[0]
                counts[trial_id] = counts.get(trial_id, 0) + 1
        return counts

    def clear_attempts(self, trial_ids: Iterable[str]) -> None:
        """Forget the attempts of ``trial_ids`` (``--retry-lost`` gives them a fresh allowance)."""
        for trial_id in trial_ids:
            folder = self.path(ATTEMPTS_DIR, trial_id)
            if self.fs.get_file_info(folder).type == pafs.FileType.Directory:
                self.fs.delete_dir(folder)

    # --- shared storage ------------------------------------------------------------------------
    def write_marker(self) -> str:
        """Write a new storage marker (``.storage-<nonce>``) and return its name: a node sees this
        folder if and only if it sees the marker (:meth:`sees_marker`)."""
        name = f"{MARKER_PREFIX}{uuid.uuid4().hex}"
        self.put(self.path(name), f"{socket.gethostname()} {time.time():.3f}\n".encode())
        return name

    def sees_marker(self, name: str) -> bool:
        """Whether this process sees the marker ``name`` (False on a node with a disk of its own)."""
        return self.exists(self.path(name))

    def remove_marker(self, name: str) -> None:
        if self.exists(self.path(name)):
            self.fs.delete_file(self.path(name))

    # --- one driver per folder (the protocol lives in :mod:`shaprl_ray.store.lease`) ----------
    def read_lock(self) -> dict[str, Any] | None:
        """The lease in ``.lock`` (its holder and expiry, seconds since the epoch), or None."""
        return lease.read_lease(self)

    def acquire_lock(
        self,
        holder: Mapping[str, Any],
        alive: Callable[[Mapping[str, Any]], bool | None] = lambda current: None,
        ttl_s: float = lease.LOCK_TTL_S,
    ) -> lease.Lease:
        """Take this folder's lease for ``holder`` (:func:`shaprl_ray.store.lease.acquire`)."""
        return lease.acquire(self, holder, alive, ttl_s)

    def check_lease(self) -> None:
        """Raise :class:`StudyError` unless this store's lease (``lease_token``) is the folder's; a
        store without one writes freely."""
        if self.lease_token is not None:
            lease.check(self, self.lease_token)

    def read(self, budget: Budget = "final") -> pd.DataFrame:
        """The rows at ``budget`` (see :func:`read_results`), in today's schema, checked against it
        (:func:`~shaprl_ray.store.schema.check_table`)."""
        return _read_dataset(self.fs, self.row_files(), self.location, budget)

    def _quarantine_if_unusable(self, path: str) -> bool:
        problem = _problem(self.fs, path)
        if problem is None:
            return False
        folder = self.path(RESULTS_DIR, CORRUPT_DIR)
        self.make_dir(folder)
        # A name of its own: the same trial's file may go bad again, and each copy is evidence.
        stem = path.rsplit("/", 1)[1].removesuffix(".parquet")
        self.fs.move(path, f"{folder}/{stem}.{time.strftime('%Y%m%dT%H%M%S')}-{uuid.uuid4().hex[:8]}.parquet")
        # Its attempts made the row that went bad: they must not count against running it again.
        self.clear_attempts([stem])
        logger.warning("%s: unusable row file moved to %s/ (%s); its trial will run again", path, folder, problem)
        return True

    # --- models --------------------------------------------------------------------------------
    def put_model(self, local_path: str | os.PathLike, trial_id: str, key: bytes | None = None) -> dict[str, Any]:
        """Publish the model saved at ``local_path`` (a zip outside the folder) as trial
        ``trial_id``'s: written whole (temporary, fsync, rename, fsync the folder) under a name no
        other attempt has, ``models/<trial_id>-<nonce>.zip``, before the row that names it.
        Return what its row records: ``model_path`` (``models/<name>.zip``, relative to the
        folder, so that a copied folder still names its models; :meth:`model_location` resolves
        it), ``model_sha256`` and, with the user's model ``key``, ``model_seal``
        (:mod:`~shaprl_ray.store.trust`)."""
        self.check_lease()
        data = Path(local_path).read_bytes()
        name = f"{trial_id}-{uuid.uuid4().hex[:12]}.zip"
        self.put(self.path(MODELS_DIR, name), data, create_only=True)
        return {"model_path": f"{MODELS_DIR}/{name}", **model_fields(name, data, key)}

    def model_location(self, model_path: str) -> str:
        """Where the model a row names is: its ``model_path`` in this folder (a local path or a
        URI); an absolute path or a URI, as rows of earlier versions record, stays as it is."""
        if is_uri(model_path) or os.path.isabs(model_path):
            return model_path
        return self.uri(*model_path.split("/"))

    def remove_model(self, model_path: str) -> None:
        """Delete a model :meth:`put_model` published whose row was not written."""
        path = self.path(MODELS_DIR, model_path.rsplit("/", 1)[1])
        if self.exists(path):
            self.fs.delete_file(path)


#: One dataset (a study folder, its ``results/`` folder, one Parquet file, or a URI of either) or
#: several read as one: the rows of studies to be set side by side.
Datasets = str | os.PathLike | Sequence[str | os.PathLike]


def dataset_paths(dataset: Datasets) -> list[str | os.PathLike]:
    """The datasets ``dataset`` names: itself, or each of a sequence."""
    return [dataset] if isinstance(dataset, (str, os.PathLike)) else list(dataset)


def describe_datasets(dataset: Datasets) -> str:
    """``dataset`` as the summary names it: its path, or the paths joined by commas."""
    return ", ".join(str(d) for d in dataset_paths(dataset))


def read_results(path: Datasets, budget: Budget = "final") -> pd.DataFrame:
    """Read a dataset (a study folder, its ``results/`` folder, one Parquet file, or a URI of
    either), or several, whose rows are concatenated.

    Rows of datasets written by earlier versions are migrated to today's schema; every row is
    checked against it, and an unreadable file is named in the :class:`DatasetError`.

    :param budget: which rows: ``"final"`` (each trial's final row, the dataset as the analysis
        reads it by default), ``"all"`` (every checkpoint's too), or a number of training steps
        (the rows measured at that budget; :class:`DatasetError` naming the budgets present if none)
    """
    if not isinstance(path, (str, os.PathLike)):
        frames = [read_results(one, budget) for one in path]
        if not frames:
            raise DatasetError("no dataset named")
        return pd.concat(frames, ignore_index=True) if len(frames) > 1 else frames[0]
    path = adopt_credentials(path)
    try:
        fs, root = filesystem(path)
        info = fs.get_file_info(root)
        results = fs.get_file_info(f"{root}/{RESULTS_DIR}")
    except (OSError, pa.ArrowInvalid) as exc:
        raise DatasetError(f"cannot read dataset {path}: {exc}") from None
    if info.type == pafs.FileType.File:
        files = [root]
    elif results.type == pafs.FileType.Directory:
        files = _parquet_files(fs, results.path)
    elif info.type == pafs.FileType.Directory and fs.get_file_info(f"{root}/{PLAN_FILE}").type == pafs.FileType.File:
        files = []  # a study folder whose trials have written nothing yet: its plan is no row
    elif info.type == pafs.FileType.Directory:
        files = _parquet_files(fs, root)  # a results/ folder, or any folder of row files
    else:
        raise DatasetError(f"no dataset at {path}")
    return _read_dataset(fs, files, str(path), budget)


def at_budget(table: pa.Table, budget: Budget) -> pa.Table:
    """The rows of ``table`` at ``budget`` (see :func:`read_results`)."""
    if budget == "all":
        return table
    if budget == "final":
        return table.filter(pc.equal(table.column("budget"), table.column("train_steps")))
    if isinstance(budget, bool) or not isinstance(budget, int):
        raise ValueError(f"budget: expected 'final', 'all' or a number of steps, got {budget!r}")
    return table.filter(pc.equal(table.column("budget"), budget))


def budgets_of(table: pa.Table) -> list[int]:
    """The budgets (training steps) at which ``table`` has rows, increasing."""
    return sorted(set(table.column("budget").to_pylist()))


def _parquet_files(fs: pafs.FileSystem, folder: str) -> list[str]:
    infos = fs.get_file_info(pafs.FileSelector(folder, allow_not_found=True))
    return sorted(
        i.path
        for i in infos
        if i.type == pafs.FileType.File and i.base_name.endswith(".parquet") and not i.base_name.startswith(".")
    )


def _read_tables(fs: pafs.FileSystem, files: list[str]) -> pa.Table:
    # One file at a time through migrate(): files of different versions have different columns.
    return pa.concat_tables([migrate(pq.read_table(f, filesystem=fs)) for f in files], promote_options="permissive")


def _read_dataset(fs: pafs.FileSystem, files: list[str], where: str, budget: Budget = "final") -> pd.DataFrame:
    if not files:
        raise DatasetError(f"no dataset at {where}")
    try:
        whole = _read_tables(fs, files)
        check_table(whole)
    except (OSError, pa.ArrowInvalid, pa.ArrowTypeError, DatasetError) as exc:
        problems = ((f, _problem(fs, f)) for f in files)
        bad = next(((f, p) for f, p in problems if p), None)
        reason = f"{bad[0] if len(files) > 1 else 'its file'}: {bad[1]}" if bad else str(exc)
        raise DatasetError(f"cannot read dataset {where}: {reason}") from None
    table = at_budget(whole, budget)
    if not len(table) and len(whole):
        present = ", ".join(str(b) for b in budgets_of(whole))
        raise DatasetError(f"dataset {where} has no row at budget {budget}; its rows' budgets (steps): {present}")
    return table.to_pandas()


def _problem(fs: pafs.FileSystem, path: str) -> str | None:
    """Why the row file at ``path`` cannot be used (unreadable, or breaking the schema); None if it can."""
    try:
        check_table(migrate(pq.read_table(path, filesystem=fs)))
    except (OSError, pa.ArrowInvalid, pa.ArrowTypeError, DatasetError) as exc:
        return " ".join(str(exc).split())
    return None


def _parquet_bytes(table: pa.Table) -> bytes:
    sink = io.BytesIO()
    pq.write_table(table, sink)
    return sink.getvalue()


#: What ``link(2)`` says on a file system without hard links (FUSE mounts of buckets, SMB).
_NO_HARD_LINKS = {errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.ENOSYS}


def _fsync(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
