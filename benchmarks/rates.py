"""Fold the benchmarks' measurements into the cost model's rates, ``shaprl_ray/study/rates.json``.

``shaprl plan`` and ``shaprl sweep``'s estimate (:mod:`shaprl_ray.study.cost`) read that file, which
ships with the package; this script writes it from the results files that the benchmarks wrote:

==========================  ===========================================================================
rates.json key              from
==========================  ===========================================================================
train_steps_per_cpu_s.sb3   ``core_hours.json``: training steps per CPU second, per algorithm/task/engine
train_steps_per_cpu_s.sbx   SB3's rate times SBX's measured speed-up in the same run (``backends.json``:
                            its MuJoCo ratio for a MuJoCo source, its PyBullet ratio for a PyBullet one)
eval_steps_per_cpu_s        ``core_hours.json``: deterministic predict + step per CPU second (SBX's:
                            times its measured evaluation speed-up)
jit_cpu_s.sbx               ``backends.json``: SBX's JIT compilation, CPU seconds a trial
episode_steps               mean evaluation episode lengths: per algorithm/task/engine in this project's
                            committed studies (:data:`EPISODE_SOURCES`); else per task/engine the
                            zero-action episode of ``twins_datasheet.json`` (a policy that has learned
                            nothing; a task that never ends, such as HalfCheetah, has none: the limit)
footprint                   ``footprint.json``: peak memory, model and row bytes, build and env CPU
parallel                    ``concurrency.json``: 2 trials on 2 cores, each one's speed and CPU
run_overhead_s              ``overhead.json``: Ray's start and shutdown
worker_start_cpu_s          ``concurrency.json``: a trial actor's first imports
trial_overhead_cpu_s        ``overhead.json``: the sweep's own work per trial
==========================  ===========================================================================

Usage::

    python benchmarks/rates.py           # rewrite shaprl_ray/study/rates.json
    python benchmarks/rates.py --check   # exit 1 if it differs from what the results files give
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
RATES = REPO / "shaprl_ray" / "study" / "rates.json"
#: Committed study rows whose evaluation episode lengths stand for "a study's" (relative to the repo).
EPISODE_SOURCES: tuple[str, ...] = ()
EPISODE_LIMIT = 1000


def _load(name: str) -> dict[str, Any] | None:
    path = RESULTS / f"{name}.json"
    return json.loads(path.read_text()) if path.is_file() else None


def _origin(data: dict[str, Any] | None, name: str) -> dict[str, Any]:
    if data is None:
        return {"file": f"benchmarks/results/{name}.json", "missing": True}
    machine = data.get("machine", {})
    return {
        "file": f"benchmarks/results/{name}.json",
        "started": machine.get("started"),
        "commit": (machine.get("git") or {}).get("commit"),
        "cpu_model": machine.get("cpu_model"),
        "nproc": machine.get("nproc"),
    }


def episode_steps(datasheet: dict[str, Any] | None) -> dict[str, float]:
    """Mean evaluation episode length per ``algorithm/task/engine`` over :data:`EPISODE_SOURCES`'
    rows, and per ``task/engine`` the datasheet's zero-action episode."""
    lengths: dict[str, float] = {}
    for task, sheet in (datasheet or {}).get("tasks", {}).items():
        for engine, falls in (sheet.get("fall_time") or {}).items():
            if falls:
                lengths[f"{task}/{engine}"] = round(sum(falls) / len(falls), 1)
    if not EPISODE_SOURCES:
        return lengths
    import pandas as pd

    from shaprl_ray.store.results import read_results
    from shaprl_ray.vocab import engines_of

    frame = pd.concat([read_results(REPO / s, budget="all") for s in EPISODE_SOURCES], ignore_index=True)
    frame = frame[frame["status"] == "ok"]
    measured: dict[str, list[float]] = {}
    for row in frame.itertuples():
        source, target = engines_of(row.direction)
        measured.setdefault(f"{row.algorithm}/{row.task}/{source}", []).append(row.ep_len_source)
        measured.setdefault(f"{row.algorithm}/{row.task}/{target}", []).append(row.ep_len_target)
    return {**lengths, **{k: round(sum(v) / len(v), 1) for k, v in sorted(measured.items())}}


def compose() -> dict[str, Any]:
    """rates.json's content from the results files."""
    core, footprint = _load("core_hours"), _load("footprint")
    concurrency, overhead, backends = _load("concurrency"), _load("overhead"), _load("backends")
    if core is None or footprint is None or concurrency is None or overhead is None:
        raise SystemExit("rates: core_hours, footprint, concurrency and overhead results are all needed")
    sb3 = {k: round(v["train_steps_per_cpu_s"], 2) for k, v in core["rates"].items()}
    sb3_eval = {
        f"{cell.rsplit('/', 1)[0]}/{engine}": round(r["cpu"], 2)
        for cell, v in core["rates"].items()
        for engine, r in v["eval_steps_per_s"].items()
        if cell.endswith("/mujoco")  # the policy's evaluation rate in each engine, measured once per cell
    }
    train, evaluation, jit = {"sb3": sb3}, {"sb3": sb3_eval}, {}
    if backends is not None:
        cells = backends["cells"]

        def ratio(key: str, name: str) -> float | None:
            cell, engine = key.rsplit("/", 1)
            if cell not in cells:
                return None
            return cells[cell][
                "ratio_pybullet"
                if name == "train" and engine == "pybullet"
                else ("ratio" if name == "train" else "eval_ratio")
            ]

        train["sbx"] = {k: round(v * r, 2) for k, v in sb3.items() if (r := ratio(k, "train")) is not None}
        evaluation["sbx"] = {k: round(v * r, 2) for k, v in sb3_eval.items() if (r := ratio(k, "eval")) is not None}
        jit["sbx"] = {cell: round(c["sbx"]["jit_cpu_s"], 2) for cell, c in cells.items()}
    cells = footprint["cells"]
    env_cpu: dict[str, float] = {}
    for key, c in cells.items():
        task = key.split("/", 1)[1]
        for engine, seconds in c["env_cpu_s"].items():
            env_cpu.setdefault(f"{task}/{engine}", round(seconds, 4))
    figures = concurrency["figures"]
    steady = figures["worker_cpu_s_per_trial_steady"]
    return {
        "about": "measured rates of the cost model (shaprl_ray/study/cost.py); written by benchmarks/rates.py",
        "sources": {
            name: _origin(data, name)
            for name, data in (
                ("core_hours", core),
                ("footprint", footprint),
                ("concurrency", concurrency),
                ("overhead", overhead),
                ("backends", backends),
                ("twins_datasheet", _load("twins_datasheet")),
            )
        },
        "train_steps_per_cpu_s": train,
        "eval_steps_per_cpu_s": evaluation,
        "jit_cpu_s": jit,
        "episode_limit": EPISODE_LIMIT,
        "episode_steps": episode_steps(_load("twins_datasheet")),
        "episode_sources": list(EPISODE_SOURCES),
        "env_cpu_s": env_cpu,
        "footprint": {
            k: {
                "peak_rss_mib": round(c["peak_rss_mib"], 1),
                "model_bytes": c["model_bytes"],
                "row_file_bytes": c["row_file_bytes"],
                "row_bytes_per_checkpoint": round(c["row_bytes_per_checkpoint"], 1),
                "transition_bytes": c["transition_bytes"],
                "default_buffer_size": c["default_buffer_size"],
                "build_cpu_s": round(c["build_cpu_s"], 4),
            }
            for k, c in cells.items()
        },
        "parallel": {
            "slots": 2,
            "per_trial_speed": round(figures["per_trial_speed_ratio"], 4),
            "cpu_per_trial": round(steady["2"] / steady["1"], 4),
        },
        "run_overhead_s": round(overhead["figures"]["ray_startup_and_shutdown_s"], 2),
        "worker_start_cpu_s": round(figures["actor_startup_cpu_s"]["1"], 2),
        "trial_overhead_cpu_s": round(overhead["figures"]["per_trial_overhead_amortised_s"], 4),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if rates.json is stale")
    args = parser.parse_args(argv)
    text = json.dumps(compose(), indent=1, sort_keys=True) + "\n"
    if args.check:
        if not RATES.is_file() or RATES.read_text() != text:
            print(f"{RATES.relative_to(REPO)} is stale: python benchmarks/rates.py", file=sys.stderr)
            return 1
        return 0
    RATES.write_text(text)
    print(f"wrote {RATES.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
