"""What one trial needs besides CPU time: memory, disk for its rows and model, and its spaces' sizes.

For every algorithm (SB3's defaults, MlpPolicy) and task, in a fresh Python process each (so its peak
resident memory is the trial's own, with torch, SB3, both engines and Ray imported as a Tune worker
has them):

- ``peak_rss_mib``: the process's peak resident set after a short trial (:func:`run_trial` at a few
  hundred steps, four checkpoints, two evaluation episodes): the libraries, both engines' models
  and the agent; a replay buffer's transitions come on top (``transition_bytes`` each, for as many
  as the trial stores: SB3 allocates the buffer lazily, so untouched pages cost nothing);
- ``model_bytes``: the SB3 zip of that trained agent (weights and optimiser state, which do not
  grow with training);
- ``row_file_bytes``: the trial's row file (a row per checkpoint) as the store writes it, and the
  bytes one more checkpoint row adds;
- ``obs_dim``, ``act_dim``: the task's spaces, and ``transition_bytes``: what one transition costs
  in SB3's replay buffer (observation and next observation in the observation space's dtype, the
  action in the action space's, reward, done and timeout as float32);
- ``default_buffer_size``: SB3's default replay buffer of the algorithm (None on-policy);
- ``build_cpu_s``: CPU seconds to build the agent and its training environment in a warm process,
  and ``env_cpu_s``: to make and close one environment of each engine (every evaluation makes two).

``benchmarks/rates.py`` folds these into the cost model's rates (``shaprl plan``). Usage::

    python benchmarks/bench_footprint.py [--algorithms PPO,SAC] [--tasks Hopper]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_result

from shaprl_ray.common import markdown_table
from shaprl_ray.vocab import ALGORITHMS, TASKS

#: Measured in a child process: one trial, then its footprint. Reads the algorithm and task from argv.
CHILD = r"""
import json, resource, sys, tempfile
from pathlib import Path
import numpy as np
import ray  # noqa: F401  (a Tune worker has it imported)
from shaprl_ray.envs import make_env
from shaprl_ray.store.results import ResultStore
from shaprl_ray.study import space
from shaprl_ray.study.plan import plan_row
from shaprl_ray.training.trial import run_trial

algorithm, task = sys.argv[1], sys.argv[2]
config = space.sample_table1(algorithm, 1, seed=0)[0]
if algorithm == "PPO":
    config["n_steps"] = 128
steps = 400
with tempfile.TemporaryDirectory() as tmp:
    row = plan_row("footprint", algorithm, task, "mj2pb", config, 0, steps, 2)
    rows = run_trial(row, model_dir=tmp, checkpoints=(100, 200, 300))
    assert rows[-1]["status"] == "ok", rows[-1]["error"]
    model_bytes = Path(rows[-1]["model_path"]).stat().st_size
    final_only, with_checkpoints = ResultStore(f"{tmp}/one"), ResultStore(f"{tmp}/four")
    final_only.write_trial(rows[-1:])
    with_checkpoints.write_trial(rows)
    one = Path(final_only.row_path(row["trial_id"])).stat().st_size
    four = Path(with_checkpoints.row_path(row["trial_id"])).stat().st_size
import inspect, time
import stable_baselines3
from shaprl_ray.training.trial import build_agent
default_buffer = inspect.signature(getattr(stable_baselines3, algorithm)).parameters.get("buffer_size")
envs = []
t = time.process_time()
build_agent({**row, "testbed": "twin"}, {}, "cpu", envs)
build_cpu_s = time.process_time() - t
for e in envs:
    e.close()
env_cpu_s = {}
for engine in ("mujoco", "pybullet"):
    t = time.process_time()
    for _ in range(5):
        make_env(task, engine).close()
    env_cpu_s[engine] = (time.process_time() - t) / 5
env = make_env(task, "mujoco")
obs, act = env.observation_space, env.action_space
transition = 2 * obs.shape[0] * obs.dtype.itemsize + act.shape[0] * act.dtype.itemsize + 3 * 4
print(json.dumps({
    "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    "model_bytes": model_bytes,
    "row_file_bytes": one,
    "row_bytes_per_checkpoint": (four - one) / 3,
    "obs_dim": obs.shape[0], "act_dim": act.shape[0],
    "obs_dtype": str(obs.dtype), "transition_bytes": transition,
    "build_cpu_s": build_cpu_s, "env_cpu_s": env_cpu_s,
    "default_buffer_size": default_buffer.default if default_buffer is not None else None,
}))
"""


def measure(algorithm: str, task: str) -> dict[str, Any]:
    out = subprocess.run(
        [sys.executable, "-c", CHILD, algorithm, task], capture_output=True, text=True, check=True, timeout=600
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--algorithms", default=",".join(ALGORITHMS))
    parser.add_argument("--tasks", default=",".join(TASKS))
    args = parser.parse_args()
    machine = machine_info()
    cells = {}
    for algorithm in args.algorithms.split(","):
        for task in args.tasks.split(","):
            cells[f"{algorithm}/{task}"] = measure(algorithm, task)
            print(f"{algorithm}/{task}: {cells[f'{algorithm}/{task}']}", flush=True)
    rows = [
        [
            key,
            f"{c['peak_rss_mib']:.0f}",
            f"{c['model_bytes'] / 1024:.0f}",
            f"{c['row_file_bytes'] / 1024:.1f}",
            f"{c['row_bytes_per_checkpoint'] / 1024:.2f}",
            c["transition_bytes"],
        ]
        for key, c in cells.items()
    ]
    print(
        markdown_table(
            ["cell", "peak RSS MiB", "model KiB", "row file KiB", "+ KiB a checkpoint", "bytes a transition"],
            rows,
            align="lrrrrr",
        )
    )
    write_result("footprint", {"benchmark": "footprint", "machine": machine, "cells": cells})


if __name__ == "__main__":
    main()
