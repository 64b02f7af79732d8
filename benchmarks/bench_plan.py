"""How good is ``shaprl plan``'s estimate? Measured core-hours and wall time of whole studies against it.

For each preset named (default ``smoke`` and ``laptop``) the script prints the cost model's estimate
on this machine's cores, runs the study with ``shaprl sweep``'s own code into a fresh folder
(kept under ``--runs``), and
compares: the measured CPU core-hours (the rows' ``cpu_s``: what the trials' processes used) and
wall time against the estimate's. Studies already run elsewhere can be added without re-running
them (``--folder DIR``: a finished study folder; its rows' CPU is compared with the estimate of its
stored study, its wall time is not, as its runs' wall time is not recorded in one place).

The goal: measured / estimated within 0.75-1.25 for the core-hours. Writes
``benchmarks/results/plan.json``. Usage::

    python benchmarks/bench_plan.py [--presets smoke,laptop] [--folder runs/twin-pilot ...]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_result

from shaprl_ray.common import markdown_table
from shaprl_ray.store.results import ResultStore, read_results
from shaprl_ray.study.cost import estimate, measured
from shaprl_ray.study.study import Study, load_study, stored_study


def run_preset(name: str, runs: Path) -> dict[str, Any]:
    """Run preset ``name`` into a fresh folder under ``runs`` (kept: ``--folder`` compares it again)."""
    from shaprl_ray.training.sweep import RunOptions, sweep

    study = load_study(name)
    forecast = estimate(study)
    out = runs / f"{name}-{time.strftime('%Y%m%dT%H%M%S')}"
    start = time.perf_counter()
    summary = sweep(study, out, RunOptions(progress="off"))
    wall = time.perf_counter() - start
    cpu_h, trials, _ = measured(study, read_results(out).to_dict("records"))
    return {**_compare(name, study, forecast, cpu_h, trials, wall, summary.ok, summary.failed), "folder": str(out)}


def from_folder(folder: str) -> dict[str, Any]:
    store = ResultStore(folder)
    text = store.read_study_file()
    if text is None:
        raise SystemExit(f"{folder}: no study.toml")
    study = stored_study(text, folder)
    rows = read_results(folder)
    cpu_h, trials, priced = measured(study, rows.to_dict("records"))
    statuses = rows["status"]
    return _compare(
        folder,
        study,
        priced,
        cpu_h,
        trials,
        None,
        int((statuses == "ok").sum()),
        int((statuses == "failed").sum()),
    )


def _compare(
    name: str, study: Study, forecast: Any, cpu_h: float, trials: int, wall: float | None, ok: int, failed: int
) -> dict[str, Any]:
    return {
        "study": name,
        "trials": study.n_trials,
        "measured_trials": trials,
        "ok": ok,
        "failed": failed,
        "estimated_cpu_h": forecast.cpu_h,
        "estimated_cpu_h_at_most": forecast.cpu_h_at_most,
        "measured_cpu_h": cpu_h,
        "cpu_ratio": cpu_h / forecast.cpu_h if forecast.cpu_h else None,
        "estimated_wall_s": forecast.wall_s,
        "measured_wall_s": wall,
        "wall_ratio": wall / forecast.wall_s if wall is not None else None,
        "cores": forecast.cores,
        "eval_share": forecast.eval_share,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--presets", default="smoke,laptop", help="presets to run (comma-separated; '' for none)")
    parser.add_argument(
        "--folder",
        action="append",
        default=[],
        help="a study folder to compare too (an unfinished one is compared on the trials it has measured)",
    )
    parser.add_argument("--runs", default="runs/bench-plan", help="where the presets' study folders go (kept)")
    args = parser.parse_args()
    machine = machine_info()
    results = [run_preset(name, Path(args.runs)) for name in args.presets.split(",") if name]
    results += [from_folder(folder) for folder in args.folder]
    print(
        markdown_table(
            ["study", "trials", "estimated core-h", "measured core-h", "measured / estimated", "wall est / measured"],
            [
                [
                    r["study"],
                    r["measured_trials"],
                    f"{r['estimated_cpu_h']:.3f}",
                    f"{r['measured_cpu_h']:.3f}",
                    f"{r['cpu_ratio']:.2f}",
                    "-"
                    if r["measured_wall_s"] is None
                    else f"{r['estimated_wall_s']:.0f} / {r['measured_wall_s']:.0f} s",
                ]
                for r in results
            ],
            align="lrrrrr",
        )
    )
    write_result("plan", {"benchmark": "plan", "machine": machine, "studies": results, "goal": [0.75, 1.25]})


if __name__ == "__main__":
    main()
