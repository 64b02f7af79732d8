"""Small results datasets with a known answer, written through the real schema (ResultStore.write_rows).

The gap is ``GAP_LR * log10(lr / 1e-4) - GAP_GAMMA * (gamma - 0.8) / 0.2`` plus an algorithm offset and
seed noise: learning_rate matters most, gamma less, every other hyperparameter not at all; a low
learning_rate with a high gamma gives the lowest gap. ``effect="algorithm"`` keeps only the
algorithm offsets (:data:`ALGORITHM_ONLY`: the algorithm explains everything), ``pure_noise`` none at all.

:func:`synthetic_summary` and :func:`synthetic_validation` build an analysis's summary and a validation's
report with nothing in them but the fields a test sets, for the tests of what reads them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from shaprl_ray.analysis.options import AnalysisOptions
from shaprl_ray.analysis.summary import (
    OptionsRecord,
    Provenance,
    StudyDescription,
    Summary,
    SurrogateSettings,
    TargetInfo,
    ValidationReport,
)
from shaprl_ray.store.results import ResultStore
from shaprl_ray.study.space import sample_table1
from shaprl_ray.vocab import ALGORITHMS

GAP_LR = 300.0
GAP_GAMMA = 100.0
OFFSET = {"PPO": 0.0, "A2C": 50.0, "DDPG": 100.0, "SAC": 150.0}
# Only the algorithm matters: on-policy low, off-policy high (path-dependent SHAP credits tau with the contrast).
ALGORITHM_ONLY = {"PPO": 0.0, "A2C": 50.0, "DDPG": 400.0, "SAC": 450.0}


def known_gap(algorithm: str, hp: dict) -> float:
    return GAP_LR * np.log10(hp["learning_rate"] / 1e-4) - GAP_GAMMA * (hp["gamma"] - 0.8) / 0.2 + OFFSET[algorithm]


def synthetic_rows(
    configs: int = 12,
    seeds: int = 2,
    algorithms=ALGORITHMS,
    contexts=(("Hopper", "mj2pb"), ("Hopper", "pb2mj")),
    noise: float = 10.0,
    seed: int = 0,
    pure_noise: bool = False,
    sensitivity: bool = False,
    effect: str = "known",
) -> list[dict]:
    """Rows with the known gap; ``sensitivity`` adds an S(theta) that grows with |gap| (Theorem 1's bound).

    :param effect: ``known`` (:func:`known_gap`) or ``algorithm`` (:data:`ALGORITHM_ONLY` offsets only).
    """
    rng = np.random.default_rng(seed)
    rows = []
    for a_i, algorithm in enumerate(algorithms):
        for c_i, (task, direction) in enumerate(contexts):
            for c, hp in enumerate(sample_table1(algorithm, configs, seed=seed + 100 * a_i + c_i)):
                cid = f"{algorithm}-{task}-{direction}-{c}"
                for s in range(seeds):
                    signal = known_gap(algorithm, hp) if effect == "known" else ALGORITHM_ONLY[algorithm]
                    gap = (0.0 if pure_noise else signal) + rng.normal(0, noise)
                    j_target = float(rng.uniform(0, 100))
                    rows.append(
                        {
                            "study": "synthetic",
                            "trial_id": f"{cid}-s{s}",
                            "config_id": cid,
                            "row_kind": "study",
                            "algorithm": algorithm,
                            "task": task,
                            "direction": direction,
                            "source_env": "Hopper-v5",
                            "target_env": "shaprl/HopperPyBullet-v5",
                            "testbed": "twin",
                            "seed": s,
                            **hp,
                            "train_steps": 1000,
                            "eval_episodes": 2,
                            "j_source": j_target + gap,
                            "j_target": j_target,
                            "gap": gap,
                            "status": "ok",
                            "provenance": "synthetic",
                            "sb3_version": "2.4.0",
                        }
                    )
                    if sensitivity:
                        rows[-1]["sensitivity"] = abs(gap) / 10 + float(rng.uniform(0, 5))
                        rows[-1]["sensitivity_json"] = '{"delta": 0.05, "episodes": 5}'
    return rows


def write_synthetic(path: Path, **kwargs) -> Path:
    ResultStore(path).write_rows(synthetic_rows(**kwargs), name="all")
    return path


def synthetic_summary(
    *, study: dict[str, Any] | None = None, options: dict[str, Any] | None = None, **fields: Any
) -> Summary:
    """An analysis's summary of one PPO scope on Hopper/mj2pb with nothing computed; ``study`` and
    ``options`` change fields of its study description and options record, ``fields`` the rest."""
    description: dict[str, Any] = {
        "studies": ["synthetic"],
        "provenance": ["shaprl-ray"],
        "n_rows": 0,
        "n_configs": 0,
        "algorithms": ["PPO"],
        "tasks": ["Hopper"],
        "directions": ["mj2pb"],
        "train_steps": [1000],
        "eval_episodes": [2],
        "seeds_per_config": 1.0,
        "versions": {},
    }
    record: dict[str, Any] = {
        "seed": 0,
        "folds": 5,
        "n_boot": 1,
        "scopes": ["algorithm"],
        "interaction_rows": None,
        "n_candidates": 1,
        "surrogate": SurrogateSettings(**AnalysisOptions().surrogate.__dict__),
    }
    defaults: dict[str, Any] = {
        "dataset": "data",
        "provenance": Provenance(shaprl_version=None, created="2026-01-01T00:00:00", command=[]),
        "study": StudyDescription(**{**description, **(study or {})}),
        "target": TargetInfo(name="gap", label="gap", lower_is_better=True),
        "options": OptionsRecord(**{**record, **(options or {})}),
        "surrogates": [],
        "rankings": {},
        "interactions": {},
        "lr_gamma_grid": {},
        "selections": [],
        "skipped": [],
    }
    return Summary(**{**defaults, **fields})


def synthetic_validation(**fields: Any) -> ValidationReport:
    """``shaprl validate``'s report of a complete validation that measured nothing; ``fields`` set what it did."""
    defaults: dict[str, Any] = {
        "analysis": "a",
        "dataset": None,
        "target": "gap",
        "lower_is_better": True,
        "space_source": "observed",
        "seeds": {},
        "complete": True,
        "missing_trials": [],
        "failure_rates": {},
        "arms": [],
        "selections": [],
        "verdicts": [],
        "warnings": [],
    }
    return ValidationReport(**{**defaults, **fields})
