"""A small, reproducible slice of the paper's published configurations, to train again.

    python analysis/reproduction_slice.py [--data DIR] [--out analysis/results/reproduction_slice.json] [--per-cell 3]

Reads the SHAP-RLROBO per-seed results (``exp3/combined_<ENV>.csv``; ``--data`` or
``$SHAPRL_SHARED/data/shap-rlrobo``, by default ``../shared/data/shap-rlrobo`` beside the
repository) and picks, for PPO and A2C on InvertedPendulum and Hopper in both directions (8
cells), ``--per-cell`` configurations spread over the cell's published gap range: the distinct
values of the configurations' mean gaps over their 3 seeds are sorted, those at the quantiles
(2i + 1) / (2 per-cell) (1/6, 1/2, 5/6 for 3) are taken, each with its first configuration in
hyperparameter order. Distinct values, because many InvertedPendulum configurations share a gap
of exactly 0 (both engines' returns equal) and would otherwise fill a cell. For each it writes the hyperparameters
and the 3 published seeds with their J_source, J_target (mean return over 10 episodes, and its
std) and gap, nothing else of the published data. Without the data it says so and writes nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd

from shaprl_ray.store.importers import published_data

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
ALGORITHMS = {0: "PPO", 1: "A2C"}  # the published files' algorithm codes
HYPERPARAMETERS = {
    "PPO": ("learning_rate", "gamma", "clip_range", "n_steps"),
    "A2C": ("learning_rate", "gamma", "gae_lambda", "vf_coef"),
}
INTEGER = {"n_steps"}
TASKS = ("InvertedPendulum", "Hopper")
# direction -> (file of its source environment, source env id, target env id) per task; the ids are
# those the published files and the paper's script use (pybullet-gym's for PyBullet).
PYBULLET_GYM = {"InvertedPendulum": "InvertedPendulumMuJoCoEnv-v0", "Hopper": "HopperMuJoCoEnv-v0"}
PUBLISHED = "repository engineerkong/SHAP-RLROBO, commit 9dd2ef0, results_experiments/exp3/combined_<ENV>.csv"


def cell_envs(task: str, direction: str) -> tuple[str, str]:
    """(source, target) environment ids of a cell, as the paper named them."""
    mujoco, pybullet = f"{task}-v5", PYBULLET_GYM[task]
    return (mujoco, pybullet) if direction == "mj2pb" else (pybullet, mujoco)


def quantile_positions(n: int, k: int) -> list[int]:
    """Indices into n sorted items at the quantiles (2i + 1) / 2k, i < k (the k bins' middles)."""
    return [min(n - 1, int((2 * i + 1) * n / (2 * k))) for i in range(k)]


def select(rows: pd.DataFrame, algorithm: str, per_cell: int) -> list[dict]:
    """The ``per_cell`` configurations of one cell spread over its mean gaps, with their seeds."""
    names = list(HYPERPARAMETERS[algorithm])
    configs = (
        rows.groupby(names, dropna=False)["generalization_gap"]
        .agg(["mean", "size"])
        .reset_index()
        .sort_values(["mean", *names], kind="mergesort")
        .reset_index(drop=True)
    )
    if (configs["size"] != 3).any():
        raise ValueError(f"{algorithm}: every configuration should have 3 seeds, found {sorted(set(configs['size']))}")
    first = configs.drop_duplicates("mean").reset_index()  # "index": the rank among all configurations
    picked = []
    for position in quantile_positions(len(first), per_cell):
        rank, config = int(first.loc[position, "index"]), first.iloc[position]
        seeds = rows[(rows[names] == config[names]).all(axis=1)].sort_values("seed_repetition")
        hyper = {n: (int(config[n]) if n in INTEGER else float(config[n])) for n in names}
        picked.append(
            {
                "hyperparameters": hyper,
                "gap_rank": f"{rank + 1} of {len(configs)} by mean gap",
                "published_mean_gap": float(config["mean"]),
                "published": [
                    {
                        "seed_repetition": int(r.seed_repetition),
                        "seed": int(r.seed_value),
                        "j_source": float(r.train_reward),
                        "j_source_std": float(r.train_reward_std),
                        "j_target": float(r.test_reward),
                        "j_target_std": float(r.test_reward_std),
                        "gap": float(r.generalization_gap),
                    }
                    for r in seeds.itertuples()
                ],
            }
        )
    return picked


def build(data: Path, per_cell: int) -> dict:
    cells = []
    for task in TASKS:
        for direction in ("mj2pb", "pb2mj"):
            source, target = cell_envs(task, direction)
            path = data / "exp3" / f"combined_{source}.csv"
            if not path.is_file():
                raise FileNotFoundError(f"{path} is missing")
            table = pd.read_csv(path)
            for code, algorithm in ALGORITHMS.items():
                for config in select(table[table["algorithm"] == code], algorithm, per_cell):
                    cells.append(
                        {
                            "algorithm": algorithm,
                            "task": task,
                            "direction": direction,
                            "source_env": source,
                            "target_env": target,
                            **config,
                        }
                    )
    return {
        "source": PUBLISHED,
        "selection": (
            f"per (algorithm, task, direction): the configurations at the quantiles (2i + 1) / "
            f"{2 * per_cell}, i < {per_cell}, of the distinct values of the configurations' mean published "
            f"gap over their 3 seeds (the first configuration in hyperparameter order for each value)"
        ),
        "returns": (
            "J = mean return of the final policy over 10 deterministic evaluation episodes; gap = J_source - J_target"
        ),
        "configurations": cells,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", help="the published data set (holds exp3/); default: $SHAPRL_SHARED/data/shap-rlrobo")
    p.add_argument("--out", default=str(RESULTS / "reproduction_slice.json"))
    p.add_argument("--per-cell", type=int, default=3, help="configurations per (algorithm, task, direction)")
    args = p.parse_args(argv)
    if args.per_cell < 1:
        p.error("--per-cell must be at least 1")
    data = Path(args.data) if args.data else published_data(HERE.parent)
    if not (data / "exp3").is_dir():
        print(f"reproduction_slice: no published data at {data} (set --data or SHAPRL_SHARED); nothing written")
        return 2 if args.data else 0
    try:
        slice_ = build(data, args.per_cell)
    except (FileNotFoundError, ValueError, KeyError) as e:
        print(f"reproduction_slice: error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(json.dumps(slice_, indent=1) + "\n")
    tmp.replace(out)  # never a half-written file
    print(f"{len(slice_['configurations'])} configurations written to {out}")
    for c in slice_["configurations"]:
        gaps = ", ".join(f"{s['gap']:.1f}" for s in c["published"])
        print(
            f"  {c['algorithm']:4} {c['task']:16} {c['direction']}  mean gap {c['published_mean_gap']:8.1f}  ({gaps})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
