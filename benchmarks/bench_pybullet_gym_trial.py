"""Wall time of one reproduction trial: PPO and A2C, 100k steps, in the paper's PyBullet envs and in MuJoCo v5.

A trial as ``shaprl_ray.trial.run_trial`` runs it (``DummyVecEnv`` + ``Monitor``, ``MlpPolicy``,
one torch thread), with the hyperparameters of the first configuration that
``analysis/results/reproduction_slice.json`` picked for the cell, then 10 deterministic evaluation
episodes in the source and in the target environment. For each algorithm and task it trains once
in ``shaprl/<Task>PyBulletGym-v0`` (pb2mj) and once in ``<Task>-v5`` (mj2pb), so the two engines'
times come from the same run. The paper's script also ran an ``EvalCallback`` (5 episodes every
10% of training, in the source environment): 5 x the source evaluation, estimated here. Usage::

    nice -n 10 python benchmarks/bench_pybullet_gym_trial.py [--steps 100000] [--tasks InvertedPendulum Hopper]

Writes ``benchmarks/results/pybullet_gym_trial.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
from _common import REPO, RESULTS, machine_info, write_result
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import shaprl_ray.envs.pybullet_gym  # noqa: F401  (registers the paper's environments)
from shaprl_ray.common import markdown_table
from shaprl_ray.vocab import env_id, tasks_in

SLICE = REPO / "analysis" / "results" / "reproduction_slice.json"


def hyperparameters(algorithm: str, task: str, direction: str) -> dict:
    for c in json.loads(SLICE.read_text())["configurations"]:
        if (c["algorithm"], c["task"], c["direction"]) == (algorithm, task, direction):
            return c["hyperparameters"]
    raise KeyError(f"no configuration for {algorithm}/{task}/{direction} in {SLICE}")


def trial(algorithm: str, task: str, direction: str, steps: int, episodes: int) -> dict[str, Any]:
    ids = {"mujoco": env_id(task, "mujoco"), "pybullet-gym": env_id(task, "pybullet", "pybullet-gym")}
    source, target = ("mujoco", "pybullet-gym") if direction == "mj2pb" else ("pybullet-gym", "mujoco")
    params = hyperparameters(algorithm, task, direction)
    start = time.perf_counter()
    train_env = DummyVecEnv([lambda: Monitor(gym.make(ids[source]))])
    model = getattr(stable_baselines3, algorithm)("MlpPolicy", train_env, seed=0, device="cpu", verbose=0, **params)
    model.learn(total_timesteps=steps)
    train_s = time.perf_counter() - start
    out: dict[str, Any] = {
        "algorithm": algorithm,
        "task": task,
        "direction": direction,
        "source_env": ids[source],
        "target_env": ids[target],
        "hyperparameters": params,
        "train_steps": steps,
        "train_s": train_s,
        "train_steps_per_s": steps / train_s,
    }
    for side, engine in (("source", source), ("target", target)):
        env = DummyVecEnv([lambda engine=engine: Monitor(gym.make(ids[engine]))])  # type: ignore[misc]
        env.seed(0)
        t = time.perf_counter()
        returns, lengths = evaluate_policy(
            model, env, n_eval_episodes=episodes, deterministic=True, return_episode_rewards=True
        )
        out[f"eval_{side}_s"] = time.perf_counter() - t
        out[f"j_{side}"], out[f"ep_len_{side}"] = float(np.mean(returns)), float(np.mean(lengths))
        env.close()
    train_env.close()
    out["wall_s"] = time.perf_counter() - start
    out["eval_callback_s_estimate"] = 5 * out["eval_source_s"] * 5 / episodes  # 10 x 5 episodes
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes per engine")
    parser.add_argument("--tasks", nargs="+", default=["InvertedPendulum", "Hopper"], choices=tasks_in("pybullet-gym"))
    args = parser.parse_args()
    if args.steps < 1 or args.episodes < 1:
        parser.error("--steps and --episodes must be at least 1")
    torch.set_num_threads(1)
    machine = machine_info()
    results, rows = [], []
    for algorithm in ("PPO", "A2C"):
        for task in args.tasks:
            for direction in ("pb2mj", "mj2pb"):
                r = trial(algorithm, task, direction, args.steps, args.episodes)
                results.append(r)
                rows.append(
                    [
                        algorithm,
                        task,
                        r["source_env"],
                        f"{r['train_s']:.0f}",
                        f"{r['train_steps_per_s']:,.0f}",
                        f"{r['eval_source_s'] + r['eval_target_s']:.1f}",
                        f"{r['wall_s']:.0f}",
                        f"{r['eval_callback_s_estimate']:.0f}",
                        f"{r['j_source']:.0f} / {r['j_target']:.0f}",
                    ]
                )
                print(" | ".join(rows[-1]), flush=True)
    md = markdown_table(
        [
            "algorithm",
            "task",
            "trained in",
            "training s",
            "steps/s",
            "evaluation s (both)",
            "trial s",
            "+ EvalCallback s (est.)",
            "J source / target",
        ],
        rows,
        "lllrrrrrr",
    )
    path = write_result(
        "pybullet_gym_trial", {"steps": args.steps, "episodes": args.episodes, "results": results, "machine": machine}
    )
    (RESULTS / "pybullet_gym_trial.md").write_text(
        f"One trial of {args.steps:,} steps per row, one torch thread, `nice -n 10 python "
        f"benchmarks/bench_pybullet_gym_trial.py` ({machine['cpu_model']}, shared machine):\n\n{md}\n"
    )
    print(md)
    print(f"written to {path}")


if __name__ == "__main__":
    main()
