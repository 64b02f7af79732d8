"""Importers: other studies' published results translated into our results schema.

``shap-rlrobo``: the per-seed CSVs of the SHAP-RLROBO study (the paper this project reproduces),
one file per training environment, ``combined_<ENV>.csv``; ``<ENV>`` names the source engine's
environment (``Hopper-v5`` is MuJoCo, so the transfer is mj2pb; ``HopperMuJoCoEnv-v0`` is the
PyBullet port, so the transfer is pb2mj). The ``_averaged`` files are seed means and are skipped.
The rows are the paper's testbed (``testbed = "pybullet-gym"``): their PyBullet environment is the
port of pybullet-gym's that this project registers as ``shaprl/<Task>PyBulletGym-v0``, never the
twin; the original file name stays in the provenance.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd

from shaprl_ray.errors import DatasetError
from shaprl_ray.store.results import ResultStore
from shaprl_ray.store.schema import PUBLISHED_PROVENANCE
from shaprl_ray.vocab import HYPERPARAMETERS, INTEGER_HYPERPARAMETERS, engines_of, env_id

SHAP_RLROBO_COMMIT = "9dd2ef0"
SHAP_RLROBO_STUDY = "shap-rlrobo-exp3"
# The published study's budgets (paper, section 4; CrossEnvRLHyperparameter.py): at most 100k
# steps (its early stop can end training from 35k on: the study protocol "paper"), 10 evaluation
# episodes per engine.
SHAP_RLROBO_TRAIN_STEPS = 100_000
SHAP_RLROBO_EVAL_EPISODES = 10
SHAP_RLROBO_TESTBED = "pybullet-gym"

# Source-environment name in the file name -> (task, direction).
SHAP_RLROBO_ENVS: dict[str, tuple[str, str]] = {
    "InvertedPendulum-v5": ("InvertedPendulum", "mj2pb"),
    "HalfCheetah-v5": ("HalfCheetah", "mj2pb"),
    "Hopper-v5": ("Hopper", "mj2pb"),
    "Walker2d-v5": ("Walker2d", "mj2pb"),
    "InvertedPendulumMuJoCoEnv-v0": ("InvertedPendulum", "pb2mj"),
    "HalfCheetahMuJoCoEnv-v0": ("HalfCheetah", "pb2mj"),
    "HopperMuJoCoEnv-v0": ("Hopper", "pb2mj"),
    "Walker2DMuJoCoEnv-v0": ("Walker2d", "pb2mj"),
}
#: The published ``algorithm`` column's codes (the data set's README; CrossEnvRLHyperparameter.py's
#: order). Written out, not read from :data:`~shaprl_ray.vocab.ALGORITHMS`: the published files
#: never change, whatever the vocabulary gains.
SHAP_RLROBO_ALGORITHMS: Mapping[int, str] = {0: "PPO", 1: "A2C", 2: "DDPG", 3: "SAC"}
#: The published hyperparameter columns (Table 1's nine names as the study wrote them): a name the
#: vocabulary gains later is absent from these rows, not a column the files are asked for.
SHAP_RLROBO_HYPERPARAMETERS = (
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
SHAP_RLROBO_COLUMNS = (
    "algorithm",
    *SHAP_RLROBO_HYPERPARAMETERS,
    "train_reward",
    "train_reward_std",
    "test_reward",
    "test_reward_std",
    "seed_repetition",
    "seed_value",
    "generalization_gap",
)
_FILE = re.compile(r"^combined_(?P<env>.+)\.csv$")


def _env_ids(task: str, direction: str) -> tuple[str, str]:
    # The gymnasium ids of the paper's environments as this project registers them (pybullet-gym's
    # own ids, e.g. Walker2DMuJoCoEnv-v0, need gym 0.22 and pybulletgym).
    source, target = engines_of(direction)
    return env_id(task, source, SHAP_RLROBO_TESTBED), env_id(task, target, SHAP_RLROBO_TESTBED)


def shap_rlrobo_files(folder: str | os.PathLike) -> list[Path]:
    """The per-seed CSVs under ``folder`` (the data set's root or its ``exp3/`` folder), sorted."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"no folder {folder}")
    if (folder / "exp3").is_dir():
        folder = folder / "exp3"
    files = sorted(p for p in folder.glob("combined_*.csv") if not p.stem.endswith("_averaged"))
    if not files:
        raise DatasetError(f"{folder} holds no combined_<ENV>.csv files")
    return files


def _value(x: Any, integer: bool = False) -> Any:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return None
    return round(float(x)) if integer else float(x)


#: Version 1 of :func:`config_id`'s key: these names, in this order, each hashed with its value
#: (None where absent), and which of them are integers. Fixed for good: every id made is made so.
CONFIG_ID_V1 = SHAP_RLROBO_HYPERPARAMETERS
CONFIG_ID_V1_INTEGERS = ("n_steps", "buffer_size")


def _id_value(name: str, value: Any) -> Any:
    # A value as config_id hashes it: int or float by the name (version 1's own for its names).
    integers = CONFIG_ID_V1_INTEGERS if name in CONFIG_ID_V1 else INTEGER_HYPERPARAMETERS
    return _value(value, name in integers)


def config_id(task: str, direction: str, algorithm: str, hyperparameters: Mapping[str, Any]) -> str:
    """A stable id of one configuration: a hash of its context and hyperparameter values.

    The seeds of one configuration carry identical hyperparameters, so they share the id. The key
    is version 1's (:data:`CONFIG_ID_V1`); a hyperparameter the vocabulary gains later joins it
    only where the configuration sets it (``|name=value``, by name), so adding one to
    :data:`~shaprl_ray.vocab.HYPERPARAMETERS` changes no id made before, and two configurations
    that differ in it get two ids. A value's type does not matter: 512, 512.0 and numpy's 512 are
    one value. Raises :class:`DatasetError` for a name outside the vocabulary.
    """
    unknown = sorted(set(hyperparameters) - set(HYPERPARAMETERS))
    if unknown:
        raise DatasetError(f"config_id: unknown hyperparameter(s) {unknown}")
    values = {k: _id_value(k, v) for k, v in hyperparameters.items()}
    key = [task, direction, algorithm] + [f"{k}={values.get(k)!r}" for k in CONFIG_ID_V1]
    key += [f"{k}={values[k]!r}" for k in sorted(set(values) - set(CONFIG_ID_V1)) if values[k] is not None]
    return "srr-" + hashlib.sha1("|".join(key).encode()).hexdigest()[:12]


def shap_rlrobo_rows(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Rows of our schema from one ``combined_<ENV>.csv`` file.

    Raises :class:`DatasetError` for an unknown environment in the file name, a file that is no
    CSV, missing columns, a non-numeric value, a seed without a whole number, or an algorithm code
    outside :data:`SHAP_RLROBO_ALGORITHMS`.
    """
    path = Path(path)
    match = _FILE.match(path.name)
    if not match or match["env"] not in SHAP_RLROBO_ENVS:
        raise DatasetError(
            f"{path.name}: unknown environment; expected combined_<ENV>.csv with ENV in {sorted(SHAP_RLROBO_ENVS)}"
        )
    task, direction = SHAP_RLROBO_ENVS[match["env"]]
    source_env, target_env = _env_ids(task, direction)
    try:
        frame = pd.read_csv(path)
    except (pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path.name}: not a CSV file of the data set: {' '.join(str(exc).split())}") from None
    missing = [c for c in SHAP_RLROBO_COLUMNS if c not in frame.columns]
    if missing:
        raise DatasetError(f"{path.name}: missing column(s) {missing}")
    numbers = frame[list(SHAP_RLROBO_COLUMNS)].apply(pd.to_numeric, errors="coerce")
    words = [c for c in SHAP_RLROBO_COLUMNS if (numbers[c].isna() & frame[c].notna()).any()]
    if words:
        raise DatasetError(f"{path.name}: non-numeric value(s) in column(s) {words}")
    for column in ("seed_repetition", "seed_value"):
        if numbers[column].isna().any() or (numbers[column] % 1 != 0).any():
            raise DatasetError(f"{path.name}: {column}: every row needs a whole number (an empty or NaN one is there)")
    frame = frame.assign(**{c: numbers[c] for c in SHAP_RLROBO_COLUMNS})
    codes = set(frame["algorithm"].dropna().astype(int)) if len(frame) else set()
    if codes - set(SHAP_RLROBO_ALGORITHMS) or frame["algorithm"].isna().any():
        known = ", ".join(f"{code} {name}" for code, name in SHAP_RLROBO_ALGORITHMS.items())
        raise DatasetError(f"{path.name}: algorithm codes must be {known}; got {sorted(codes)}")
    provenance = f"{PUBLISHED_PROVENANCE}@{SHAP_RLROBO_COMMIT}:exp3/{path.name}"
    rows = []
    for record in frame.to_dict("records"):
        algorithm = SHAP_RLROBO_ALGORITHMS[int(record["algorithm"])]
        hp = {k: _value(record[k], k in INTEGER_HYPERPARAMETERS) for k in SHAP_RLROBO_HYPERPARAMETERS}
        cid = config_id(task, direction, algorithm, hp)
        rows.append(
            {
                "study": SHAP_RLROBO_STUDY,
                "trial_id": f"{cid}-r{int(record['seed_repetition'])}",
                "config_id": cid,
                "row_kind": "study",
                "algorithm": algorithm,
                "task": task,
                "direction": direction,
                "source_env": source_env,
                "target_env": target_env,
                "testbed": SHAP_RLROBO_TESTBED,
                "backend": "sb3",  # the paper's script trained with Stable-Baselines3
                "seed": int(record["seed_value"]),
                **hp,
                "train_steps": SHAP_RLROBO_TRAIN_STEPS,
                "eval_episodes": SHAP_RLROBO_EVAL_EPISODES,
                "j_source": _value(record["train_reward"]),
                "j_source_std": _value(record["train_reward_std"]),
                "j_target": _value(record["test_reward"]),
                "j_target_std": _value(record["test_reward_std"]),
                "gap": _value(record["generalization_gap"]),
                "status": "ok",
                "provenance": provenance,
            }
        )
    return rows


def published_data(checkout: str | os.PathLike) -> Path:
    """Where the SHAP-RLROBO per-seed results lie for the checkout at ``checkout``:
    ``$SHAPRL_SHARED/data/shap-rlrobo``, else ``shared/data/shap-rlrobo`` beside the checkout.

    The analysis scripts and benchmarks default ``--data`` to it; the folder may not exist (a
    user's clone has none), which each of them reports in one line.
    """
    shared = os.environ.get("SHAPRL_SHARED")
    return (Path(shared) if shared else Path(checkout).resolve().parent / "shared") / "data" / "shap-rlrobo"


def import_shap_rlrobo(folder: str | os.PathLike, out: str | os.PathLike) -> list[str]:
    """Import every per-seed CSV under ``folder`` into the dataset ``out``; one Parquet part per file.

    Returns the written parts. Trial ids must be unique across the files (a duplicate means a file
    was copied twice), and ``out`` must not be a sweep's folder (one with a plan: a folder holds one
    study), else :class:`DatasetError`.
    """
    store = ResultStore(out)
    if store.has_plan():
        raise DatasetError(f"{store.location}: a sweep's folder (it has a plan); import into a folder of its own")
    files = shap_rlrobo_files(folder)
    per_file = [(f, shap_rlrobo_rows(f)) for f in files]
    seen: set[str] = set()
    for f, rows in per_file:
        ids = {r["trial_id"] for r in rows}
        if len(ids) < len(rows) or ids & seen:
            raise DatasetError(f"{f.name}: duplicate (configuration, seed repetition) rows")
        seen |= ids
    return [store.write_rows(rows, name=f"shap-rlrobo-{f.stem}") for f, rows in per_file if rows]
