"""Episode lengths and returns of the paper's PyBullet environments under zero and random actions.

For each task, ``shaprl/<Task>PyBulletGym-v0`` beside gymnasium's ``<Task>-v5`` in the same run:
episodes with the zero action and with uniform random actions over the action space, seeds 0..N-1
(through ``gymnasium.make``, so the 1000-step TimeLimit applies). These say what a policy that
learned nothing scores in each, and show the shorter, harsher episodes of pybullet-gym's Hopper
(U(-0.1, 0.1) on its pitch at reset against a 0.2 rad termination). Usage::

    nice -n 10 python benchmarks/bench_pybullet_gym_episodes.py [--episodes 20]

Writes ``benchmarks/results/pybullet_gym_episodes.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
from typing import Any

import gymnasium as gym
import numpy as np
from _common import RESULTS, machine_info, write_result

import shaprl_ray.envs.pybullet_gym  # noqa: F401  (registers the paper's environments)
from shaprl_ray.common import markdown_table
from shaprl_ray.vocab import env_id, tasks_in


def episodes(gym_id: str, policy: str, n: int) -> dict[str, float]:
    """Mean, min and max episode length (steps) and mean return of ``n`` episodes."""
    env = gym.make(gym_id)
    space: Any = env.action_space
    rng = np.random.default_rng(0)
    lengths, returns = [], []
    for seed in range(n):
        env.reset(seed=seed)
        env.action_space.seed(seed)
        done, length, ret = False, 0, 0.0
        while not done:
            action = (
                np.zeros(space.shape, dtype=np.float32)
                if policy == "zero"
                else rng.uniform(space.low, space.high).astype(np.float32)
            )
            _, reward, terminated, truncated, _ = env.step(action)
            done, length, ret = terminated or truncated, length + 1, ret + float(reward)
        lengths.append(length)
        returns.append(ret)
    env.close()
    return {
        "mean_length": float(np.mean(lengths)),
        "min_length": int(min(lengths)),
        "max_length": int(max(lengths)),
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args()
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")
    machine = machine_info()
    results, rows = [], []
    for task in tasks_in("pybullet-gym"):
        for policy in ("zero", "random"):
            for engine, gym_id in (
                ("pybullet-gym", env_id(task, "pybullet", "pybullet-gym")),
                ("mujoco v5", env_id(task, "mujoco")),
            ):
                r = {
                    "task": task,
                    "policy": policy,
                    "engine": engine,
                    "env_id": gym_id,
                    **episodes(gym_id, policy, args.episodes),
                }
                results.append(r)
                rows.append(
                    [
                        task,
                        policy,
                        engine,
                        f"{r['mean_length']:.1f}",
                        f"{r['min_length']}-{r['max_length']}",
                        f"{r['mean_return']:.1f} ± {r['std_return']:.1f}",
                    ]
                )
                print(" | ".join(rows[-1]), flush=True)
    md = markdown_table(
        ["task", "actions", "environment", "mean length", "range", "return (mean ± std)"], rows, "lllrrr"
    )
    path = write_result("pybullet_gym_episodes", {"episodes": args.episodes, "results": results, "machine": machine})
    (RESULTS / "pybullet_gym_episodes.md").write_text(
        f"Episodes of {args.episodes} seeds each (`python benchmarks/bench_pybullet_gym_episodes.py`):\n\n{md}\n"
    )
    print(md)
    print(f"written to {path}")


if __name__ == "__main__":
    main()
