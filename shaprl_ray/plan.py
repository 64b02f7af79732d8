"""The plan: every trial a study will train, with its hyperparameters and seed, fixed in advance.

A plan row is a partial dataset row (same column names): the trial's identity, its Table 1
hyperparameters (None where the algorithm has none) and its budgets. Configurations of one
(algorithm, task, direction) are drawn with an RNG seeded from the study's ``seed`` and that
triple's name, so the plan is reproducible and adding a task does not reshuffle the others.

An output folder (a local path, or a URI such as ``s3://bucket/study`` read and written through
``pyarrow.fs``) holds::

    <out>/study.toml      the resolved study
    <out>/plan.parquet    the plan, one row per planned trial
    <out>/results/        one Parquet file per finished trial, named <trial_id>.parquet
    <out>/models/         trained SB3 models, if the study saves them
    <out>/tune/           Ray Tune's experiment state (the default storage path)
"""

from __future__ import annotations

import os
import uuid
import zlib
from typing import Any, Iterable, Mapping

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from shaprl_ray import space
from shaprl_ray.common import StudyError
from shaprl_ray.dataset import HYPERPARAMETERS, RESULTS_DIR, SCHEMA, filesystem, row_files, validate_rows, write_part
from shaprl_ray.envs import engines_of, env_id
from shaprl_ray.study import Study

IDENTITY = (
    "study",
    "trial_id",
    "config_id",
    "kind",
    "algorithm",
    "task",
    "direction",
    "source_env",
    "target_env",
    "seed",
)
PLAN_COLUMNS = IDENTITY + HYPERPARAMETERS + ("train_steps", "eval_episodes")
PLAN_SCHEMA = pa.schema([SCHEMA.field(name) for name in PLAN_COLUMNS])
PLAN_FILE = "plan.parquet"
STUDY_FILE = "study.toml"


def build_plan(study: Study, kind: str = "study") -> list[dict[str, Any]]:
    """Every trial of ``study``: algorithms x tasks x directions x configs x seeds plan rows."""
    rows = []
    for algorithm in study.algorithms:
        domains = study.search_space(algorithm)
        for task in study.tasks:
            for direction in study.directions:
                rng = np.random.default_rng([study.seed, zlib.crc32(f"{algorithm}/{task}/{direction}".encode())])
                configs = space.sample(domains, study.configs, rng)
                seeds = rng.integers(0, 2**31 - 1, size=(study.configs, study.seeds))
                for c, config in enumerate(configs):
                    for s in range(study.seeds):
                        rows.append(
                            plan_row(
                                study.name,
                                algorithm,
                                task,
                                direction,
                                config,
                                int(seeds[c, s]),
                                study.train_steps,
                                study.eval_episodes,
                                kind,
                                config_id=f"{algorithm}-{task}-{direction}-c{c:03d}",
                                trial_suffix=f"s{s}",
                            )
                        )
    return rows


def plan_row(
    study: str,
    algorithm: str,
    task: str,
    direction: str,
    config: Mapping[str, Any],
    seed: int,
    train_steps: int,
    eval_episodes: int,
    kind: str = "study",
    config_id: str | None = None,
    trial_suffix: str | None = None,
) -> dict[str, Any]:
    """One plan row; checks ``config`` against Table 1 (``shaprl validate`` builds its rows here too)."""
    space.validate_config(algorithm, config)
    source, target = engines_of(direction)
    config_id = config_id or f"{algorithm}-{task}-{direction}-{uuid.uuid4().hex[:8]}"
    row = {
        "study": study,
        "trial_id": f"{config_id}-{trial_suffix or f's{seed}'}",
        "config_id": config_id,
        "kind": kind,
        "algorithm": algorithm,
        "task": task,
        "direction": direction,
        "source_env": env_id(task, source),
        "target_env": env_id(task, target),
        "seed": int(seed),
        "train_steps": int(train_steps),
        "eval_episodes": int(eval_episodes),
    }
    row.update({name: config.get(name) for name in HYPERPARAMETERS})
    return row


# --- the output folder -------------------------------------------------------------------------
def is_remote(out: str | os.PathLike) -> bool:
    return "://" in str(out) and not str(out).startswith("file://")


def write_plan(study: Study, rows: list[dict[str, Any]], out: str | os.PathLike) -> None:
    """Write ``study.toml`` and ``plan.parquet`` to ``out``, or check they match what is there.

    A different plan in the same folder means another study (or seed): mixing their rows would
    corrupt both, so that raises :class:`StudyError` before anything is written.
    """
    fs, root = filesystem(out)
    table = pa.Table.from_pylist([{k: r[k] for k in PLAN_COLUMNS} for r in rows], schema=PLAN_SCHEMA)
    plan_path = f"{root}/{PLAN_FILE}"
    if fs.get_file_info(plan_path).type == pafs.FileType.File:
        existing = pq.read_table(plan_path, filesystem=fs)
        if not existing.equals(table):
            raise StudyError(f"{out}: holds the plan of a different study or seed; choose another --out")
        return
    fs.create_dir(root, recursive=True)
    _put(fs, f"{root}/{STUDY_FILE}", study.to_toml().encode())
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    _put(fs, plan_path, sink.getvalue().to_pybytes())


def read_plan(out: str | os.PathLike) -> pd.DataFrame:
    """The plan written next to a study's results."""
    fs, root = filesystem(out)
    return pq.read_table(f"{root}/{PLAN_FILE}", filesystem=fs).to_pandas()


def _put(fs: pafs.FileSystem, path: str, data: bytes) -> None:
    # Object stores make a PUT visible all at once; a local file system needs write-then-rename.
    tmp = f"{path}.{uuid.uuid4().hex}.tmp" if isinstance(fs, pafs.LocalFileSystem) else path
    with fs.open_output_stream(tmp) as stream:
        stream.write(data)
    if tmp != path:
        fs.move(tmp, path)


def write_row(row: Mapping[str, Any], out: str | os.PathLike) -> str:
    """Write one trial's dataset row as ``<out>/results/<trial_id>.parquet``, atomically."""
    fs, root = filesystem(out)
    if isinstance(fs, pafs.LocalFileSystem):
        return str(write_part([row], root, name=row["trial_id"]))
    sink = pa.BufferOutputStream()
    pq.write_table(validate_rows([row]), sink)
    path = f"{root}/{RESULTS_DIR}/{row['trial_id']}.parquet"
    _put(fs, path, sink.getvalue().to_pybytes())
    return path


def finished(out: str | os.PathLike) -> dict[str, str]:
    """trial_id -> status of every trial with a row file under ``<out>/results/``."""
    fs, root = filesystem(out)
    files = row_files(fs, f"{root}/{RESULTS_DIR}")
    if not files:
        return {}
    table = pads.dataset(files, filesystem=fs, format="parquet").to_table(columns=["trial_id", "status"])
    return dict(zip(table.column("trial_id").to_pylist(), table.column("status").to_pylist()))


def remove_rows(out: str | os.PathLike, trial_ids: Iterable[str]) -> None:
    """Delete the row files of ``trial_ids`` (to retrain failed trials)."""
    fs, root = filesystem(out)
    for trial_id in trial_ids:
        fs.delete_file(f"{root}/{RESULTS_DIR}/{trial_id}.parquet")
