"""Scheduling: trials per second and the driver's memory through the sweep's own Tune setup.

``--trials`` trials of near-zero work (a trainable that only calls ``tune.report({"status": "ok"})``)
run through :func:`shaprl_ray.training.sweep.build_tuner`, the very Tuner :func:`shaprl_ray.training.sweep.run_plan`
builds: one trial per plan row, 1 CPU each, actors reused, the study's plan rows and options passed
through ``tune.with_parameters``, the progress and lost-trial callbacks, Tune's auto loggers off
(``TUNE_DISABLE_AUTO_CALLBACK_LOGGERS=1``, set by :func:`shaprl_ray.training.sweep.build_tuner`). The plan rows are the
first ``--trials`` rows of the ``paper`` study.

Recorded: wall time, the time to the first result (start-up) and the steady trials/s after ``--early``
trials; the driver's RSS after every finished trial (a Tune callback) and
its peak (a sampling thread, and ``getrusage``); Ray's own processes' RSS before and after; CPU
seconds of the driver, the workers and Ray's processes. The RSS growth per trial is the slope
between ``--early`` finished trials and the end. Both figures are projected to the 9,600-trial
paper study and set against Ray's reference (10,000 one-second trials on 16 CPUs in 715 s, 625 s
ideal). ``--loggers`` turns Tune's auto loggers back on, for comparison. Usage::

    python benchmarks/bench_scheduling.py [--trials 1000] [--early 100] [--loggers]
"""

from __future__ import annotations

import os
import sys

if "--loggers" in sys.argv:  # build_tuner only sets the default (off) when nothing set it
    os.environ["TUNE_DISABLE_AUTO_CALLBACK_LOGGERS"] = "0"

import argparse
import logging
import tempfile
import threading
import time
from pathlib import Path

import ray
from ray import tune

from shaprl_ray.study.plan import build_plan
from shaprl_ray.study.study import load_study
from shaprl_ray.training.cluster import connect_ray
from shaprl_ray.training.failures import RecordLostTrials
from shaprl_ray.training.progress import Progress
from shaprl_ray.training.sweep import TrialOptions, build_tuner

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import CpuSampler, descendants, machine_info, peak_rss_mib, rss_mib, write_result

from shaprl_ray.common import markdown_table

PAPER_TRIALS = 9_600
# Ray's published scalability figure: 10,000 trials of 1 s each on 16 CPUs took 715 s against 625 s ideal.
RAY_REFERENCE = {"trials": 10_000, "trial_s": 1.0, "cpus": 16, "wall_s": 715.0, "ideal_s": 625.0}


def trivial(config: dict, plan: dict, out: str, options: TrialOptions) -> None:
    """Near-zero work: the trial's only action is the report every real trial ends with."""
    tune.report({"status": "ok"})


class RssPerTrial(tune.Callback):
    """The driver's RSS (MiB) each time a trial reports, in the driver's own process."""

    def __init__(self) -> None:
        self.done, self.start = 0, time.perf_counter()
        self.samples: list[tuple[int, float, float]] = []

    def on_trial_result(self, iteration: int, trials: list, trial, result: dict, **info) -> None:
        self.done += 1
        self.samples.append((self.done, round(time.perf_counter() - self.start, 3), round(rss_mib(), 2)))


class PeakRss:
    """A thread sampling this process's RSS every ``interval`` s; ``peak`` is the highest seen."""

    def __init__(self, interval: float = 0.05) -> None:
        self.interval, self.peak, self._stop = interval, 0.0, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            self.peak = max(self.peak, rss_mib())

    def __enter__(self) -> PeakRss:
        self.peak = rss_mib()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def ray_rss() -> dict[str, float]:
    """RSS (MiB) of Ray's processes under this driver, by name."""
    out: dict[str, float] = {}
    for pid in descendants():
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        name = cmd[0].decode(errors="replace") if cmd and cmd[0] else "?"
        name = name if name.startswith("ray::") else Path(name).name
        if name.startswith("python"):
            name = " ".join(Path(c.decode(errors="replace")).name for c in cmd[:2])
        out[name] = round(out.get(name, 0.0) + rss_mib(pid), 1)
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def rss_at(samples: list[tuple[int, float, float]], n: int) -> float:
    return next(rss for done, _, rss in samples if done >= n)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1000)
    parser.add_argument("--early", type=int, default=100, help="RSS growth is measured from here to the end")
    parser.add_argument("--loggers", action="store_true", help="turn Tune's auto loggers back on (comparison)")
    args = parser.parse_args()
    logging.getLogger("ray").setLevel(logging.WARNING)
    logging.getLogger("ray.tune.analysis.experiment_analysis").setLevel(logging.ERROR)
    machine = machine_info()
    loggers = os.environ.get("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS") != "1"
    rows = build_plan(load_study("paper"))[: args.trials]
    plan = {row["trial_id"]: row for row in rows}

    t = time.perf_counter()
    connect_ray(None, quiet=True)  # the embedded Ray run_plan starts
    ray_init_s = time.perf_counter() - t
    cpus = ray.cluster_resources().get("CPU")
    rss_before, ray_before = rss_mib(), ray_rss()
    try:
        with tempfile.TemporaryDirectory(prefix="bench-scheduling-") as out:
            options = TrialOptions()
            recorder = RssPerTrial()
            tuner = build_tuner(
                tune.with_parameters(trivial, plan=plan, out=out, options=options),
                list(plan),
                {"cpu": 1, "gpu": 0},
                storage_path=f"{out}/tune",
                name="bench-scheduling",
                callbacks=[Progress(len(rows), mode="off"), RecordLostTrials(plan, out), recorder],
            )
            t = time.perf_counter()
            with PeakRss() as peak, CpuSampler() as cpu:
                grid = tuner.fit()
            wall = time.perf_counter() - t
            errors = sum(1 for i in range(len(grid)) if grid[i].error)
            storage_mib = sum(f.stat().st_size for f in Path(out).rglob("*") if f.is_file()) / 2**20
            ray_after = ray_rss()
            rss_end = rss_mib()
            del grid, tuner
    finally:
        ray.shutdown()

    n, early = len(rows), min(args.early, len(rows) - 1)
    samples = recorder.samples
    rss_early, rss_last = rss_at(samples, early), samples[-1][2]
    growth_kib = (rss_last - rss_early) * 1024 / (samples[-1][0] - early)
    t_early = next(s for done, s, _ in samples if done >= early)
    late_rate = (samples[-1][0] - early) / (samples[-1][1] - t_early)
    first_s = samples[0][1]  # fit() to the first result: actor start-up, imports, the plan to the object store
    per_trial_ms = 1000 / late_rate  # steady state: from `early` finished trials to the end
    slots = int(cpus or 2)
    ref = RAY_REFERENCE
    ref_extra = ref["wall_s"] - ref["ideal_s"]
    figures = {
        "trials": n,
        "errors": errors,
        "auto_loggers": loggers,
        "wall_s": wall,
        "trials_per_s": n / wall,
        "trials_per_s_after_early": late_rate,
        "ray_init_s": ray_init_s,
        "cluster_cpus": cpus,
        "first_result_s": first_s,
        "driver_ms_per_trial": per_trial_ms,
        "overhead_ms_per_trial_slot": per_trial_ms * slots,
        "driver_rss_mib": {
            "before": rss_before,
            f"after_{early}": rss_early,
            f"after_{n}": rss_last,
            "end": rss_end,
            "peak_sampled": peak.peak,
            "peak_getrusage": peak_rss_mib(),
        },
        "driver_rss_growth_kib_per_trial": growth_kib,
        "ray_processes_rss_mib": {
            "before": ray_before,
            "after": ray_after,
            "total_before": sum(ray_before.values()),
            "total_after": sum(ray_after.values()),
        },
        "tune_storage_mib": storage_mib,
        "cpu_s": cpu.by_kind(),
        "cpu_s_per_process": cpu.per_process(),
        "projection_paper": {
            "trials": PAPER_TRIALS,
            "scheduling_s_2_slots": first_s + PAPER_TRIALS * per_trial_ms / 1000,
            "overhead_per_trial_slot_s": per_trial_ms * slots / 1000,
            "driver_rss_mib": rss_early + (PAPER_TRIALS - early) * growth_kib / 1024,
        },
        "ray_reference": {
            **ref,
            "extra_s": ref_extra,
            "driver_ms_per_trial": ref_extra / ref["trials"] * 1000,
            "overhead_ms_per_trial_slot": ref_extra / (ref["trials"] / ref["cpus"]) * 1000,
            "efficiency": ref["ideal_s"] / ref["wall_s"],
        },
    }
    figures["ratio_driver_ms_per_trial_vs_ray"] = (
        figures["driver_ms_per_trial"] / figures["ray_reference"]["driver_ms_per_trial"]
    )
    figures["ratio_slot_overhead_vs_ray"] = (
        figures["overhead_ms_per_trial_slot"] / figures["ray_reference"]["overhead_ms_per_trial_slot"]
    )
    p, r = figures["projection_paper"], figures["ray_reference"]
    body = [
        ["trials (near-zero work)", f"{n}", f"{ref['trials']:,} x 1 s"],
        ["CPUs (trial slots)", f"{cpus:g}", f"{ref['cpus']}"],
        ["wall s", f"{wall:.1f}", f"{ref['wall_s']:.0f} (ideal {ref['ideal_s']:.0f})"],
        ["fit() to the first result s", f"{first_s:.1f}", ""],
        [
            f"trials/s: whole run / after the first {early}",
            f"{n / wall:.1f} / {late_rate:.1f}",
            f"{ref['trials'] / ref['wall_s']:.1f}",
        ],
        [
            "driver ms per trial (steady state)",
            f"{per_trial_ms:.1f}",
            f"{r['driver_ms_per_trial']:.1f} (extra / trials)",
        ],
        ["overhead ms per trial in each slot", f"{per_trial_ms * slots:.0f}", f"{r['overhead_ms_per_trial_slot']:.0f}"],
        [
            f"driver RSS MiB: start / after {early} / after {n}",
            f"{rss_before:.0f} / {rss_early:.0f} / {rss_last:.0f}",
            "",
        ],
        ["driver RSS peak MiB (sampled / getrusage)", f"{peak.peak:.0f} / {peak_rss_mib():.0f}", ""],
        ["driver RSS growth KiB per trial", f"{growth_kib:.1f}", ""],
        ["Ray processes RSS MiB before / after", f"{sum(ray_before.values()):.0f} / {sum(ray_after.values()):.0f}", ""],
        ["Tune storage MiB", f"{storage_mib:.1f}", ""],
        [
            f"paper study ({PAPER_TRIALS:,} trials): scheduling on 2 slots",
            f"{p['scheduling_s_2_slots'] / 60:.1f} min",
            "",
        ],
        ["paper study: projected driver RSS MiB", f"{p['driver_rss_mib']:.0f}", ""],
    ]
    text = markdown_table(["figure", "this run", "Ray reference"], body, align="lrr")
    print()
    print(f"{n} trials through build_tuner (auto loggers {'on' if loggers else 'off'}), {errors} errors")
    print(text)
    name = "scheduling-loggers" if loggers else "scheduling"
    path = write_result(
        name,
        {
            "benchmark": name,
            "machine": machine,
            "figures": figures,
            "rss_per_trial": samples[:: max(1, n // 200)] + samples[-1:],
            "table": text,
        },
    )
    print(f"written to {path}")


if __name__ == "__main__":
    main()
