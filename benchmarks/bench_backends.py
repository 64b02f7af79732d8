"""SB3 against SBX: train steps per CPU second of every algorithm x task, in one run on one core.

The process pins itself to one core (``os.sched_setaffinity``) before anything starts a thread pool,
so torch, JAX's XLA and the simulators each run one compute thread there. For every algorithm and
task (MuJoCo, SB3's defaults; PPO with ``n_steps = 512`` as ``bench_core_hours.py``), both backends
train in turn, twice, in the order sb3, sbx, sbx, sb3, so a drift in the machine's load reaches
both alike; each rate is the two runs' total steps over their total CPU seconds, taken after the
warm-up (the first rollout and update of PPO and A2C; DDPG and SAC past ``learning_starts`` plus
50 steps), so JAX's one-time compilation is measured apart (``jit_cpu_s``, the first update's CPU
time over a later one's) and then added per trial to the projection. Each run also clocks its
updates (``model.train``), which gives the update's share of the CPU; the environment alone with
random actions gives the simulator's.

The compute limit: one SAC update's floating-point work at SB3's sizes (batch 256, [256, 256]
networks, two critics), counted layer by layer (forward 2 x in x out x batch per layer, backward
twice that; the target's and the actor loss's passes included), over this core's single-thread
float32 matrix-multiply rate (torch, 1024 x 1024, best of 5) is the most updates per second the
core could do; the SAC rate over it is the fraction reached.

The paper study's core-hours per backend: ``core_hours.json``'s per-cell trial seconds for SB3;
for SBX, each cell's training seconds over the cell's ratio (pb2mj cells: the ratio with PyBullet's
own step time in place of MuJoCo's) plus its evaluation at the measured evaluation ratio, plus the
compilation per trial. Usage::

    python benchmarks/bench_backends.py [--on-steps 1536] [--off-steps 500] [--tasks Hopper,...]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

# One core, before torch or JAX size a thread pool.
CORE = min(os.sched_getaffinity(0))
os.sched_setaffinity(0, {CORE})

import numpy as np  # noqa: E402
import torch  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

import shaprl_ray.envs as envs  # noqa: E402
from shaprl_ray.training.backends import (  # noqa: E402
    agent_class,
    backend_versions,
    configure_jax,
    xla_pool_threads,
)
from shaprl_ray.vocab import ALGORITHMS, TASKS  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, machine_info, write_result  # noqa: E402
from bench_core_hours import env_rate  # noqa: E402

from shaprl_ray.common import markdown_table  # noqa: E402

OFF_POLICY = ("DDPG", "SAC")
EXTRA = {"PPO": {"n_steps": 512}}
ORDER = ("sb3", "sbx", "sbx", "sb3")
GOALS = {"SAC": 2.0, "DDPG": 2.0, "PPO": 1.2, "A2C": 1.2}


class Clock(BaseCallback):
    """CPU time and steps from the end of the warm-up to the end of training."""

    def __init__(self, warm_steps: int) -> None:
        super().__init__()
        self.warm_steps = warm_steps
        self.start: tuple[float, int] | None = None

    def _on_rollout_start(self) -> None:
        if self.start is None and self.num_timesteps >= self.warm_steps:
            self.start = (time.process_time(), self.num_timesteps)

    def _on_step(self) -> bool:
        if self.start is None and self.num_timesteps >= self.warm_steps:
            self.start = (time.process_time(), self.num_timesteps)
        return True


def train_once(algorithm: str, task: str, backend: str, steps: int) -> tuple[Any, dict[str, float]]:
    """One training run: its measured steps and CPU seconds, and its updates' CPU seconds."""
    env = DummyVecEnv([lambda: Monitor(envs.make_env(task, "mujoco"))])
    model = agent_class(backend, algorithm)(
        "MlpPolicy", env, seed=0, device="cpu", verbose=0, **EXTRA.get(algorithm, {})
    )
    updates: list[float] = []
    inner = model.train

    def timed(*args: Any, **kwargs: Any) -> None:
        t = time.process_time()
        inner(*args, **kwargs)
        updates.append(time.process_time() - t)

    model.train = timed
    # Past the compilations: SBX compiles its update at the first call and again at the second,
    # once the learning rate it injects into the optimiser state has become a Python float.
    if algorithm in OFF_POLICY:
        warm = model.learning_starts + 50
    else:
        warm = max(2 * model.n_steps * model.n_envs, 100)
    clock = Clock(warm)
    model.learn(total_timesteps=steps, callback=clock)
    end = time.process_time()
    env.close()
    assert clock.start is not None, "the run ended inside its warm-up"
    n = model.num_timesteps - clock.start[1]
    skip = len(updates) - n // (1 if algorithm in OFF_POLICY else model.n_steps * model.n_envs)
    return model, {
        "steps": n,
        "cpu_s": end - clock.start[0],
        "update_cpu_s": sum(updates[skip:]),
        "compile_cpu_s": updates[0] + updates[1] - 2 * float(np.median(updates[2:])),
    }


def eval_rate(model: Any, task: str, steps: int) -> float:
    """Deterministic predict + step in MuJoCo, steps per CPU second."""
    env = DummyVecEnv([lambda: Monitor(envs.make_env(task, "mujoco"))])
    env.seed(0)
    obs = env.reset()
    model.predict(obs, deterministic=True)  # compiles SBX's
    c = time.process_time()
    for _ in range(steps):
        action, _ = model.predict(obs, deterministic=True)
        obs, _, _, _ = env.step(action)
    rate = steps / (time.process_time() - c)
    env.close()
    return rate


def matmul_gflops(n: int, repeats: int = 5) -> float:
    """Best-of-``repeats`` single-thread float32 ``n x n`` matrix product rate, GFLOP/s."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    best = 0.0
    inner = max(1, int(2e9 / (2 * n**3)))
    for _ in range(repeats):
        t = time.process_time()  # CPU time: a shared core's waits are not the core's speed
        for _ in range(inner):
            torch.mm(a, b)
        best = max(best, inner * 2 * n**3 / (time.process_time() - t) / 1e9)
    return best


def mlp_flops(sizes: list[int], batch: int) -> int:
    """Forward multiply-adds of an MLP, as FLOPs (2 per multiply-add) for ``batch`` rows."""
    return sum(2 * batch * a * b for a, b in itertools.pairwise(sizes))


def sac_update_gflop(obs_dim: int, act_dim: int, batch: int = 256, hidden: int = 256, critics: int = 2) -> float:
    """One SAC gradient step at SB3's sizes: the target (actor on the next observations, every
    critic's target), the critic loss (forward and backward of every critic), the actor loss
    (actor forward, every critic forward and backward to the actions, actor backward)."""
    actor = mlp_flops([obs_dim, hidden, hidden, 2 * act_dim], batch)  # mean and log-std heads
    critic = mlp_flops([obs_dim + act_dim, hidden, hidden, 1], batch)
    target = actor + critics * critic
    critic_loss = critics * 3 * critic
    actor_loss = 3 * actor + critics * 3 * critic
    return (target + critic_loss + actor_loss) / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--on-steps", type=int, default=2048, help="PPO/A2C steps per run (2 rollouts unmeasured)")
    parser.add_argument("--off-steps", type=int, default=400, help="DDPG/SAC steps per run (150 unmeasured)")
    parser.add_argument("--eval-steps", type=int, default=1000)
    parser.add_argument("--env-steps", type=int, default=3000)
    parser.add_argument("--algorithms", default=",".join(ALGORITHMS))
    parser.add_argument("--tasks", default=",".join(TASKS))
    args = parser.parse_args()
    machine = machine_info()
    torch.set_num_threads(1)
    configure_jax(1)
    algorithms, tasks = args.algorithms.split(","), args.tasks.split(",")
    env_rates = {f"{t}/{e}": env_rate(t, e, args.env_steps)["cpu"] for t in tasks for e in ("mujoco", "pybullet")}
    gflops = {"1024": matmul_gflops(1024), "256": matmul_gflops(256)}
    cells: dict[str, dict[str, Any]] = {}
    for algorithm in algorithms:
        for task in tasks:
            steps = args.off_steps if algorithm in OFF_POLICY else args.on_steps
            runs: dict[str, list[dict[str, float]]] = {"sb3": [], "sbx": []}
            models: dict[str, Any] = {}
            for backend in ORDER:
                models[backend], r = train_once(algorithm, task, backend, steps)
                runs[backend].append(r)
            cell: dict[str, Any] = {}
            env_step = 1 / env_rates[f"{task}/mujoco"]
            for backend, rs in runs.items():
                n, cpu = sum(r["steps"] for r in rs), sum(r["cpu_s"] for r in rs)
                cell[backend] = {
                    "train_steps_per_cpu_s": n / cpu,
                    "update_share": sum(r["update_cpu_s"] for r in rs) / cpu,
                    "env_share": env_step * n / cpu,
                    "eval_steps_per_cpu_s": eval_rate(models[backend], task, args.eval_steps),
                    "jit_cpu_s": float(np.mean([r["compile_cpu_s"] for r in rs])),
                    "measured_steps": n,
                }
            sb3, sbx = cell["sb3"], cell["sbx"]
            cell["ratio"] = sbx["train_steps_per_cpu_s"] / sb3["train_steps_per_cpu_s"]
            cell["eval_ratio"] = sbx["eval_steps_per_cpu_s"] / sb3["eval_steps_per_cpu_s"]
            # PyBullet as the source engine: the same learner time, PyBullet's step in place of MuJoCo's.
            pb_step = 1 / env_rates[f"{task}/pybullet"]
            per_step = {b: 1 / cell[b]["train_steps_per_cpu_s"] - env_step + pb_step for b in ("sb3", "sbx")}
            cell["ratio_pybullet"] = per_step["sb3"] / per_step["sbx"]
            cells[f"{algorithm}/{task}"] = cell
            rates = f"sb3 {sb3['train_steps_per_cpu_s']:7.0f}  sbx {sbx['train_steps_per_cpu_s']:7.0f} steps/CPU-s"
            shares = f"updates {sb3['update_share']:.0%} / {sbx['update_share']:.0%}, env {sb3['env_share']:.0%} / "
            shares += f"{sbx['env_share']:.0%} of the CPU; SBX compiles in {sbx['jit_cpu_s']:.1f} CPU-s"
            print(f"{algorithm:4s} {task:16s} {rates}: {cell['ratio']:.2f}x ({shares})", flush=True)

    limit = {}
    for task in tasks:
        if f"SAC/{task}" not in cells:
            continue
        env = envs.make_env(task, "mujoco")
        obs_dim, act_dim = int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))  # type: ignore[arg-type]
        env.close()
        flop = sac_update_gflop(obs_dim, act_dim)
        updates_per_s = gflops["1024"] / flop
        limit[task] = {
            "sac_update_gflop": flop,
            "limit_updates_per_s": updates_per_s,
            "sb3_fraction": cells[f"SAC/{task}"]["sb3"]["train_steps_per_cpu_s"] / updates_per_s,
            "sbx_fraction": cells[f"SAC/{task}"]["sbx"]["train_steps_per_cpu_s"] / updates_per_s,
        }

    core = json.loads((RESULTS / "core_hours.json").read_text())
    paper = {"sb3": 0.0, "sbx": 0.0}
    per_algorithm: dict[str, dict[str, float]] = {a: {"sb3": 0.0, "sbx": 0.0} for a in algorithms}
    trials = core["figures"]["assumptions"]["trials_per_cell"]
    for key, c in core["figures"]["estimate_cpu_clock"]["per_cell"].items():
        algorithm, task, direction = key.split("/")
        if f"{algorithm}/{task}" not in cells:
            continue
        cell = cells[f"{algorithm}/{task}"]
        ratio = cell["ratio"] if direction == "mj2pb" else cell["ratio_pybullet"]
        sbx_s = c["train_s"] / ratio + c["eval_s_at_most"] / cell["eval_ratio"] + cell["sbx"]["jit_cpu_s"]
        for backend, seconds in (("sb3", c["trial_s"]), ("sbx", sbx_s)):
            paper[backend] += trials * seconds / 3600
            per_algorithm[algorithm][backend] += trials * seconds / 3600

    goals = {}
    for algorithm in algorithms:
        ratios = [cells[f"{algorithm}/{t}"]["ratio"] for t in tasks]
        goals[algorithm] = {
            "goal": GOALS[algorithm],
            "ratio_min": min(ratios),
            "ratio_max": max(ratios),
            "met": min(ratios) >= GOALS[algorithm],
        }
    body = [
        [
            key,
            f"{c['sb3']['train_steps_per_cpu_s']:,.0f}",
            f"{c['sbx']['train_steps_per_cpu_s']:,.0f}",
            f"**{c['ratio']:.2f}x**",
            f"{c['sb3']['update_share']:.0%} / {c['sbx']['update_share']:.0%}",
            f"{c['sb3']['env_share']:.0%} / {c['sbx']['env_share']:.0%}",
            f"{c['eval_ratio']:.2f}x",
            f"{c['sbx']['jit_cpu_s']:.1f}",
        ]
        for key, c in cells.items()
    ]
    text = markdown_table(
        [
            "algorithm/task",
            "SB3 train steps/CPU-s",
            "SBX",
            "SBX / SB3",
            "updates' CPU share SB3 / SBX",
            "MuJoCo's share SB3 / SBX",
            "evaluation SBX / SB3",
            "SBX compile CPU-s",
        ],
        body,
        align="lrrrrrrr",
    )
    figures = {
        "paper_core_hours": paper,
        "paper_core_hours_per_algorithm": per_algorithm,
        "paper_ratio": paper["sb3"] / paper["sbx"] if paper["sbx"] else None,
        "goals": goals,
        "compute_limit": {"matmul_gflops": gflops, **limit},
        "xla_pool_threads": xla_pool_threads(),
    }
    print()
    print(text)
    print()
    for task, lim in limit.items():
        print(
            f"SAC on {task}: one update {lim['sac_update_gflop']:.2f} GFLOP; this core's matmul {gflops['1024']:.0f} "
            f"GFLOP/s -> limit {lim['limit_updates_per_s']:.0f} updates/s; SB3 reaches {lim['sb3_fraction']:.0%}, "
            f"SBX {lim['sbx_fraction']:.0%}"
        )
    print(f"paper study: {paper['sb3']:,.0f} core-hours with SB3, {paper['sbx']:,.0f} with SBX")
    path = write_result(
        "backends",
        {
            "benchmark": "backends",
            "machine": {**machine, "pinned_core": CORE},
            "setup": {
                "on_steps": args.on_steps,
                "off_steps": args.off_steps,
                "eval_steps": args.eval_steps,
                "env_steps": args.env_steps,
                "order": list(ORDER),
                "sbx_version": backend_versions("sbx")["backend_version"],
                "jax_version": backend_versions("sbx")["jax_version"],
                "threads": "1 (torch.set_num_threads, JAX's pool via configure_jax, the process pinned to one core)",
                "ratio": "SBX train steps per CPU-s / SB3's, MuJoCo, SB3's defaults (PPO n_steps=512)",
            },
            "cells": cells,
            "env_steps_per_cpu_s": env_rates,
            "figures": figures,
            "table": text,
        },
    )
    print(f"written to {path}")


if __name__ == "__main__":
    main()
