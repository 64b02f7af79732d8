"""Steps per second of each PyBullet twin against its MuJoCo counterpart, in the same run.

Random actions, through ``gymnasium.make`` (so the TimeLimit, OrderEnforcing and
PassiveEnvChecker wrappers are included), resetting on episode end. Also measured: the twin's
floor, the time Bullet's ``stepSimulation`` alone takes per environment step in the same rollout
(so "ceiling" = MuJoCo's time per step over that floor is the most any Python around Bullet could
reach). Rates are per CPU second (``time.process_time``), so that other processes on a shared
machine stay out of the ratio. Targets: at least 0.5x MuJoCo for InvertedPendulum, Hopper and
Walker2d; HalfCheetah's is its ceiling: Bullet's five steps per environment step, each with
seven sweeps over the gears of its six rotors. Usage::

    nice -n 10 python benchmarks/bench_twins.py [--steps 5000] [--repeats 3]

Writes ``benchmarks/results/twins.json`` and ``twins.md``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

import shaprl_ray.envs as envs
from shaprl_ray.envs.bullet import pybullet
from shaprl_ray.envs.twin import TWIN_VERSION
from shaprl_ray.vocab import ENGINES


def steps_per_second(task: str, engine: str, steps: int) -> float:
    env = envs.make_env(task, engine)
    rng = np.random.default_rng(0)
    box = envs.action_box(env)
    actions = rng.uniform(box.low, box.high, (steps, *box.shape)).astype(np.float32)
    env.reset(seed=0)
    start = time.process_time()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    rate = steps / (time.process_time() - start)
    env.close()
    return rate


def bullet_floor_us(task: str, steps: int) -> float:
    """Microseconds per environment step spent in ``stepSimulation`` alone, timed call by call."""
    env = envs.make_env(task, "pybullet")
    spent = 0.0
    original = pybullet.stepSimulation

    def timed(**kwargs: Any) -> Any:
        nonlocal spent
        start = time.process_time()
        out = original(**kwargs)
        spent += time.process_time() - start
        return out

    rng = np.random.default_rng(0)
    env.reset(seed=0)
    pybullet.stepSimulation = timed  # the twin calls pybullet.stepSimulation(physicsClientId=...)
    try:
        box = envs.action_box(env)
        for action in rng.uniform(box.low, box.high, (steps, *box.shape)):
            _, _, terminated, truncated, _ = env.step(action.astype(np.float32))
            if terminated or truncated:
                env.reset()
    finally:
        pybullet.stepSimulation = original
    env.close()
    return 1e6 * spent / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3, help="best of N, interleaving the engines")
    args = parser.parse_args()
    rows: dict[str, dict[str, float]] = {}
    lines = [
        f"Twin version {TWIN_VERSION}; best of {args.repeats} x {args.steps} random-action steps. "
        "Regenerate: `nice -n 10 python benchmarks/bench_twins.py`.",
        "",
        "| task | MuJoCo steps/CPU s | twin steps/CPU s | twin / MuJoCo | Bullet floor µs/step | ceiling |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for task in envs.TASKS:
        best = {e: 0.0 for e in ENGINES}
        for _ in range(args.repeats):
            for engine in ENGINES:
                best[engine] = max(best[engine], steps_per_second(task, engine, args.steps))
        floor = min(bullet_floor_us(task, args.steps) for _ in range(args.repeats))
        mujoco_us = 1e6 / best["mujoco"]
        rows[task] = {
            "mujoco_steps_per_s": best["mujoco"],
            "twin_steps_per_s": best["pybullet"],
            "ratio": best["pybullet"] / best["mujoco"],
            "bullet_floor_us": floor,
            "ceiling": mujoco_us / floor,
        }
        r = rows[task]
        lines.append(
            f"| {task} | {r['mujoco_steps_per_s']:,.0f} | {r['twin_steps_per_s']:,.0f} | {r['ratio']:.2f} | "
            f"{floor:.0f} | {r['ceiling']:.2f} |"
        )
        print(lines[-1], flush=True)
    out = Path(__file__).parent / "results"
    (out / "twins.json").write_text(
        json.dumps(
            {"twin_version": TWIN_VERSION, "steps": args.steps, "repeats": args.repeats, "tasks": rows}, indent=1
        )
        + "\n"
    )
    (out / "twins.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"written to {out / 'twins.md'}")


if __name__ == "__main__":
    main()
