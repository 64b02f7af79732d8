"""The results store: the one module that knows a study's output folder.

An output folder is a local path or a URI (``s3://bucket/study``, ``gs://...``, ``file://...``);
both go through the same ``pyarrow.fs`` code::

    <out>/study.toml           the resolved study (written once, with the plan)
    <out>/plan.parquet         the plan, one row per planned trial (the plan's schema)
    <out>/command.txt          the command lines that ran on this folder, one per line, with a time
    <out>/results/             one Parquet file per finished trial, <trial_id>.parquet
    <out>/results/.corrupt/    row files that could not be read, moved aside (their trials rerun)
    <out>/models/              trained SB3 models, if the study saves them
    <out>/tune/                Ray Tune's experiment state (the default storage path)

Who writes what: a trial's row file is written by the Tune worker that ran it, atomically (write
a hidden temporary, fsync, rename, fsync the folder; an object store's PUT is atomic by itself),
so readers and crashes never see half a file. A row file is the only record that a trial is done.
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
import shlex
import time
import uuid
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from shaprl_ray.errors import DatasetError, StudyError
from shaprl_ray.store.schema import PLAN_COLUMNS, PLAN_SCHEMA, RENAMED, check_table, migrate, validate_rows

logger = logging.getLogger(__name__)

STUDY_FILE = "study.toml"
PLAN_FILE = "plan.parquet"
COMMAND_FILE = "command.txt"
RESULTS_DIR = "results"
CORRUPT_DIR = ".corrupt"
MODELS_DIR = "models"
TUNE_DIR = "tune"


def is_uri(path: str | os.PathLike) -> bool:
    """Whether ``path`` names a URI (``s3://...``, ``file://...``) rather than a local path."""
    return "://" in str(path)


def filesystem(out: str | os.PathLike) -> tuple[pafs.FileSystem, str]:
    """(filesystem, path inside it) of a local folder or a URI such as ``s3://bucket/prefix``."""
    if is_uri(out):
        fs, root = pafs.FileSystem.from_uri(str(out))
        return fs, root.rstrip("/")
    return pafs.LocalFileSystem(), str(Path(out).resolve())


class ResultStore:
    """A study's output folder (see the module docstring for its layout).

    :param out: local folder or URI; a local one is resolved to an absolute path
    """

    def __init__(self, out: str | os.PathLike) -> None:
        self.fs, self.root = filesystem(out)
        #: The folder as users and rows name it: an absolute path, or the URI as given.
        self.location = str(out).rstrip("/") if is_uri(out) else self.root
        #: Local files need an fsync to survive a power cut; an object store's PUT is durable.
        self.local = isinstance(self.fs, pafs.LocalFileSystem)

    def __repr__(self) -> str:
        return f"ResultStore({self.location!r})"

    # --- paths ---------------------------------------------------------------------------------
    def path(self, *parts: str) -> str:
        """A path inside the folder, in the store's file system."""
        return "/".join([self.root, *parts])

    def uri(self, *parts: str) -> str:
        """A path inside the folder as users name it (what a row records, e.g. ``model_path``)."""
        return "/".join([self.location, *parts])

    def row_path(self, trial_id: str) -> str:
        return self.path(RESULTS_DIR, f"{trial_id}.parquet")

    @property
    def tune_dir(self) -> str:
        """Ray Tune's default storage path for this folder (a path or URI Tune understands)."""
        return self.uri(TUNE_DIR)

    # --- atomic writes -------------------------------------------------------------------------
    def put(self, path: str, data: bytes) -> None:
        """Write ``data`` to ``path`` so that it appears whole or not at all."""
        folder, name = path.rsplit("/", 1)
        self.fs.create_dir(folder, recursive=True)
        target = f"{folder}/.{name}.{uuid.uuid4().hex}.tmp" if self.local else path
        with self.fs.open_output_stream(target) as stream:
            stream.write(data)
        if self.local:
            try:
                _fsync(target)
                self.fs.move(target, path)
                _fsync(folder)
            finally:
                if os.path.exists(target):
                    os.unlink(target)

    def exists(self, path: str) -> bool:
        return self.fs.get_file_info(path).type == pafs.FileType.File

    # --- the study and its plan ----------------------------------------------------------------
    def has_plan(self) -> bool:
        return self.exists(self.path(PLAN_FILE))

    def write_plan(self, study_toml: str, rows: Sequence[Mapping[str, Any]]) -> None:
        """Write ``study.toml`` and ``plan.parquet``, or check that the plan already there is this one.

        A different plan in the same folder means another study (or seed): mixing their rows would
        corrupt both, so that raises :class:`StudyError` before anything is written.
        """
        table = pa.Table.from_pylist([{k: r[k] for k in PLAN_COLUMNS} for r in rows], schema=PLAN_SCHEMA)
        if self.has_plan():
            if not self.read_plan_table().equals(table):
                raise StudyError(f"{self.location}: holds the plan of a different study or seed; choose another --out")
            return
        self.put(self.path(STUDY_FILE), study_toml.encode())
        self.put(self.path(PLAN_FILE), _parquet_bytes(table))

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
            return bytes(stream.read()).decode()

    def record_command(self, argv: Sequence[str]) -> None:
        """Append the command line that is about to run on this folder to ``command.txt``."""
        path = self.path(COMMAND_FILE)
        before = b""
        if self.exists(path):
            with self.fs.open_input_stream(path) as stream:
                before = bytes(stream.read())
        line = f"{time.strftime('%Y-%m-%dT%H:%M:%S%z')} {shlex.join(argv)}\n"
        self.put(path, before + line.encode())

    # --- result rows ---------------------------------------------------------------------------
    def write_row(self, row: Mapping[str, Any]) -> str:
        """Validate one trial's row and write it as ``results/<trial_id>.parquet``; return its path."""
        path = self.row_path(row["trial_id"])
        self.put(path, _parquet_bytes(validate_rows([row])))
        return path

    def write_rows(self, rows: Iterable[Mapping[str, Any]], name: str) -> str:
        """Validate ``rows`` and write them as one file ``results/<name>.parquet`` (an importer's part)."""
        path = self.path(RESULTS_DIR, f"{name}.parquet")
        self.put(path, _parquet_bytes(validate_rows(rows)))
        return path

    def has_row(self, trial_id: str) -> bool:
        return self.exists(self.row_path(trial_id))

    def row_status(self, trial_id: str) -> str | None:
        """The status in ``trial_id``'s row file, or None if it has none (or it is unreadable)."""
        try:
            table = pq.read_table(self.row_path(trial_id), filesystem=self.fs, columns=["status"])
        except (OSError, pa.ArrowInvalid):
            return None
        return table.column("status")[0].as_py() if len(table) else None

    def row_files(self) -> list[str]:
        """The row files under ``results/``, sorted; hidden temporaries and the corrupt folder skipped."""
        return _parquet_files(self.fs, self.path(RESULTS_DIR))

    def statuses(self) -> dict[str, str]:
        """trial_id -> status of every trial with a row file.

        A row file that cannot be read or breaks the schema (a disk that lied, a file copied in by
        hand) is moved to ``results/.corrupt/``: its trial counts as missing, so the next sweep
        trains it again instead of every later resume failing on it.
        """
        files = self.row_files()
        if not files:
            return {}
        try:
            table = _read_tables(self.fs, files)
            check_table(table)
        except (OSError, pa.ArrowInvalid, pa.ArrowTypeError, DatasetError):
            files = [f for f in files if not self._quarantine_if_unusable(f)]
            if not files:
                return {}
            table = _read_tables(self.fs, files)
        return dict(zip(table.column("trial_id").to_pylist(), table.column("status").to_pylist(), strict=True))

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

    def read(self) -> pd.DataFrame:
        """Every row, in today's schema, checked against it (:func:`~shaprl_ray.store.schema.check_table`)."""
        return _read_dataset(self.fs, self.row_files(), self.location)

    def _quarantine_if_unusable(self, path: str) -> bool:
        problem = _problem(self.fs, path)
        if problem is None:
            return False
        folder = self.path(RESULTS_DIR, CORRUPT_DIR)
        self.fs.create_dir(folder, recursive=True)
        self.fs.move(path, f"{folder}/{path.rsplit('/', 1)[1]}")
        logger.warning("%s: unusable row file moved to %s/ (%s); its trial will run again", path, folder, problem)
        return True

    # --- models --------------------------------------------------------------------------------
    def local_models_dir(self) -> str | None:
        """The ``models/`` folder where a trial can save directly: a local store's, None for a URI
        (save to a local temporary folder, then :meth:`put_model`)."""
        return self.path(MODELS_DIR) if self.local else None

    def put_model(self, local_path: str | os.PathLike) -> str:
        """Copy a saved model into ``models/`` (nothing to copy if it was saved there); return its URI."""
        name = Path(local_path).name
        target = self.path(MODELS_DIR, name)
        if not (self.local and str(Path(local_path).resolve()) == target):
            self.fs.create_dir(self.path(MODELS_DIR), recursive=True)
            pafs.copy_files(str(local_path), target, destination_filesystem=self.fs)
        return self.uri(MODELS_DIR, name)


def read_results(path: str | os.PathLike) -> pd.DataFrame:
    """Read a dataset (a study folder, its ``results/`` folder, one Parquet file, or a URI of either).

    Rows of datasets written by earlier versions are migrated to today's schema; every row is
    checked against it, and an unreadable file is named in the :class:`DatasetError`.
    """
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
    elif info.type == pafs.FileType.Directory:
        files = _parquet_files(fs, root)  # a results/ folder, or any folder of row files
    else:
        raise DatasetError(f"no dataset at {path}")
    return _read_dataset(fs, files, str(path))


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


def _read_dataset(fs: pafs.FileSystem, files: list[str], where: str) -> pd.DataFrame:
    if not files:
        raise DatasetError(f"no dataset at {where}")
    try:
        table = _read_tables(fs, files)
        check_table(table)
    except (OSError, pa.ArrowInvalid, pa.ArrowTypeError, DatasetError) as exc:
        problems = ((f, _problem(fs, f)) for f in files)
        bad = next(((f, p) for f, p in problems if p), None)
        reason = f"{bad[0] if len(files) > 1 else 'its file'}: {bad[1]}" if bad else str(exc)
        raise DatasetError(f"cannot read dataset {where}: {reason}") from None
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


def _fsync(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
