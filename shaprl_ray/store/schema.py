"""The results schema: one row per trained policy, and the plan's rows (a prefix of it).

The schema is the contract between the sweep (which writes rows), the importers (which translate
other studies' results into it) and the analysis (which reads it). Rows pass :func:`validate_rows`
before they are written and again when they are read (:mod:`shaprl_ray.store.results`), so a row
that breaks the contract never reaches the analysis.

Datasets written by earlier versions are read through :func:`migrate`: renamed columns get their
new name, columns added since then read as null (``error_kind`` is derived, see there; ``budget``
is ``train_steps``: such a dataset holds each trial's final row only), and a row without a
``testbed`` gets the one it was made in: ``pybullet-gym`` for rows imported from the paper's
published results (whose PyBullet ids earlier importers wrote as the twin's; they are corrected),
``twin`` for the rest; a row without a ``backend`` was trained by Stable-Baselines3 (``sb3``).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc

from shaprl_ray.common import to_python
from shaprl_ray.errors import DatasetError
from shaprl_ray.vocab import (
    BACKENDS,
    DIRECTIONS,
    ERROR_KINDS,
    HYPERPARAMETERS,
    ROW_KINDS,
    SIDE_DIRECTIONS,
    STATUSES,
    TASKS,
    TESTBEDS,
    env_testbed,
)

# (name, type, nullable, meaning). The README's schema table is generated from this list.
COLUMNS: tuple[tuple[str, pa.DataType, bool, str], ...] = (
    ("study", pa.string(), False, "study name"),
    ("trial_id", pa.string(), False, "unique id of the trial within the study"),
    ("config_id", pa.string(), False, "id of the configuration; its seeds share it"),
    ("row_kind", pa.string(), False, "`study` for sampled trials, `validation` for trials of `shaprl validate`"),
    ("algorithm", pa.string(), False, "PPO, A2C, DDPG or SAC, or another SB3 or sb3-contrib class a study declared"),
    (
        "task",
        pa.string(),
        False,
        "a declared task (InvertedPendulum, HalfCheetah, Hopper, Walker2d...) or a declared testbed's",
    ),
    (
        "direction",
        pa.string(),
        False,
        "mj2pb (train MuJoCo, test PyBullet) or pb2mj; in a declared testbed a2b (train on side a) or b2a",
    ),
    ("source_env", pa.string(), False, "gymnasium id of the training environment"),
    ("target_env", pa.string(), False, "gymnasium id of the transfer environment"),
    (
        "source_env_digest",
        pa.string(),
        True,
        "digest of the training environment's kwargs and physics scales (12 hex of SHA-256; the same for "
        "the same environment); null in rows written before",
    ),
    ("target_env_digest", pa.string(), True, "the same digest of the transfer environment"),
    (
        "testbed",
        pa.string(),
        False,
        "`twin` (PyBullet twins of the v5 tasks), `pybullet-gym` (the paper's PyBullet environments) or the "
        "name of a testbed the study declared",
    ),
    (
        "backend",
        pa.string(),
        True,
        "whose learner trained the policy: `sb3` (Stable-Baselines3, PyTorch) or `sbx` (SBX, JAX); "
        "null in a lost trial's row",
    ),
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
    (
        "budget",
        pa.int64(),
        False,
        "training steps of the policy this row measured: train_steps in a trial's final row, fewer in a "
        "checkpoint's (one row per trial and checkpoint)",
    ),
    ("eval_episodes", pa.int64(), True, "evaluation episodes per engine"),
    ("j_source", pa.float64(), True, "mean episode return of the final policy in the source engine"),
    ("j_source_std", pa.float64(), True, "std of those returns"),
    ("j_target", pa.float64(), True, "mean episode return in the target engine"),
    ("j_target_std", pa.float64(), True, "std of those returns"),
    ("ep_len_source", pa.float64(), True, "mean episode length in the source engine, steps"),
    ("ep_len_target", pa.float64(), True, "mean episode length in the target engine, steps"),
    ("gap", pa.float64(), True, "j_source - j_target (the paper's generalization gap)"),
    ("sensitivity", pa.float64(), True, "S(theta) = ||grad_omega J|| at the source physics (optional)"),
    ("sensitivity_se", pa.float64(), True, "standard error of S(theta), from the partials' covariance"),
    ("sensitivity_debiased", pa.float64(), True, "S(theta) with the evaluation noise's inflation removed"),
    ("sensitivity_j0", pa.float64(), True, "mean return at the unperturbed source physics (S(theta)'s episodes)"),
    ("sensitivity_curvature", pa.float64(), True, "norm of the second differences (J+ + J- - 2 J0) / delta^2"),
    ("sensitivity_json", pa.string(), True, "partial derivatives and noise of S(theta), JSON (optional)"),
    ("wall_s", pa.float64(), True, "wall time of the trial up to this row's measurement, seconds"),
    ("cpu_s", pa.float64(), True, "CPU time of the trial's process up to this row's measurement, seconds"),
    ("eval_cpu_s", pa.float64(), True, "CPU time of this row's evaluation in both engines, seconds"),
    ("steps_per_s", pa.float64(), True, "training environment steps per second"),
    ("status", pa.string(), False, "ok, failed (the trial failed: data) or lost (infrastructure lost it: no data)"),
    ("error", pa.string(), True, "why a failed or lost trial has no measurement"),
    (
        "error_kind",
        pa.string(),
        True,
        "null if ok; trial if failed; if lost, what lost it: worker_died, node_died, oom, preempted, io, "
        "exception or attempts",
    ),
    (
        "model_path",
        pa.string(),
        True,
        "saved SB3 model, if the study saves models: `models/<trial_id>-<nonce>.zip`, relative to the study folder",
    ),
    ("model_sha256", pa.string(), True, "SHA-256 of that model's zip, recorded when it was written"),
    (
        "model_seal",
        pa.string(),
        True,
        "HMAC-SHA256 of the zip's name and digest under the model key of the user whose sweep wrote it; "
        "`--study-dir` loads only models whose seal checks",
    ),
    ("attempts", pa.int64(), True, "starts of this trial so far, over every run on the folder"),
    ("node_id", pa.string(), True, "Ray node id of the node the trial ran on"),
    ("hostname", pa.string(), True, "host name of that node (an EC2 instance's, a Kubernetes pod's)"),
    ("provenance", pa.string(), False, "who produced the row: shaprl-ray or an importer's source"),
    ("twin_version", pa.string(), True, "physics version of the PyBullet twin the row used; null where it used none"),
    ("shaprl_version", pa.string(), True, "shaprl-ray version that trained the policy"),
    (
        "code_commit",
        pa.string(),
        True,
        "git commit of the code that trained the policy (-dirty: changed); null if unknown",
    ),
    ("image", pa.string(), True, "container image the trial ran in (SHAPRL_IMAGE, set by cluster.yaml and the RayJob)"),
    ("sb3_version", pa.string(), True, "stable-baselines3 version"),
    ("backend_version", pa.string(), True, "version of the backend's library: stable-baselines3's or sbx-rl's"),
    ("jax_version", pa.string(), True, "jax version of an `sbx` row; null for `sb3`"),
    ("torch_version", pa.string(), True, "torch version"),
    ("gymnasium_version", pa.string(), True, "gymnasium version"),
    ("mujoco_version", pa.string(), True, "mujoco version"),
    ("pybullet_version", pa.string(), True, "pybullet version"),
)

SCHEMA = pa.schema([pa.field(name, typ, nullable=nullable) for name, typ, nullable, _ in COLUMNS])
COLUMN_NAMES = tuple(SCHEMA.names)

#: A plan row: the trial's identity, its Table 1 values and its budgets (the row's first columns).
IDENTITY = (
    "study",
    "trial_id",
    "config_id",
    "row_kind",
    "algorithm",
    "task",
    "direction",
    "source_env",
    "target_env",
    "seed",
)
PLAN_COLUMNS = (*IDENTITY, *HYPERPARAMETERS, "train_steps", "eval_episodes")
PLAN_SCHEMA = pa.schema([SCHEMA.field(name) for name in PLAN_COLUMNS])
#: What a trial measures: null in a failed row, whatever the trial got as far as measuring.
MEASURED = (
    "j_source",
    "j_source_std",
    "j_target",
    "j_target_std",
    "ep_len_source",
    "ep_len_target",
    "gap",
    "sensitivity",
    "sensitivity_se",
    "sensitivity_debiased",
    "sensitivity_j0",
    "sensitivity_curvature",
    "sensitivity_json",
)
#: Columns renamed since the first release: old name -> new name.
RENAMED = {"kind": "row_kind"}
#: Columns added since the first release, as a file written before them reads: the column's value
#: for a row of shaprl-ray's own (provenance ``shaprl-ray``), and null for an imported row.
ADDED_WITH_DEFAULT = {"twin_version": "1"}  # 0.1.0 trained in the first twin
#: Columns that, where a row lacks them, take another column's value: a row without a ``budget``
#: is its trial's final row (written before checkpoints, or by a writer that has none).
DEFAULT_FROM = {"budget": "train_steps"}
#: The categorical columns and their vocabulary. A declared testbed names its own tasks: a row of a
#: built-in testbed (:data:`~shaprl_ray.vocab.TESTBEDS`) must name a declared task
#: (:data:`BUILTIN_CATEGORIES`), one of a study's own testbed any task name.
CATEGORIES = {
    "direction": (*DIRECTIONS, *SIDE_DIRECTIONS),
    "status": STATUSES,
    "row_kind": ROW_KINDS,
    "error_kind": ERROR_KINDS,
    "backend": BACKENDS,
}
#: The vocabulary of the rows of a built-in testbed.
BUILTIN_CATEGORIES = {"task": TASKS, "direction": tuple(DIRECTIONS)}
#: Provenance prefix of rows imported from the paper's published results (made in its testbed).
PUBLISHED_PROVENANCE = "shap-rlrobo"
#: The error of a row that shaprl-ray 0.1.0 wrote for a trial whose worker kept dying: the
#: infrastructure's loss, recorded then as ``failed`` (see :func:`migrate`).
LEGACY_LOST_PREFIX = "worker failed after"


def failed_row(row: Mapping[str, Any], error: str) -> dict[str, Any]:
    """``row`` as a failed trial's final row: ``status = "failed"``, ``error_kind = "trial"``,
    ``error`` (at most 2,000 characters), and every :data:`MEASURED` column null, so no partial
    measurement reaches the dataset. A plan row's ``testbed`` follows from its environment ids."""
    testbed = row.get("testbed") or env_testbed(row["source_env"], row["target_env"])
    return {
        **row,
        "budget": row["train_steps"],
        "testbed": testbed,
        "status": "failed",
        "error": error[:2000],
        "error_kind": "trial",
        **dict.fromkeys(MEASURED),
    }


def lost_row(row: Mapping[str, Any], error: str, error_kind: str) -> dict[str, Any]:
    """``row`` as the row of a trial the infrastructure lost: ``status = "lost"``, ``error_kind``
    (one of :data:`~shaprl_ray.vocab.ERROR_KINDS` but ``trial``), ``error`` (at most 2,000
    characters) and no measurement. The analysis never uses it; a rerun trains the trial again."""
    if error_kind == "trial" or error_kind not in ERROR_KINDS:
        raise ValueError(f"not the kind of an infrastructure loss: {error_kind!r}")
    testbed = row.get("testbed") or env_testbed(row["source_env"], row["target_env"])
    return {
        **row,
        "budget": row["train_steps"],
        "testbed": testbed,
        "status": "lost",
        "error": error[:2000],
        "error_kind": error_kind,
        **dict.fromkeys(MEASURED),
    }


def schema_markdown() -> str:
    """The schema as the Markdown table the README shows (a test keeps the two equal)."""
    lines = ["| column | type | nullable | meaning |", "|---|---|---|---|"]
    lines += [
        f"| `{name}` | {typ} | {'yes' if nullable else 'no'} | {meaning} |" for name, typ, nullable, meaning in COLUMNS
    ]
    return "\n".join(lines)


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
            value = row.get(name)
            if value is None and name in DEFAULT_FROM:
                value = row.get(DEFAULT_FROM[name])
            columns[name].append(to_python(value))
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
    check_table(table)
    return table


def check_table(table: pa.Table, schema: pa.Schema = SCHEMA) -> None:
    """Raise :class:`DatasetError` unless ``table`` has ``schema``'s types, nulls and vocabulary.

    :param schema: :data:`SCHEMA` for result rows, :data:`PLAN_SCHEMA` for a plan
    """
    for field in schema:
        if field.name not in table.column_names:
            raise DatasetError(f"missing column '{field.name}'")
        column = table.column(field.name)
        if column.type != field.type and not pa.types.is_null(column.type):
            raise DatasetError(f"column '{field.name}': type {column.type}, expected {field.type}")
        if not field.nullable and column.null_count:
            raise DatasetError(f"column '{field.name}' must not be null")
    for name, allowed in CATEGORIES.items():
        if name not in schema.names:
            continue
        bad = set(table.column(name).to_pylist()) - set(allowed) - {None}  # nulls: checked above
        if bad:
            raise DatasetError(f"column '{name}': unknown value(s) {sorted(bad)}; expected one of {list(allowed)}")
    if "testbed" in table.column_names:
        builtin = table.filter(pc.is_in(table.column("testbed"), pa.array(TESTBEDS)))
        for name, allowed in BUILTIN_CATEGORIES.items():
            if name in builtin.column_names:
                bad = set(builtin.column(name).to_pylist()) - set(allowed) - {None}
                if bad:
                    raise DatasetError(
                        f"column '{name}': unknown value(s) {sorted(bad)} in testbed "
                        f"{'/'.join(TESTBEDS)}; expected one of {list(allowed)}"
                    )


def migrate(table: pa.Table) -> pa.Table:
    """``table`` in today's schema: renamed columns get their new name, missing nullable ones null.

    Columns the schema does not know are dropped; a missing required column is left missing, for
    :func:`check_table` to name. Rows written before ``error_kind`` existed get it from what they
    say: a failed row is the trial's failure (``trial``), except the rows 0.1.0 wrote for trials
    whose worker kept dying (their error starts with :data:`LEGACY_LOST_PREFIX`), which were the
    infrastructure's loss and read as ``status = "lost"``, ``error_kind = "worker_died"``. A table
    without ``testbed`` gets it from each row's provenance; one without ``backend`` is ``sb3``.
    """
    table = table.rename_columns([RENAMED.get(name, name) for name in table.column_names])
    if "error_kind" not in table.column_names and {"status", "error"} <= set(table.column_names):
        table = _derive_error_kind(table)
    if "testbed" not in table.column_names:
        table = _add_testbed(table)
    for name, source in DEFAULT_FROM.items():
        if name not in table.column_names and source in table.column_names:
            table = table.append_column(name, table.column(source))
    if "backend" not in table.column_names:
        table = _add_backend(table)
    columns, fields = [], []
    for field in SCHEMA:
        if field.name in table.column_names:
            column = table.column(field.name)
            if pa.types.is_null(column.type) or (column.type != field.type and _castable(column.type, field.type)):
                column = column.cast(field.type)
        elif field.name in ADDED_WITH_DEFAULT and "provenance" in table.column_names:
            native = pc.equal(table.column("provenance"), "shaprl-ray")
            if field.name == "twin_version":  # rows of the paper's testbed used no twin
                native = pc.and_(native, pc.equal(table.column("testbed"), "twin"))
            column = pc.if_else(
                native, pa.scalar(ADDED_WITH_DEFAULT[field.name], field.type), pa.scalar(None, field.type)
            )
        elif field.nullable:
            column = pa.nulls(len(table), field.type)
        else:
            continue
        columns.append(column)
        fields.append(pa.field(field.name, column.type, nullable=field.nullable))
    return pa.Table.from_arrays(columns, schema=pa.schema(fields))


def _derive_error_kind(table: pa.Table) -> pa.Table:
    status = table.column("status").cast(pa.string())
    error = table.column("error").cast(pa.string())
    failed = pc.equal(status, "failed")
    lost = pc.and_(failed, pc.fill_null(pc.starts_with(error, LEGACY_LOST_PREFIX), False))
    kind = pc.if_else(lost, "worker_died", pc.if_else(failed, "trial", pa.scalar(None, pa.string())))
    table = table.set_column(table.schema.get_field_index("status"), "status", pc.if_else(lost, "lost", status))
    return table.append_column("error_kind", kind)


def _add_testbed(table: pa.Table) -> pa.Table:
    """Rows written before the ``testbed`` column: imported published rows are ``pybullet-gym``,
    with their PyBullet ids (written as the twin's ``shaprl/<Task>PyBullet-v5``) corrected to the
    paper's environments (``shaprl/<Task>PyBulletGym-v0``); every other row is ``twin``."""
    if "provenance" in table.column_names:
        provenance = table.column("provenance").cast(pa.string())
        published = pc.fill_null(pc.starts_with(provenance, PUBLISHED_PROVENANCE), False)
    else:
        published = pa.array([False] * len(table))
    for name in ("source_env", "target_env"):
        if name in table.column_names:
            ids = table.column(name).cast(pa.string())
            fixed = pc.replace_substring_regex(ids, r"^shaprl/(\w+)PyBullet-v5$", r"shaprl/\1PyBulletGym-v0")
            table = table.set_column(table.column_names.index(name), name, pc.if_else(published, fixed, ids))
    return table.append_column("testbed", pc.if_else(published, "pybullet-gym", "twin"))


def _add_backend(table: pa.Table) -> pa.Table:
    """Rows written before the ``backend`` column, the published rows among them, were all trained
    by Stable-Baselines3: ``sb3``, at the version their ``sb3_version`` says."""
    table = table.append_column("backend", pa.array(["sb3"] * len(table), pa.string()))
    if "sb3_version" in table.column_names and "backend_version" not in table.column_names:
        table = table.append_column("backend_version", table.column("sb3_version"))
    return table


def _family(t: pa.DataType) -> str:
    if pa.types.is_integer(t) or pa.types.is_floating(t):
        return "number"
    if pa.types.is_string(t) or pa.types.is_large_string(t) or pa.types.is_string_view(t):
        return "string"
    return str(t)


def _castable(source: pa.DataType, target: pa.DataType) -> bool:
    # Files written by pandas rather than by the store: integers stored as floats (a column with
    # nulls) and large or view strings read back as the schema's types; a lossy cast still fails.
    return _family(source) == _family(target)
