"""The results dataset: one row per trained policy, stored as Parquet under ``<out>/results/``.

The schema below is the contract between the sweep (which writes rows), the importers (which
translate other studies' results into it) and the analysis (which reads it). Every writer goes
through :func:`write_part`, which checks rows against the schema and writes atomically (a temporary
file renamed into place), so a crash never leaves a partial Parquet file behind.
"""

from __future__ import annotations

import math
import os
import uuid
from pathlib import Path
from typing import Any, Iterable, Mapping

import pandas as pd
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.fs as pafs
import pyarrow.parquet as pq

from shaprl_ray.common import DatasetError

ALGORITHMS = ("PPO", "A2C", "DDPG", "SAC")
TASKS = ("InvertedPendulum", "HalfCheetah", "Hopper", "Walker2d")
DIRECTIONS = ("mj2pb", "pb2mj")
# The paper's Table 1 names, in the order the paper lists them.
HYPERPARAMETERS = (
    "learning_rate",
    "gamma",
    "clip_range",
    "n_steps",
    "gae_lambda",
    "vf_coef",
    "tau",
    "buffer_size",
    "ent_coef",
)
STATUSES = ("ok", "failed")
KINDS = ("study", "validation")

# (name, type, nullable, meaning). The README's schema table is generated from this list.
COLUMNS: tuple[tuple[str, pa.DataType, bool, str], ...] = (
    ("study", pa.string(), False, "study name"),
    ("trial_id", pa.string(), False, "unique id of the trial within the study"),
    ("config_id", pa.string(), False, "id of the configuration; its seeds share it"),
    ("kind", pa.string(), False, "`study` for sampled trials, `validation` for trials of `shaprl validate`"),
    ("algorithm", pa.string(), False, "PPO, A2C, DDPG or SAC"),
    ("task", pa.string(), False, "InvertedPendulum, HalfCheetah, Hopper or Walker2d"),
    ("direction", pa.string(), False, "mj2pb (train MuJoCo, test PyBullet) or pb2mj"),
    ("source_env", pa.string(), False, "gymnasium id of the training environment"),
    ("target_env", pa.string(), False, "gymnasium id of the transfer environment"),
    ("seed", pa.int64(), False, "training seed"),
    ("learning_rate", pa.float64(), True, "Table 1; null where the algorithm has none"),
    ("gamma", pa.float64(), True, "Table 1 discount factor"),
    ("clip_range", pa.float64(), True, "Table 1, PPO only"),
    ("n_steps", pa.int64(), True, "Table 1, PPO only (rollout length per update)"),
    ("gae_lambda", pa.float64(), True, "Table 1, A2C only"),
    ("vf_coef", pa.float64(), True, "Table 1, A2C only"),
    ("tau", pa.float64(), True, "Table 1, DDPG and SAC (target soft-update rate)"),
    ("buffer_size", pa.int64(), True, "Table 1, DDPG only (replay buffer size, transitions)"),
    ("ent_coef", pa.float64(), True, "Table 1, SAC only (fixed entropy coefficient)"),
    ("train_steps", pa.int64(), False, "environment steps of training"),
    ("eval_episodes", pa.int64(), True, "evaluation episodes per engine"),
    ("j_source", pa.float64(), True, "mean episode return of the final policy in the source engine"),
    ("j_source_std", pa.float64(), True, "std of those returns"),
    ("j_target", pa.float64(), True, "mean episode return in the target engine"),
    ("j_target_std", pa.float64(), True, "std of those returns"),
    ("ep_len_source", pa.float64(), True, "mean episode length in the source engine, steps"),
    ("ep_len_target", pa.float64(), True, "mean episode length in the target engine, steps"),
    ("gap", pa.float64(), True, "j_source - j_target (the paper's generalization gap)"),
    ("sensitivity", pa.float64(), True, "S(theta) = ||grad_omega J|| at the source physics (optional)"),
    ("sensitivity_json", pa.string(), True, "partial derivatives and noise of S(theta), JSON (optional)"),
    ("wall_s", pa.float64(), True, "wall time of the trial, seconds"),
    ("steps_per_s", pa.float64(), True, "training environment steps per second"),
    ("status", pa.string(), False, "ok or failed"),
    ("error", pa.string(), True, "why a failed trial failed"),
    ("model_path", pa.string(), True, "saved SB3 model, if the study saves models"),
    ("provenance", pa.string(), False, "who produced the row: shaprl-ray or an importer's source"),
    ("sb3_version", pa.string(), True, "stable-baselines3 version"),
    ("torch_version", pa.string(), True, "torch version"),
    ("gymnasium_version", pa.string(), True, "gymnasium version"),
    ("mujoco_version", pa.string(), True, "mujoco version"),
    ("pybullet_version", pa.string(), True, "pybullet version"),
)

SCHEMA = pa.schema([pa.field(name, typ, nullable=nullable) for name, typ, nullable, _ in COLUMNS])
COLUMN_NAMES = tuple(SCHEMA.names)
RESULTS_DIR = "results"


def schema_markdown() -> str:
    """The schema as the Markdown table the README shows (a test keeps the two equal)."""
    lines = ["| column | type | nullable | meaning |", "|---|---|---|---|"]
    lines += [
        f"| `{name}` | {typ} | {'yes' if nullable else 'no'} | {meaning} |" for name, typ, nullable, meaning in COLUMNS
    ]
    return "\n".join(lines)


def _clean(value: Any) -> Any:
    # NaN from numpy/pandas means "missing" in our rows; Arrow must see None for nullable fields.
    if value is None:
        return None
    if isinstance(value, float) and math.isnan(value):
        return None
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        return _clean(value.item())
    return value


def validate_rows(rows: Iterable[Mapping[str, Any]]) -> pa.Table:
    """Check rows against :data:`SCHEMA` and return them as an Arrow table.

    Raises :class:`DatasetError` naming the first offending column: an unknown or missing column,
    a null in a required column, a value of the wrong type, or an out-of-vocabulary category.
    """
    rows = list(rows)
    known = set(COLUMN_NAMES)
    columns: dict[str, list[Any]] = {name: [] for name in COLUMN_NAMES}
    for i, row in enumerate(rows):
        extra = set(row) - known
        if extra:
            raise DatasetError(f"row {i}: unknown column(s) {sorted(extra)}")
        for name in COLUMN_NAMES:
            columns[name].append(_clean(row.get(name)))
    for field in SCHEMA:
        if not field.nullable and any(v is None for v in columns[field.name]):
            raise DatasetError(f"column '{field.name}' must not be null")
    arrays = []
    for field in SCHEMA:
        try:
            arrays.append(pa.array(columns[field.name], type=field.type))
        except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError) as exc:
            raise DatasetError(f"column '{field.name}': {exc}") from None
    table = pa.Table.from_arrays(arrays, schema=SCHEMA)
    _check_vocabulary(table)
    return table


def _check_vocabulary(table: pa.Table) -> None:
    for name, allowed in (
        ("algorithm", ALGORITHMS),
        ("task", TASKS),
        ("direction", DIRECTIONS),
        ("status", STATUSES),
        ("kind", KINDS),
    ):
        bad = set(table.column(name).to_pylist()) - set(allowed)
        if bad:
            raise DatasetError(f"column '{name}': unknown value(s) {sorted(bad)}; expected one of {list(allowed)}")


def write_part(rows: Iterable[Mapping[str, Any]], out: str | os.PathLike, name: str | None = None) -> Path:
    """Validate ``rows`` and write them as one Parquet file under ``<out>/results/``.

    ``name`` is the file's stem (default: a random id). The file appears atomically: it is written
    to a temporary name and renamed, so readers and crashes never see half a file.
    """
    table = validate_rows(rows)
    results = Path(out) / RESULTS_DIR
    results.mkdir(parents=True, exist_ok=True)
    final = results / f"{name or uuid.uuid4().hex}.parquet"
    tmp = results / f".{final.name}.{uuid.uuid4().hex}.tmp"
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, final)
    finally:
        tmp.unlink(missing_ok=True)
    return final


def results_path(path: str | os.PathLike) -> Path:
    """The Parquet folder of a dataset given either the study folder or its ``results/`` folder."""
    path = Path(path)
    if path.is_dir() and (path / RESULTS_DIR).is_dir():
        return path / RESULTS_DIR
    return path


def _read_files(files: list[str], fs: pafs.FileSystem | None, path: Any) -> pa.Table:
    try:
        return pads.dataset(files, format="parquet", filesystem=fs).to_table()
    except (pa.ArrowInvalid, OSError) as exc:
        raise DatasetError(f"cannot read dataset {path}: {exc}") from None


def filesystem(out: str | os.PathLike) -> tuple[pafs.FileSystem, str]:
    """(filesystem, path inside it) of a local folder or a URI such as ``s3://bucket/prefix``."""
    text = str(out)
    if "://" in text:
        return pafs.FileSystem.from_uri(text)
    return pafs.LocalFileSystem(), str(Path(text).resolve())


def row_files(fs: pafs.FileSystem, folder: str) -> list[str]:
    """The Parquet files directly under ``folder``, sorted; hidden temporaries of a write skipped."""
    infos = fs.get_file_info(pafs.FileSelector(folder, allow_not_found=True))
    return sorted(
        i.path
        for i in infos
        if i.type == pafs.FileType.File and i.base_name.endswith(".parquet") and not i.base_name.startswith(".")
    )


def _read_uri(uri: str) -> pa.Table:
    """A dataset under a URI (``s3://bucket/study``, ``gs://...``, ``file://...``), through pyarrow.fs."""
    try:
        fs, root = filesystem(uri)
        root = root.rstrip("/")
        if fs.get_file_info(f"{root}/{RESULTS_DIR}").type == pafs.FileType.Directory:
            root = f"{root}/{RESULTS_DIR}"
        files = row_files(fs, root)
    except (pa.ArrowInvalid, OSError) as exc:
        raise DatasetError(f"cannot read dataset {uri}: {exc}") from None
    if not files:
        raise DatasetError(f"no dataset at {uri}")
    return _read_files(files, fs, uri)


def read_results(path: str | os.PathLike) -> pd.DataFrame:
    """Read a dataset (a study folder, its ``results/`` folder, or one Parquet file) into pandas.

    ``path`` may also be a URI (``s3://bucket/study``) that pyarrow's file systems understand.

    Missing optional columns (datasets written by older versions) are added as nulls; hidden
    temporary files of an interrupted write are ignored.
    """
    if "://" in str(path):
        table = _read_uri(str(path))
    else:
        source = results_path(path)
        if not source.exists():
            raise DatasetError(f"no dataset at {path}")
        files = [source] if source.is_file() else sorted(source.glob("*.parquet"))
        if not files:
            raise DatasetError(f"dataset {path} holds no Parquet files")
        table = _read_files([str(f) for f in files], None, path)
    frame = table.to_pandas()
    missing_required = [f.name for f in SCHEMA if not f.nullable and f.name not in frame.columns]
    if missing_required:
        raise DatasetError(f"dataset {path} lacks required column(s) {missing_required}")
    for field in SCHEMA:
        if field.name not in frame.columns:
            frame[field.name] = None
    return frame
