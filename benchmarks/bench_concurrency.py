"""Concurrency: trials per second with two trials at once on 2 cores against one at a time, same run.

The same set of plan rows (``--rows`` trials of one algorithm on one task, ``--steps`` training
steps each) goes through :func:`shaprl_ray.training.sweep.run_plan` with ``max_concurrent=1`` and with
``max_concurrent=2`` on one embedded Ray (started once, before any timing), alternating
``1, 2, 2, 1, ...`` so drift on a shared machine hits both. Throughput is trials per second and
training steps per second summed over the trials; the figure is the ratio of the two settings.

Each trial pins torch to ``floor(cpu)`` = 1 thread and asserts it (``run_trial`` raises
otherwise, so every ``ok`` row ran on one thread); the rows do not record the count, so a probe
trial through the same Tune setup (:func:`shaprl_ray.training.sweep.build_tuner`) reports what torch and
``OMP_NUM_THREADS`` look like inside a trial before ``run_trial`` sets them. Usage::

    python benchmarks/bench_concurrency.py [--algorithm PPO] [--rows 4] [--steps 4096] [--rounds 3]
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import ray
from ray import tune

from shaprl_ray.store.results import read_results
from shaprl_ray.study.plan import plan_row
from shaprl_ray.training.cluster import connect_ray
from shaprl_ray.training.sweep import RunOptions, TrialOptions, build_tuner, run_plan

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import CpuSampler, machine_info, median, trial_arguments, write_result

from shaprl_ray.common import markdown_table

CONFIGS = {
    "SAC": {"learning_rate": 3e-4, "gamma": 0.99, "tau": 0.005, "ent_coef": 0.1},
    "PPO": {"learning_rate": 3e-4, "gamma": 0.99, "clip_range": 0.2, "n_steps": 512},
    "DDPG": {"learning_rate": 1e-3, "gamma": 0.99, "tau": 0.005, "buffer_size": 100_000},
    "A2C": {"learning_rate": 7e-4, "gamma": 0.99, "gae_lambda": 0.95, "vf_coef": 0.5},
}


def thread_probe(config: dict) -> None:
    """A Tune trial that reports the thread settings it finds, then what run_trial's pinning gives."""
    import os

    import torch

    found = torch.get_num_threads()
    torch.set_num_threads(1)  # what run_trial does with threads = floor(cpu) = 1
    tune.report(
        {
            "status": "ok",
            "torch_threads_found": found,
            "torch_threads_pinned": torch.get_num_threads(),
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
            "cpus_visible": len(os.sched_getaffinity(0)),
        }
    )


def probe_threads() -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-threads-") as storage:
        grid = build_tuner(thread_probe, ["probe"], {"cpu": 1, "gpu": 0}, storage_path=storage, name="probe").fit()
        metrics = grid[0].metrics or {}
    return {
        k: metrics.get(k) for k in ("torch_threads_found", "torch_threads_pinned", "omp_num_threads", "cpus_visible")
    }


def run(rows: Sequence[Mapping[str, Any]], concurrent: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-concurrency-") as out:
        t = time.perf_counter()
        with CpuSampler() as cpu:
            run_plan(rows, out, TrialOptions(), RunOptions(progress="off", max_concurrent=concurrent))
        wall = time.perf_counter() - t
        frame = read_results(out)
    if len(frame) != len(rows) or not (frame["status"] == "ok").all():
        raise RuntimeError(f"benchmark trials failed: {frame['error'].dropna().tolist()}")
    steps = int(frame["train_steps"].sum())
    return {
        "concurrent": concurrent,
        "wall_s": wall,
        "trials_per_s": len(rows) / wall,
        "train_steps_per_s": steps / wall,
        "trial_wall_s": frame["wall_s"].tolist(),
        "trial_steps_per_s": frame["steps_per_s"].tolist(),
        "cpu_s": cpu.by_kind(),
        "cpu_s_per_process": cpu.per_process(),
        "actor_startup_cpu_s": cpu.before_title(".train"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", default="PPO", choices=sorted(CONFIGS))
    parser.add_argument("--rows", type=int, default=4)
    trial_arguments(parser, episodes=2)
    args = parser.parse_args()
    logging.getLogger("ray").setLevel(logging.WARNING)
    logging.getLogger("ray.tune.analysis.experiment_analysis").setLevel(logging.ERROR)
    machine = machine_info()
    rows = [
        plan_row(
            "bench",
            args.algorithm,
            args.task,
            args.direction,
            CONFIGS[args.algorithm],
            seed=100 + i,
            train_steps=args.steps,
            eval_episodes=args.episodes,
            config_id="bench-concurrency",
            trial_suffix=f"s{i}",
        )
        for i in range(args.rows)
    ]
    t = time.perf_counter()
    connect_ray(None, quiet=True)
    ray_init_s = time.perf_counter() - t
    cluster_cpus = ray.cluster_resources().get("CPU")
    try:
        threads = probe_threads()
        runs: dict[int, list[dict]] = {1: [], 2: []}
        for r in range(args.rounds):
            for c in (1, 2) if r % 2 == 0 else (2, 1):
                runs[c].append(run(rows, c))
                x = runs[c][-1]
                print(
                    f"round {r + 1}/{args.rounds}: max_concurrent={c}: {x['wall_s']:6.1f} s, "
                    f"{x['train_steps_per_s']:6.0f} train steps/s",
                    flush=True,
                )
    finally:
        ray.shutdown()

    m: dict[int, dict[str, Any]] = {
        c: {
            "wall_s": median([x["wall_s"] for x in runs[c]]),
            "trials_per_s": median([x["trials_per_s"] for x in runs[c]]),
            "train_steps_per_s": median([x["train_steps_per_s"] for x in runs[c]]),
            "per_trial_steps_per_s": median([v for x in runs[c] for v in x["trial_steps_per_s"]]),
            "per_trial_wall_s": median([v for x in runs[c] for v in x["trial_wall_s"]]),
            "cpu_s": {k: median([x["cpu_s"][k] for x in runs[c]]) for k in runs[c][0]["cpu_s"]},
            "actor_startup_cpu_s": median([x["actor_startup_cpu_s"] for x in runs[c]]),
        }
        for c in (1, 2)
    }
    # On a machine shared with other CPU-bound work the wall-clock ratio understates the scaling: the
    # scheduler splits the cores among all runnable processes. CPU seconds do not depend on that share,
    # so also project the ratio for two cores of our own, in steady state (each actor's start-up, paid
    # once per actor in a sweep of thousands of trials, taken out): one trial at a time needs a
    # trial's worker CPU on one core (Tune's driver and Ray's processes use the other); two at once
    # share both cores with the driver and Ray's processes.
    per_trial = {c: (m[c]["cpu_s"]["ray workers"] - m[c]["actor_startup_cpu_s"]) / args.rows for c in (1, 2)}
    overhead = {c: (m[c]["cpu_s"]["driver"] + m[c]["cpu_s"]["ray system"]) / args.rows for c in (1, 2)}
    projected = 2 * per_trial[1] / (per_trial[2] + overhead[2])
    figures = {
        "throughput_ratio_trials": m[2]["trials_per_s"] / m[1]["trials_per_s"],
        "throughput_ratio_steps": m[2]["train_steps_per_s"] / m[1]["train_steps_per_s"],
        "per_trial_speed_ratio": m[2]["per_trial_steps_per_s"] / m[1]["per_trial_steps_per_s"],
        "projected_ratio_own_2_cores_from_cpu": projected,
        "worker_cpu_s_per_trial_steady": per_trial,
        "actor_startup_cpu_s": {c: m[c]["actor_startup_cpu_s"] for c in (1, 2)},
        "driver_and_ray_cpu_s_per_trial": overhead,
        "cpu_share_of_our_trials": {c: m[c]["cpu_s"]["ray workers"] / m[c]["wall_s"] for c in (1, 2)},
        "target_ratio": 1.8,
        "median": m,
        "cluster_cpus": cluster_cpus,
        "ray_init_s": ray_init_s,
        "threads_in_trial": {**threads, "run_trial_asserts": "torch.get_num_threads() == floor(cpu) = 1; every row ok"},
    }
    body = []
    for c in (1, 2):
        cpu = m[c]["cpu_s"]
        body.append(
            [
                f"max_concurrent={c}",
                f"{m[c]['wall_s']:.1f}",
                f"{m[c]['trials_per_s']:.4f}",
                f"{m[c]['train_steps_per_s']:.0f}",
                f"{m[c]['per_trial_steps_per_s']:.0f}",
                f"{cpu['ray workers']:.0f} / {cpu['driver']:.1f} / {cpu['ray system']:.1f}",
            ]
        )
    body.append(
        [
            "2 / 1",
            f"{m[2]['wall_s'] / m[1]['wall_s']:.3f}",
            f"{figures['throughput_ratio_trials']:.3f}",
            f"{figures['throughput_ratio_steps']:.3f}",
            f"{figures['per_trial_speed_ratio']:.3f}",
            f"{per_trial[2] / per_trial[1]:.3f} (steady worker CPU per trial)",
        ]
    )
    body.append(["2 / 1 projected for 2 cores of our own (CPU s)", "", f"{projected:.3f}", f"{projected:.3f}", "", ""])
    text = markdown_table(
        ["setting", "wall s", "trials/s", "train steps/s (sum)", "steps/s per trial", "CPU s workers / driver / Ray"],
        body,
    )
    print()
    print(
        f"{args.rows} x {args.algorithm} {args.task} {args.direction}, {args.steps} steps, {args.episodes} eval "
        f"episodes per engine; median of {args.rounds} run(s) per setting; Ray sees {cluster_cpus:g} CPUs"
    )
    print(text)
    print(
        f"CPU share our trial workers got: {figures['cpu_share_of_our_trials'][1]:.2f} core(s) with 1 at once, "
        f"{figures['cpu_share_of_our_trials'][2]:.2f} with 2 at once"
    )
    print(
        f"inside a trial: torch found {threads['torch_threads_found']} thread(s), OMP_NUM_THREADS="
        f"{threads['omp_num_threads']}, pinned to {threads['torch_threads_pinned']}; "
        f"{threads['cpus_visible']} CPUs visible"
    )
    path = write_result(
        "concurrency",
        {
            "benchmark": "concurrency",
            "machine": machine,
            "setup": {
                "algorithm": args.algorithm,
                "task": args.task,
                "direction": args.direction,
                "rows": args.rows,
                "train_steps": args.steps,
                "eval_episodes": args.episodes,
                "rounds": args.rounds,
                "config": CONFIGS[args.algorithm],
                "resources_per_trial": {"cpu": 1, "gpu": 0},
            },
            "figures": figures,
            "runs": {str(c): runs[c] for c in runs},
            "table": text,
        },
    )
    print(f"written to {path}")


if __name__ == "__main__":
    main()
