"""Steps per second of each PyBullet twin against its MuJoCo counterpart, in the same run.

Random actions, through ``gymnasium.make`` (so the TimeLimit, OrderEnforcing and
PassiveEnvChecker wrappers are included), resetting on episode end. Target: each twin at least
half its MuJoCo counterpart's rate. Usage::

    python benchmarks/bench_twins.py [--steps 5000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

import shaprl_ray.envs as envs


def steps_per_second(task: str, engine: str, steps: int) -> float:
    env = envs.make_env(task, engine)
    rng = np.random.default_rng(0)
    actions = rng.uniform(env.action_space.low, env.action_space.high, (steps, *env.action_space.shape)).astype(
        np.float32
    )
    env.reset(seed=0)
    start = time.perf_counter()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    rate = steps / (time.perf_counter() - start)
    env.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3, help="best of N, interleaving the engines")
    args = parser.parse_args()
    lines = ["| task | MuJoCo steps/s | PyBullet twin steps/s | twin / MuJoCo |", "|---|---:|---:|---:|"]
    for task in envs.TASKS:
        best = {e: max(steps_per_second(task, e, args.steps) for _ in range(args.repeats)) for e in envs.ENGINES}
        ratio = best["pybullet"] / best["mujoco"]
        lines.append(f"| {task} | {best['mujoco']:,.0f} | {best['pybullet']:,.0f} | {ratio:.2f} |")
        print(lines[-1], flush=True)
    out = Path(__file__).parent / "results" / "twins.md"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"written to {out}")


if __name__ == "__main__":
    main()
