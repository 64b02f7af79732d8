"""Core-hours of the ``paper`` study, from training and evaluation rates measured on this machine.

For every algorithm (PPO, A2C, DDPG, SAC), task and engine, an agent with SB3's defaults (PPO with
``n_steps = 512`` so a short run holds several rollout + update cycles) trains on one torch thread
in ``DummyVecEnv([Monitor(env)])``, and its rate in training steps per second is measured:

- on-policy (PPO, A2C): over whole rollout + update cycles (``--on-steps``, a multiple of 512);
- off-policy (DDPG, SAC): only past ``learning_starts`` (SB3's default, 100 steps), where every
  environment step also takes a gradient step (``train_freq = 1``, ``gradient_steps = 1``,
  batch 256) — the gradient update, not the simulator, dominates their per-step cost, and the
  first 100 steps (random actions, no updates) would overstate the rate.

Then the trained policy's evaluation rate (deterministic ``predict`` + ``step``) in both engines,
and, as the same-run baseline, the engine alone with random actions. A trial of the paper study is
``100,000 / training rate`` in its source engine plus 10 evaluation episodes in each engine, taken
at the 1,000-step time limit (an upper bound: falling policies end sooner; HalfCheetah never
does). 300 trials (100 configurations x 3 seeds) per algorithm x task x direction. Usage::

    python benchmarks/bench_core_hours.py [--on-steps 2048] [--off-steps 700] [--eval-steps 500]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import shaprl_ray.envs as envs
from shaprl_ray.vocab import ALGORITHMS, ENGINES, PAPER_TASKS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_result

from shaprl_ray.common import markdown_table

TRAIN_STEPS, EVAL_EPISODES, EPISODE_LIMIT, TRIALS_PER_CELL = 100_000, 10, 1000, 300
DIRECTIONS = {"mj2pb": ("mujoco", "pybullet"), "pb2mj": ("pybullet", "mujoco")}
OFF_POLICY = ("DDPG", "SAC")
EXTRA = {"PPO": {"n_steps": 512}}


class Mark(BaseCallback):
    """Clock readings at the start of training and at the first step past ``mark`` timesteps."""

    def __init__(self, mark: int) -> None:
        super().__init__()
        self.mark = mark
        self.t_start: tuple[float, float] = (0.0, 0.0)
        self.t_mark: tuple[float, float] | None = None
        self.n_mark = 0

    def _on_training_start(self) -> None:
        self.t_start = (time.perf_counter(), time.process_time())

    def _on_step(self) -> bool:
        if self.t_mark is None and self.num_timesteps > self.mark:
            self.t_mark, self.n_mark = (time.perf_counter(), time.process_time()), self.num_timesteps
        return True


def train_rate(algorithm: str, task: str, engine: str, steps: int) -> tuple[Any, dict[str, float]]:
    env = DummyVecEnv([lambda: Monitor(envs.make_env(task, engine))])
    model = getattr(stable_baselines3, algorithm)(
        "MlpPolicy", env, seed=0, device="cpu", verbose=0, **EXTRA.get(algorithm, {})
    )
    mark = Mark(model.learning_starts if algorithm in OFF_POLICY else 0)
    model.learn(total_timesteps=steps, callback=mark)
    end = (time.perf_counter(), time.process_time())
    env.close()
    if algorithm in OFF_POLICY and mark.t_mark is not None:
        since, n = mark.t_mark, model.num_timesteps - mark.n_mark
    else:
        since, n = mark.t_start, model.num_timesteps
    return model, {
        "train_steps_per_s": n / (end[0] - since[0]),
        "train_steps_per_cpu_s": n / (end[1] - since[1]),
        "train_steps_per_s_whole_run": model.num_timesteps / (end[0] - mark.t_start[0]),
        "measured_steps": n,
    }


def eval_rate(model: Any, task: str, engine: str, steps: int) -> dict[str, float]:
    env = DummyVecEnv([lambda: Monitor(envs.make_env(task, engine))])
    env.seed(0)
    obs = env.reset()
    t, c = time.perf_counter(), time.process_time()
    for _ in range(steps):
        action, _ = model.predict(obs, deterministic=True)
        obs, _, _, _ = env.step(action)  # a VecEnv resets itself at episode end
    rate = {"wall": steps / (time.perf_counter() - t), "cpu": steps / (time.process_time() - c)}
    env.close()
    return rate


def env_rate(task: str, engine: str, steps: int) -> dict[str, float]:
    env = envs.make_env(task, engine)
    space = env.action_space
    assert isinstance(space, gym.spaces.Box)
    actions = np.random.default_rng(0).uniform(space.low, space.high, (steps, *space.shape)).astype(np.float32)
    env.reset(seed=0)
    t, c = time.perf_counter(), time.process_time()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    rate = {"wall": steps / (time.perf_counter() - t), "cpu": steps / (time.process_time() - c)}
    env.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--on-steps", type=int, default=2048, help="PPO/A2C training steps per run")
    parser.add_argument("--off-steps", type=int, default=700, help="DDPG/SAC training steps per run (100 unmeasured)")
    parser.add_argument("--eval-steps", type=int, default=500)
    parser.add_argument("--algorithms", default=",".join(ALGORITHMS))
    parser.add_argument("--tasks", default=",".join(PAPER_TASKS))
    args = parser.parse_args()
    machine = machine_info()
    torch.set_num_threads(1)
    algorithms, tasks = args.algorithms.split(","), args.tasks.split(",")
    env_rates = {f"{t}/{e}": env_rate(t, e, args.eval_steps) for t in tasks for e in ENGINES}
    rates: dict[str, dict] = {}
    for algorithm in algorithms:
        for task in tasks:
            for engine in ENGINES:
                steps = args.off_steps if algorithm in OFF_POLICY else args.on_steps
                model, r = train_rate(algorithm, task, engine, steps)
                ev = {e: eval_rate(model, task, e, args.eval_steps) for e in ENGINES}
                base = env_rates[f"{task}/{engine}"]
                rates[f"{algorithm}/{task}/{engine}"] = {
                    **r,
                    "eval_steps_per_s": ev,
                    "env_steps_per_s": base,
                    "train_over_env_cpu": r["train_steps_per_cpu_s"] / base["cpu"],
                    "cpu_share": r["train_steps_per_s"] / r["train_steps_per_cpu_s"],
                }
                print(
                    f"{algorithm:4s} {task:16s} {engine:8s} train {r['train_steps_per_cpu_s']:7.0f} steps/CPU-s "
                    f"({r['train_steps_per_s']:6.0f}/s wall), eval {ev['mujoco']['cpu']:6.0f} / "
                    f"{ev['pybullet']['cpu']:6.0f} steps/CPU-s (mujoco / pybullet)",
                    flush=True,
                )

    def estimate(clock: str) -> dict:
        """Core-hours from steps per CPU second (``cpu``: a core of its own) or per wall second (``wall``)."""
        key = "train_steps_per_cpu_s" if clock == "cpu" else "train_steps_per_s"
        cells, per_algorithm, train, evaluation = {}, {a: 0.0 for a in algorithms}, 0.0, 0.0
        for algorithm in algorithms:
            for task in tasks:
                for direction, (source, target) in DIRECTIONS.items():
                    r = rates[f"{algorithm}/{task}/{source}"]
                    train_s = TRAIN_STEPS / r[key]
                    eval_s = sum(
                        EVAL_EPISODES * EPISODE_LIMIT / r["eval_steps_per_s"][e][clock] for e in (source, target)
                    )
                    cells[f"{algorithm}/{task}/{direction}"] = {
                        "train_s": train_s,
                        "eval_s_at_most": eval_s,
                        "trial_s": train_s + eval_s,
                    }
                    per_algorithm[algorithm] += TRIALS_PER_CELL * (train_s + eval_s) / 3600
                    train += TRIALS_PER_CELL * train_s / 3600
                    evaluation += TRIALS_PER_CELL * eval_s / 3600
        total = train + evaluation
        return {
            "core_hours": total,
            "core_hours_training": train,
            "core_hours_evaluation_at_most": evaluation,
            "core_hours_per_algorithm": per_algorithm,
            "mean_trial_s": total * 3600 / n_trials,
            "wall_days": {f"{c}_cores": total / c / 24 for c in (2, 16, 64)},
            "per_cell": cells,
        }

    n_trials = len(algorithms) * len(tasks) * len(DIRECTIONS) * TRIALS_PER_CELL
    cpu_est, wall_est = estimate("cpu"), estimate("wall")
    figures = {
        "trials": n_trials,
        "estimate_cpu_clock": cpu_est,
        "estimate_wall_clock_this_machine": wall_est,
        "wall_over_cpu": wall_est["core_hours"] / cpu_est["core_hours"],
        "assumptions": {
            "train_steps": TRAIN_STEPS,
            "eval_episodes_per_engine": EVAL_EPISODES,
            "eval_episode_steps": f"{EPISODE_LIMIT} (the time limit: an upper bound)",
            "trials_per_cell": TRIALS_PER_CELL,
            "torch_threads": 1,
            "clock": "cpu: steps per CPU second of the process (what a core of its own gives); "
            "wall: per wall second on this shared machine (slower by the CPU share it got)",
            "hyperparameters": "SB3 defaults (PPO n_steps=512); Table 1's values change PPO and A2C "
            "rates little (updates per step are fixed by epochs / batch size)",
            "off_policy": "rate measured past learning_starts=100, one gradient step per env step",
            "not_included": "Ray start-up and per-trial overhead (bench_overhead: ~0.03 s a trial)",
        },
    }
    body = []
    for algorithm in algorithms:
        for task in tasks:
            m, p = rates[f"{algorithm}/{task}/mujoco"], rates[f"{algorithm}/{task}/pybullet"]
            cm, cp = cpu_est["per_cell"][f"{algorithm}/{task}/mj2pb"], cpu_est["per_cell"][f"{algorithm}/{task}/pb2mj"]
            body.append(
                [
                    algorithm,
                    task,
                    f"{m['train_steps_per_cpu_s']:,.0f}",
                    f"{m['train_over_env_cpu']:.3f}",
                    f"{p['train_steps_per_cpu_s']:,.0f}",
                    f"{p['train_over_env_cpu']:.3f}",
                    f"{cm['trial_s']:,.0f} / {cp['trial_s']:,.0f}",
                ]
            )
    text = markdown_table(
        [
            "algorithm",
            "task",
            "MuJoCo train steps/CPU-s",
            "/ env alone",
            "PyBullet train steps/CPU-s",
            "/ env alone",
            "trial CPU-s mj2pb / pb2mj",
        ],
        body,
        align="llrrrrr",
    )
    summary = markdown_table(
        ["algorithm", "core-hours (CPU clock)", "(wall clock here)"],
        [
            [a, f"{h:,.0f}", f"{wall_est['core_hours_per_algorithm'][a]:,.0f}"]
            for a, h in cpu_est["core_hours_per_algorithm"].items()
        ]
        + [
            ["all", f"{cpu_est['core_hours']:,.0f}", f"{wall_est['core_hours']:,.0f}"],
            [
                "  of which evaluation (at most)",
                f"{cpu_est['core_hours_evaluation_at_most']:,.0f}",
                f"{wall_est['core_hours_evaluation_at_most']:,.0f}",
            ],
        ],
    )
    print()
    print(text)
    print()
    print(
        f"paper study, {n_trials:,} trials x {TRAIN_STEPS:,} steps + 2 x {EVAL_EPISODES} eval episodes "
        f"(<= {EPISODE_LIMIT} steps each): {cpu_est['core_hours']:,.0f} core-hours; "
        + ", ".join(f"{v:.1f} days on {k.split('_')[0]} cores" for k, v in cpu_est["wall_days"].items())
    )
    print(summary)
    path = write_result(
        "core_hours",
        {
            "benchmark": "core_hours",
            "machine": machine,
            "setup": {"on_steps": args.on_steps, "off_steps": args.off_steps, "eval_steps": args.eval_steps},
            "rates": rates,
            "env_rates": env_rates,
            "figures": figures,
            "table": text,
            "summary": summary,
        },
    )
    print(f"written to {path}")


if __name__ == "__main__":
    main()
