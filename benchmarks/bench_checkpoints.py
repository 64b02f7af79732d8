"""What do learning curves cost? The extra CPU of a trial's checkpoint evaluations, measured per cell.

A study's default ``checkpoints`` (25, 50, 75 and 100% of ``train_steps``) evaluate the policy three
more times than the final evaluation alone, each time ``eval_episodes`` episodes in both engines.
Every row records ``cpu_s`` (the trial process's CPU time up to its measurement) and ``eval_cpu_s``
(its own evaluation's), so one real trial with checkpoints measures both sides of the ratio:

    overhead = sum of the checkpoint rows' eval_cpu_s / (final cpu_s - that sum)

that is, the extra CPU against the same trial without checkpoints (its training and final
evaluation are the same: tests/test_checkpoints.py checks that the final row is). A paired control
per algorithm trains the same trial again without checkpoints and compares the CPU difference
with that accounting.

The grid: every algorithm x task, direction mj2pb (trained in MuJoCo, the cheaper engine to train
in, so the evaluations' share is the larger one), one Table-1 configuration from the plan's own
sampler, the default 10 evaluation episodes, at a short budget (``--on-policy-steps``,
``--off-policy-steps``). The goal is stated at the paper's budget, 100k steps: the measured
training CPU per step and evaluation CPU per checkpoint project it ("typical", evaluations as long
as measured), and a bound takes every evaluation episode to the 1,000-step time limit at the
measured CPU per evaluation step ("at most"). Goal: at most 10% extra at the default episodes.

``--folder DIR`` adds finished study folders (a study with checkpoints): their trials' overheads
directly, median and quartiles per algorithm x task x direction. Usage::

    python benchmarks/bench_checkpoints.py [--on-policy-steps 10000] [--off-policy-steps 2000]
    python benchmarks/bench_checkpoints.py --no-grid --folder runs/twin-pilot
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, machine_info, write_result

from shaprl_ray.common import markdown_table
from shaprl_ray.store.results import read_results
from shaprl_ray.vocab import ALGORITHMS, PAPER_TASKS

PAPER_STEPS = 100_000
TIME_LIMIT = 1000
GOAL = 0.10
#: The replay-buffer learners: ~12x the on-policy CPU per step, so a shorter budget measures them.
OFF_POLICY = ("DDPG", "SAC")


def overhead_of(rows: pd.DataFrame) -> dict[str, float]:
    """One trial's figures from its rows (every budget, the final one last)."""
    rows = rows.sort_values("budget")
    final = rows.iloc[-1]
    extra = float(rows.iloc[:-1]["eval_cpu_s"].sum())
    base = float(final["cpu_s"]) - extra
    train_cpu = base - float(final["eval_cpu_s"])
    eval_steps = rows["eval_episodes"] * (rows["ep_len_source"] + rows["ep_len_target"])
    return {
        "train_steps": int(final["train_steps"]),
        "checkpoints": len(rows) - 1,
        "extra_cpu_s": extra,
        "base_cpu_s": base,
        "overhead": extra / base,
        "train_cpu_s_per_step": train_cpu / float(final["train_steps"]),
        "eval_cpu_s_per_checkpoint": extra / max(len(rows) - 1, 1),
        "eval_cpu_s_per_step": float(rows["eval_cpu_s"].sum() / eval_steps.sum()),
        "eval_episodes": int(final["eval_episodes"]),
    }


def projected(f: dict[str, float], steps: int = PAPER_STEPS) -> tuple[float, float]:
    """(typical, at most) overhead of the default checkpoints at ``steps`` training steps."""
    train = f["train_cpu_s_per_step"] * steps
    typical = f["checkpoints"] * f["eval_cpu_s_per_checkpoint"]
    at_most = f["checkpoints"] * f["eval_episodes"] * 2 * TIME_LIMIT * f["eval_cpu_s_per_step"]
    # The final evaluation belongs to the base, as long as a checkpoint's (typical) or at the limit.
    return typical / (train + typical / f["checkpoints"]), at_most / (train + at_most / f["checkpoints"])


def run_grid(on_policy_steps: int, off_policy_steps: int, episodes: int) -> list[dict[str, Any]]:
    from shaprl_ray.study.plan import build_plan
    from shaprl_ray.study.study import parse_study
    from shaprl_ray.training.trial import run_trial

    cells = []
    for algorithm in ALGORITHMS:
        steps = off_policy_steps if algorithm in OFF_POLICY else on_policy_steps
        study = parse_study(
            {
                "name": "bench-checkpoints",
                "algorithms": [algorithm],
                "tasks": list(PAPER_TASKS),
                "directions": ["mj2pb"],
                "configs": 1,
                "seeds": 1,
                "train_steps": steps,
                "eval_episodes": episodes,
            }
        )
        plan = build_plan(study)
        for i, row in enumerate(plan):
            start = time.perf_counter()
            # A task's first trial in a process also pays its engines' one-off costs (model compile,
            # PyBullet's connection); a tiny trial pays them first, so the figures are a study's.
            run_trial({**row, "train_steps": 256, "eval_episodes": 1})
            rows = pd.DataFrame(run_trial(row, checkpoints=study.budgets))
            figures = overhead_of(rows)
            cell: dict[str, Any] = {"algorithm": algorithm, "task": row["task"], **figures}
            if i == 0:  # the paired control: the same trial, final evaluation only
                (alone,) = run_trial(row)
                cell["control_extra_cpu_s"] = float(rows.iloc[-1]["cpu_s"]) - float(alone["cpu_s"])
            cell["typical_at_100k"], cell["at_most_at_100k"] = projected(figures)
            cells.append(cell)
            print(
                f"{algorithm} {row['task']}: {cell['overhead']:.1%} extra at {steps} steps, projected "
                f"{cell['typical_at_100k']:.1%} (at most {cell['at_most_at_100k']:.1%}) at 100k "
                f"({time.perf_counter() - start:.0f} s)",
                flush=True,
            )
    return cells


def from_folder(folder: str) -> list[dict[str, Any]]:
    rows = read_results(folder, budget="all")
    rows = rows[rows["status"] == "ok"]
    trials = [
        {"algorithm": key[0], "task": key[1], "direction": key[2], **overhead_of(group)}
        for key, group in rows.groupby(["algorithm", "task", "direction", "trial_id"], observed=True)
        if len(group) > 1
    ]
    frame = pd.DataFrame(trials)
    out = []
    for (algorithm, task, direction), group in frame.groupby(["algorithm", "task", "direction"]):
        q25, median, q75 = np.percentile(group["overhead"], [25, 50, 75])
        out.append(
            {
                "folder": folder,
                "algorithm": algorithm,
                "task": task,
                "direction": direction,
                "trials": len(group),
                "train_steps": int(group["train_steps"].iloc[0]),
                "eval_episodes": int(group["eval_episodes"].iloc[0]),
                "overhead_median": median,
                "overhead_q25": q25,
                "overhead_q75": q75,
            }
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--on-policy-steps", type=int, default=10_000, help="PPO's and A2C's budget (steps)")
    parser.add_argument("--off-policy-steps", type=int, default=2_000, help="DDPG's and SAC's budget (steps)")
    parser.add_argument("--episodes", type=int, default=10, help="evaluation episodes per engine (the default)")
    parser.add_argument("--folder", action="append", default=[], help="a finished study folder with checkpoints")
    parser.add_argument("--no-grid", action="store_true", help="only the folders; the stored grid is kept")
    args = parser.parse_args()
    machine = machine_info()
    if args.no_grid:
        stored = RESULTS / "checkpoints.json"
        if not stored.is_file():
            parser.error(f"--no-grid keeps the stored grid, and {stored} has none: run without it once")
        # The grid's cells keep the machine they were measured on; the folders' rows carry their own.
        previous = json.loads(stored.read_text())
        cells, machine = previous["cells"], previous["machine"]
    else:
        cells = run_grid(args.on_policy_steps, args.off_policy_steps, args.episodes)
    studies = [s for folder in args.folder for s in from_folder(folder)]
    print(grid_table(cells))
    if studies:
        print(studies_table(studies))
    result = {"benchmark": "checkpoints", "machine": machine, "cells": cells, "studies": studies, "goal": GOAL}
    write_result("checkpoints", result)


def grid_table(cells: list[dict[str, Any]]) -> str:
    """The grid's Markdown table (docs/generate.py shows it in docs/benchmarks.md)."""
    return markdown_table(
        ["algorithm", "task", "budget", "extra CPU there", "paired control", "at 100k: typical", "at 100k: at most"],
        [
            [
                c["algorithm"],
                c["task"],
                f"{c['train_steps']:,}",
                f"{c['overhead']:.1%}",
                f"{c['control_extra_cpu_s']:.1f} s against {c['extra_cpu_s']:.1f} s"
                if "control_extra_cpu_s" in c
                else "",
                f"{c['typical_at_100k']:.1%}",
                f"{c['at_most_at_100k']:.1%}",
            ]
            for c in cells
        ],
    )


def studies_table(studies: list[dict[str, Any]]) -> str:
    """Finished studies' overheads per cell: median (quartiles) over trials."""
    return markdown_table(
        ["study", "cell", "trials", "budget", "extra CPU: median (quartiles)"],
        [
            [
                Path(s["folder"]).name,
                f"{s['algorithm']} {s['task']} {s['direction']}",
                s["trials"],
                f"{s['train_steps']:,}",
                f"{s['overhead_median']:.1%} ({s['overhead_q25']:.1%}-{s['overhead_q75']:.1%})",
            ]
            for s in studies
        ],
    )


if __name__ == "__main__":
    main()
