"""Driver memory over a long sweep: one Tuner run of all trials against Tuner runs in chunks.

    python benchmarks/bench_driver_memory.py [--trials 1200] [--chunk 300]

Near-zero trials (the trainable only reports) through :func:`shaprl_ray.training.sweep.fit_in_chunks`, the
loop :func:`shaprl_ray.training.sweep.run_plan` runs, on the 2-CPU embedded Ray: first with one chunk
holding every trial (what a single Tuner does), then with ``--chunk`` trials per Tuner run, in the
same process. Reports the driver's RSS growth per trial in each, from ``--chunk`` finished trials
(start-up and first-use allocations excluded) to the end.
"""

from __future__ import annotations

import argparse
import gc
import logging
import os
import tempfile
import time

os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")

import ray
from _common import machine_info, rss_mib, write_result
from ray import tune

from shaprl_ray.common import markdown_table
from shaprl_ray.study.plan import build_plan
from shaprl_ray.study.study import load_study
from shaprl_ray.training.cluster import connect_ray
from shaprl_ray.training.sweep import TrialOptions, fit_in_chunks

PAPER_TRIALS = 9600


def trivial(config: dict, plan: dict, out: str, options: TrialOptions) -> None:
    tune.report({"status": "ok"})


class RssAfterTrial(tune.Callback):
    """(finished trials, driver RSS MiB) after every trial."""

    def __init__(self) -> None:
        self.samples: list[tuple[int, float]] = []

    def on_trial_result(self, iteration: int, trials: list, trial, result: dict, **info) -> None:
        self.samples.append((len(self.samples) + 1, rss_mib()))


def run(ids: list[str], plan: dict, size: int, early: int) -> dict:
    recorder = RssAfterTrial()
    with tempfile.TemporaryDirectory(prefix="bench-memory-") as out:
        start = time.perf_counter()
        fit_in_chunks(
            tune.with_parameters(trivial, plan=plan, out=out, options=TrialOptions()),
            ids,
            {"cpu": 1, "gpu": 0},
            size,
            storage_path=f"{out}/tune",
            name="bench-memory",
            callbacks=[recorder],
        )
        wall = time.perf_counter() - start
    gc.collect()
    first = min(early, len(ids))
    rss_first = recorder.samples[first - 1][1]
    rss_last = recorder.samples[-1][1]
    growth = (rss_last - rss_first) * 1024 / max(len(ids) - first, 1)
    return {
        "chunk": size,
        "trials": len(ids),
        "wall_s": wall,
        f"rss_after_{early}_mib": rss_first,
        "rss_end_mib": rss_last,
        "growth_kib_per_trial": growth,
        "paper_driver_mib": rss_first + (PAPER_TRIALS - first) * growth / 1024,
        "rss_per_trial": recorder.samples[:: max(1, len(ids) // 100)],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1200)
    parser.add_argument("--chunk", type=int, default=300)
    args = parser.parse_args()
    logging.getLogger("ray").setLevel(logging.WARNING)
    logging.getLogger("ray.tune.analysis.experiment_analysis").setLevel(logging.ERROR)
    machine = machine_info()
    rows = build_plan(load_study("paper"))[: args.trials]
    plan = {row["trial_id"]: row for row in rows}
    ids = list(plan)
    connect_ray(None, quiet=True)
    try:
        rss_start = rss_mib()
        # The one-run case first: the chunked one then runs on an already grown heap, so its
        # growth is not flattered by memory the first run freed.
        runs = [run(ids, plan, len(ids), args.chunk), run(ids, plan, args.chunk, args.chunk)]
    finally:
        ray.shutdown()
    body = [
        [
            f"{r['chunk']:,}",
            f"{r['wall_s']:.1f}",
            f"{r[f'rss_after_{args.chunk}_mib']:.0f}",
            f"{r['rss_end_mib']:.0f}",
            f"{r['growth_kib_per_trial']:.1f}",
            f"{r['paper_driver_mib']:.0f}",
        ]
        for r in runs
    ]
    text = markdown_table(
        [
            "trials per Tuner run",
            "wall s",
            f"RSS after {args.chunk} trials MiB",
            "RSS end MiB",
            "growth KiB/trial",
            f"projected at {PAPER_TRIALS:,} MiB",
        ],
        body,
        align="rrrrrr",
    )
    print(f"{args.trials} near-zero trials; driver RSS at start {rss_start:.0f} MiB")
    print(text)
    path = write_result(
        "driver_memory",
        {"benchmark": "driver_memory", "machine": machine, "rss_start_mib": rss_start, "runs": runs, "table": text},
    )
    print(f"written to {path}")


if __name__ == "__main__":
    main()
