"""Framework overhead: one trial through the sweep machinery against a bare SB3 script, same run.

The bare script does what :func:`shaprl_ray.training.trial.run_trial` does for the same plan row, with
nothing around it: torch on one thread, ``DummyVecEnv([Monitor(env)])``, the algorithm with the
row's hyperparameters and seed, ``learn``, then ``evaluate_policy`` in the source and the target
engine. The sweep runs the same row through :func:`shaprl_ray.training.sweep.run_plan` on an embedded Ray
(a Tune trial in a Ray actor, the row file written from the worker), timed two ways:

- ``sweep (Ray up)``: ``run_plan`` with Ray already initialised (ray.init and shutdown timed apart);
- ``sweep (cold)``: ``run_plan`` starting and stopping its own embedded Ray, as ``shaprl sweep`` does.

The three are interleaved for ``--rounds`` rounds (the order reversed every other round) and the
medians reported. Both engines give the same returns (checked), so they did the same work.

A one-trial ``run_plan`` pays fixed costs a sweep pays once: the trainable actor's start-up and its
imports (torch, SB3, the engines). A last run of ``--amortised`` rows of the same budget in one
``run_plan`` (one trial at a time, actors reused as in a real sweep) measures the steady-state cost
per trial from the times the row files appear. Usage::

    python benchmarks/bench_overhead.py [--steps 4096] [--episodes 3] [--rounds 3] [--amortised 3]
"""

from __future__ import annotations

import argparse
import logging
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import shaprl_ray.envs  # noqa: F401  (registers the PyBullet twins; the bare script needs them too)
from shaprl_ray.store.results import read_results
from shaprl_ray.study import space
from shaprl_ray.study.plan import plan_row
from shaprl_ray.training.cluster import connect_ray
from shaprl_ray.training.sweep import RunOptions, TrialOptions, run_plan
from shaprl_ray.vocab import applicable

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ray
from _common import CpuSampler, machine_info, median, trial_arguments, write_result

from shaprl_ray.common import markdown_table

CONFIG = {"learning_rate": 3e-4, "gamma": 0.99, "clip_range": 0.2, "n_steps": 512}
PAPER_STEPS, PAPER_EPISODES = 100_000, 10


def _monitored(env_id: str) -> Monitor:
    return Monitor(gym.make(env_id))


def bare(row: Mapping[str, Any]) -> dict:
    """The bare SB3 script: train ``row`` in its source engine, evaluate in both; wall time and returns."""
    start, cpu = time.perf_counter(), time.process_time()
    torch.set_num_threads(1)
    seed = int(row["seed"])
    train_env = DummyVecEnv([lambda: Monitor(gym.make(row["source_env"]))])
    model = getattr(stable_baselines3, row["algorithm"])(
        "MlpPolicy",
        train_env,
        seed=seed,
        device="cpu",
        verbose=0,
        **{name: row[name] for name in applicable(row["algorithm"])},
    )
    t = time.perf_counter()
    model.learn(total_timesteps=int(row["train_steps"]))
    train_s = time.perf_counter() - t
    returns = {}
    for side in ("source", "target"):
        eval_env = DummyVecEnv([partial(_monitored, row[f"{side}_env"])])
        eval_env.seed(seed)
        rewards, _ = evaluate_policy(
            model, eval_env, n_eval_episodes=int(row["eval_episodes"]), deterministic=True, return_episode_rewards=True
        )
        returns[side] = float(np.mean(rewards))
        eval_env.close()
    train_env.close()
    return {
        "wall_s": time.perf_counter() - start,
        "cpu_s": time.process_time() - cpu,
        "train_s": train_s,
        "steps_per_s": row["train_steps"] / train_s,
        "j_source": returns["source"],
        "j_target": returns["target"],
    }


def sweep_once(rows: Sequence[Mapping[str, Any]], warm: bool) -> dict:
    """``run_plan`` on ``rows`` into a fresh folder; with ``warm`` Ray is started (and timed) first."""
    with tempfile.TemporaryDirectory(prefix="bench-overhead-") as out:
        result: dict = {}
        if warm:
            t = time.perf_counter()
            connect_ray(None, quiet=True)  # exactly what run_plan would do
            result["ray_init_s"] = time.perf_counter() - t
        start_wall = time.time()
        t = time.perf_counter()
        with CpuSampler() as cpu:
            run_plan(rows, out, TrialOptions(), RunOptions(progress="off", max_concurrent=1))
        result["run_plan_s"] = time.perf_counter() - t
        result["cpu_s"] = cpu.by_kind()
        result["cpu_s_per_process"] = cpu.per_process()
        result["actor_startup_cpu_s"] = cpu.before_title(".train")  # the actor's start-up and imports
        if warm:
            t = time.perf_counter()
            ray.shutdown()
            result["ray_shutdown_s"] = time.perf_counter() - t
        frame = read_results(out).set_index("trial_id").loc[[r["trial_id"] for r in rows]]
        if not (frame["status"] == "ok").all():
            raise RuntimeError(f"a benchmark trial failed: {frame['error'].dropna().tolist()}")
        files = [Path(out) / "results" / f"{r['trial_id']}.parquet" for r in rows]
        result["row_written_s"] = [f.stat().st_mtime - start_wall for f in files]  # since run_plan began
        result["trial_wall_s"] = frame["wall_s"].tolist()  # run_trial's own wall time, inside the worker
        result["steps_per_s"] = frame["steps_per_s"].tolist()
        result["j_source"], result["j_target"] = frame["j_source"].tolist(), frame["j_target"].tolist()
        return result


def import_time() -> float:
    """Seconds a fresh interpreter takes to import what a trial worker imports (torch, SB3, engines)."""
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import shaprl_ray.training.trial"], check=True)
    return time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithm", default="PPO")
    trial_arguments(parser, episodes=3)
    parser.add_argument("--amortised", type=int, default=3, help="rows of the amortised run (0 skips it)")
    args = parser.parse_args()
    logging.getLogger("ray").setLevel(logging.WARNING)
    machine = machine_info()
    config = CONFIG if args.algorithm == "PPO" else {k: v for k, v in space.sample_table1(args.algorithm, 1)[0].items()}
    row = plan_row(
        "bench",
        args.algorithm,
        args.task,
        args.direction,
        config,
        seed=1,
        train_steps=args.steps,
        eval_episodes=args.episodes,
        config_id="bench-overhead",
        trial_suffix="s1",
    )

    first = bare(row)  # warm-up: first calls of torch and the engines, outside the medians
    print(f"warm-up: bare, first call in this process {first['wall_s']:6.2f} s", flush=True)
    runs: dict[str, list[dict[str, Any]]] = {"bare": [], "warm": [], "cold": []}
    for r in range(args.rounds):
        order = ("bare", "warm", "cold") if r % 2 == 0 else ("cold", "warm", "bare")
        for what in order:
            if what == "bare":
                runs["bare"].append(bare(row))
                wall = runs["bare"][-1]["wall_s"]
            else:
                runs[what].append(sweep_once([row], warm=what == "warm"))
                wall = runs[what][-1]["run_plan_s"]
            print(f"round {r + 1}/{args.rounds}: {what:5s} {wall:6.2f} s", flush=True)

    same = all(
        s["j_source"] == [runs["bare"][0]["j_source"]] and s["j_target"] == [runs["bare"][0]["j_target"]]
        for s in runs["warm"] + runs["cold"]
    )
    b = median([x["wall_s"] for x in runs["bare"]])
    b_cpu = median([x["cpu_s"] for x in runs["bare"]])
    warm = median([x["run_plan_s"] for x in runs["warm"]])
    cold = median([x["run_plan_s"] for x in runs["cold"]])
    cpu = {
        what: {kind: median([x["cpu_s"][kind] for x in runs[what]]) for kind in runs[what][0]["cpu_s"]}
        for what in ("warm", "cold")
    }
    cpu_total = {what: median([sum(x["cpu_s"].values()) for x in runs[what]]) for what in ("warm", "cold")}
    init = median([x["ray_init_s"] for x in runs["warm"]])
    shutdown = median([x["ray_shutdown_s"] for x in runs["warm"]])
    inside = median([x["trial_wall_s"][0] for x in runs["warm"]])
    bare_rate = median([x["steps_per_s"] for x in runs["bare"]])
    sweep_rate = median([x["steps_per_s"][0] for x in runs["warm"]])
    imports = import_time()

    amortised = None
    if args.amortised >= 2:
        rows = [
            plan_row(
                "bench",
                args.algorithm,
                args.task,
                args.direction,
                config,
                seed=1,
                train_steps=args.steps,
                eval_episodes=args.episodes,
                config_id="bench-overhead",
                trial_suffix=f"a{i}",
            )
            for i in range(args.amortised)
        ]
        a = sweep_once(rows, warm=True)
        written, walls = a["row_written_s"], a["trial_wall_s"]
        gaps = [written[i] - written[i - 1] - walls[i] for i in range(1, len(rows))]
        # CPU seconds per trial once the actor is up (its start-up taken out), all processes together:
        # unlike wall time, hardly moved by other work on a shared machine.
        steady_cpu = (sum(a["cpu_s"].values()) - a["actor_startup_cpu_s"]) / len(rows)
        amortised = {
            "rows": len(rows),
            **a,
            "first_trial_overhead_s": written[0] - walls[0],
            "per_trial_overhead_s": median(gaps),
            "per_trial_overhead_each_s": gaps,
            "later_trials_inside_over_bare": median(walls[1:]) / b,
            "steady_cpu_s_per_trial": steady_cpu,
            "steady_cpu_over_bare": steady_cpu / b_cpu,
        }
        print(f"amortised: {len(rows)} rows in {a['run_plan_s']:.2f} s", flush=True)

    per_trial = amortised["per_trial_overhead_s"] if amortised else warm - b
    paper_trial_s = PAPER_STEPS / bare_rate + (b - runs["bare"][0]["train_s"]) * PAPER_EPISODES / args.episodes
    fixed = warm - b
    figures = {
        "bare_s": b,
        "bare_first_call_s": first["wall_s"],
        "sweep_ray_up_s": warm,
        "sweep_cold_s": cold,
        "ratio_ray_up": warm / b,
        "ratio_cold": cold / b,
        "target_ratio": 1.03,
        "ray_init_s": init,
        "ray_shutdown_s": shutdown,
        "trial_inside_worker_s": inside,
        "inside_over_bare": inside / b,
        "fixed_overhead_one_trial_s": fixed,
        "ray_startup_and_shutdown_s": cold - warm,
        "break_even_trial_s_for_target_one_trial": fixed / 0.03,
        "fresh_interpreter_import_s": imports,
        "bare_cpu_s": b_cpu,
        "sweep_cpu_s": cpu,
        "sweep_cpu_total_s": cpu_total,
        "cpu_ratio_ray_up": cpu_total["warm"] / b_cpu,
        "cpu_ratio_cold": cpu_total["cold"] / b_cpu,
        "steps_per_s_bare": bare_rate,
        "steps_per_s_in_sweep": sweep_rate,
        "per_trial_overhead_amortised_s": per_trial,
        "break_even_trial_s_for_target_amortised": per_trial / 0.03,
        "paper_trial_estimate_s": paper_trial_s,
        "projected_ratio_paper_trial": (paper_trial_s + per_trial) / paper_trial_s,
        "same_returns": same,
        "cpu_ratio_amortised": amortised["steady_cpu_over_bare"] if amortised else None,
    }
    w = cpu["warm"]
    rows_out = [
        ["bare SB3 script", f"{b:.2f}", "1.000", f"{b_cpu:.1f}", "train + evaluate, imports done"],
        [
            "  bare, first call in a process",
            f"{first['wall_s']:.2f}",
            f"{first['wall_s'] / b:.3f}",
            "",
            "first env/torch calls included",
        ],
        [
            "sweep, Ray already up",
            f"{warm:.2f}",
            f"{warm / b:.3f}",
            f"{cpu_total['warm']:.1f}",
            f"run_plan of 1 row; CPU: driver {w['driver']:.1f}, workers {w['ray workers']:.1f}, "
            f"Ray system {w['ray system']:.1f}",
        ],
        [
            "sweep, cold (own ray.init)",
            f"{cold:.2f}",
            f"{cold / b:.3f}",
            f"{cpu_total['cold']:.1f}",
            "as `shaprl sweep` runs it",
        ],
        ["  run_trial inside the worker", f"{inside:.2f}", f"{inside / b:.3f}", "", "the row's wall_s (fresh actor)"],
        ["  ray.init / ray.shutdown", f"{init:.2f} / {shutdown:.2f}", "", "", "timed apart"],
        ["  fresh interpreter imports", f"{imports:.2f}", "", "", "what a new trial actor pays"],
    ]
    if amortised:
        rows_out.append(
            [
                "per trial, actors reused",
                f"{per_trial:.3f}",
                "",
                "",
                f"between row files, minus the trial; {amortised['rows']} rows in one run_plan",
            ]
        )
        rows_out.append(
            [
                "  run_trial inside, reused actor",
                f"{median(amortised['trial_wall_s'][1:]):.2f}",
                f"{amortised['later_trials_inside_over_bare']:.3f}",
                "",
                "rows 2.. of that run",
            ]
        )
        rows_out.append(
            [
                "  CPU per trial, actor start-up out",
                "",
                f"{amortised['steady_cpu_over_bare']:.3f}",
                f"{amortised['steady_cpu_s_per_trial']:.2f}",
                f"all processes; the actor's start-up ({amortised['actor_startup_cpu_s']:.1f} CPU s) once a run",
            ]
        )
    rows_out.append(
        [
            f"projected, {PAPER_STEPS // 1000}k-step trial",
            f"{paper_trial_s:.0f}",
            f"{figures['projected_ratio_paper_trial']:.4f}",
            "",
            "(trial + per-trial overhead) / trial",
        ]
    )
    text = markdown_table(["what", "wall s (median)", "/ bare", "CPU s", "note"], rows_out, align="lrrrl")
    print()
    print(
        f"{args.algorithm} {args.task} {args.direction}, {args.steps} steps, {args.episodes} eval episodes per engine, "
        f"median of {args.rounds} rounds; same returns in both: {same}"
    )
    print(text)
    path = write_result(
        "overhead",
        {
            "benchmark": "overhead",
            "machine": machine,
            "setup": {
                "row": {k: v for k, v in row.items() if v is not None},
                "rounds": args.rounds,
                "torch_threads": 1,
                "vec_env": "DummyVecEnv+Monitor",
                "evaluation": "evaluate_policy, deterministic",
            },
            "figures": figures,
            "runs": runs,
            "amortised": amortised,
            "table": text,
        },
    )
    print(f"written to {path}")


if __name__ == "__main__":
    main()
