"""The laptop study's pilot: run it, measure its CPU time, and turn it into the first-study page's numbers.

    nice -n 10 python analysis/laptop_pilot.py run --out /work/runs/pilot   # rerun to resume
    python analysis/laptop_pilot.py report --out /work/runs/pilot # -> analysis/results/laptop_pilot.{json,md}

``run`` is ``shaprl sweep --study laptop --out OUT`` plus a clock: every few seconds it reads the CPU
time (user + system) of the sweep and every process under it (Ray's head processes, the trial
actors) from ``/proc``, so the cost is measured in CPU seconds, which a shared machine does not
inflate, not only in wall time, which it does. Each run appends its totals to ``OUT/cpu.json``;
a resumed study adds its runs. A process that ends between two readings loses at most one interval
of CPU time (the trial actors live for the whole sweep, so that is Ray's short-lived helpers).

``report`` analyses the pilot's dataset with ``shaprl analyze``'s pipeline for the ``gap`` and
``j_target`` targets, and scores each surrogate's cross-validated R^2 against two baselines on the
same folds: the constant (the pipeline's own) and the **context** baseline, the training folds' mean
of each test row's task x direction cell (what one knows without any hyperparameter). A surrogate
is worth reading only where it beats the context baseline. It repeats that on halves of the pilot
(one seed; half the configurations) to show how the answer grows with the budget, and writes
``analysis/results/laptop_pilot.json`` and ``analysis/results/laptop_pilot.md``, which ``docs/generate.py`` copies
into ``docs/first-study.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "analysis" / "results" / "laptop_pilot"
STUDY = "laptop"
CLOCK_TICK = os.sysconf("SC_CLK_TCK")


def _tree_cpu(root: int) -> dict[int, float]:
    """CPU seconds (user + system) of ``root`` and every live process under it, by pid."""
    parent, cpu = {}, {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:  # ended while being read
            continue
        pid = int(entry.name)
        parent[pid] = int(fields[1])  # the fields after "(comm)": state, ppid, ..., utime at 11, stime at 12
        cpu[pid] = (int(fields[11]) + int(fields[12])) / CLOCK_TICK
    inside, frontier = {root}, [root]
    while frontier:
        frontier = [pid for pid, ppid in parent.items() if ppid in frontier and pid not in inside]
        inside.update(frontier)
    return {pid: cpu[pid] for pid in inside if pid in cpu}


def _trained(out: Path) -> int:
    """Trials of ``out`` with a row (0 before the first run)."""
    from shaprl_ray.store.results import ResultStore

    return len(ResultStore(out).statuses()) if (out / "results").is_dir() else 0


def run(out: Path, interval: float, stop_at: datetime | None) -> int:
    """Run (or resume) the laptop study into ``out`` and append its CPU and wall time to ``out/cpu.json``.

    :param stop_at: when to stop the sweep (UTC; None: when it ends). It is interrupted like a
        Ctrl-C, so the trials in flight then are lost (their CPU time is counted, their rows are
        not) and a rerun trains them again.
    """
    command = [sys.executable, "-m", "shaprl_ray", "sweep", "--study", STUDY, "--out", str(out), "--progress", "log"]
    before = _trained(out)
    start = time.perf_counter()
    # A session of its own, so that stopping it reaches Ray's processes too and nothing else.
    process = subprocess.Popen(command, start_new_session=True)
    seen: dict[int, float] = {}
    stopped = False
    while process.poll() is None:
        for pid, seconds in _tree_cpu(process.pid).items():
            seen[pid] = max(seen.get(pid, 0.0), seconds)
        if stop_at is not None and not stopped and datetime.now(UTC) >= stop_at:
            stopped = True
            os.killpg(process.pid, signal.SIGINT)
            try:
                process.wait(timeout=120)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGTERM)
        time.sleep(interval)
    wall = time.perf_counter() - start
    log = out / "cpu.json"
    runs = json.loads(log.read_text())["runs"] if log.is_file() else []
    runs.append(
        {
            "returncode": process.returncode,
            "stopped": stopped,
            "wall_s": wall,
            "cpu_s": sum(seen.values()),
            "processes": len(seen),
            "trials_before": before,
            "trials_after": _trained(out),
            "nice": os.nice(0),
            "load_average_at_end": os.getloadavg(),
        }
    )
    log.write_text(json.dumps({"study": STUDY, "runs": runs}, indent=2) + "\n")
    print(f"laptop_pilot: run took {wall / 60:.1f} min wall, {sum(seen.values()) / 60:.1f} min CPU; {log}")
    return 0 if stopped else process.returncode


# A surrogate worth reading beats the context baseline by at least this much R^2 and is informative.
MIN_GAIN = 0.05
TARGETS = ("gap", "transfer_ratio")
#: Sub-budgets of the pilot: which rows each keeps.
BUDGETS: dict[str, Callable[[pd.DataFrame], np.ndarray]] = {
    "the pilot": lambda f: np.ones(len(f), bool),
    "one seed": lambda f: f["trial_id"].str.endswith("-s0").to_numpy(),
    "half the configurations": lambda f: (f["config_id"].str[-3:].astype(int) % 2 == 0).to_numpy(),
}


def _measured(runs: list[dict[str, Any]]) -> tuple[float, int]:
    """CPU seconds and trials of the runs this script measured (a run without counts trained unmeasured trials)."""
    measured = [r for r in runs if "trials_after" in r]
    return sum(r["cpu_s"] for r in measured), sum(r["trials_after"] - r["trials_before"] for r in measured)


def _model_cpu_s(plan: pd.DataFrame, study: Any) -> pd.Series:
    """Each planned trial's CPU seconds by ``core_hours.json``'s per-cell rates, scaled to the study's budget."""
    cells = json.loads((ROOT / "benchmarks" / "results" / "core_hours.json").read_text())["figures"]
    per_cell = cells["estimate_cpu_clock"]["per_cell"]
    keys = plan["algorithm"] + "/" + plan["task"] + "/" + plan["direction"]
    return keys.map(
        lambda k: (
            per_cell[k]["train_s"] * study.train_steps / 100_000
            + per_cell[k]["eval_s_at_most"] * study.eval_episodes / 10
        )
    )


def _analyse(rows: pd.DataFrame, workdir: Path, name: str, target: str) -> list[dict[str, Any]]:
    """``shaprl analyze``'s pipeline (default options) on ``rows`` for ``target``: every scope's trust figures."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from shaprl_ray.analysis.options import AnalysisOptions
    from shaprl_ray.analysis.pipeline import run_analysis
    from shaprl_ray.errors import DatasetError
    from shaprl_ray.report.page import render_report
    from shaprl_ray.store.schema import SCHEMA

    dataset = workdir / f"{name}.parquet"
    pq.write_table(pa.Table.from_pandas(rows[list(SCHEMA.names)], schema=SCHEMA, preserve_index=False), dataset)
    try:
        summary = run_analysis(dataset, workdir / f"{name}-{target}", AnalysisOptions(target=target))
    except DatasetError:  # too few configurations for any scope's folds
        return []
    render_report(summary, workdir / f"{name}-{target}")  # as `shaprl analyze` does: its time is the pilot's
    return [
        {
            "scope": s.scope,
            "rows": s.n_rows,
            "configs": s.n_configs,
            "cv_r2": s.cv_r2,
            "cv_r2_low": s.cv_r2_low,
            "context_r2": s.context_cv_r2,
            "ceiling": s.r2_ceiling,
            "informative": s.informative,
            "worth_reading": bool(s.informative and (s.hp_gain_r2 or 0.0) >= MIN_GAIN),
        }
        for s in summary.surrogates
    ]


def report(out: Path) -> dict[str, Any]:
    """The pilot's cost and the quality of its surrogates, as ``analysis/results/laptop_pilot.{json,md}``."""
    import tempfile

    from shaprl_ray.store.results import ResultStore, read_results
    from shaprl_ray.study.study import load_study

    study = load_study(STUDY)
    rows = read_results(out)
    plan = ResultStore(out).read_plan()
    runs = json.loads((out / "cpu.json").read_text())["runs"]
    cpu_s, measured = _measured(runs)
    if not measured:
        raise SystemExit(f"laptop_pilot: {out}/cpu.json has no measured run with trials; run `run` first")
    model = _model_cpu_s(plan, study)
    trained = plan["trial_id"].isin(rows["trial_id"])
    per_trial = cpu_s / measured
    # The measured trials' CPU against the per-cell model's, applied to the whole plan: the cells differ
    # by less than the model's own spread, and the pilot's trials ran in plan order (see render()).
    ratio = per_trial / float(model[trained].iloc[-measured:].mean())
    concurrency = json.loads((ROOT / "benchmarks" / "results" / "concurrency.json").read_text())["figures"]
    speedup = float(concurrency["throughput_ratio_trials"])  # 2 trials at once on 2 cores, against 1
    plan_cpu_s = float(model.sum()) * ratio
    result: dict[str, Any] = {
        "study": STUDY,
        "command": "python analysis/laptop_pilot.py report --out OUT",
        "planned_trials": len(plan),
        "trained_trials": len(rows),
        "measured_trials": measured,
        "failed_trials": int((rows["status"] != "ok").sum()),
        "cells_trained": rows.groupby(["algorithm", "task"]).size().rename(None).to_dict(),
        "train_steps": study.train_steps,
        "eval_episodes": study.eval_episodes,
        "cpu_s": cpu_s,
        "wall_s": sum(r["wall_s"] for r in runs),
        "nice": [r.get("nice") for r in runs],
        "load_average_at_end": [r["load_average_at_end"][0] for r in runs],
        "cpu_s_per_trial": per_trial,
        "model_cpu_s_per_trial": float(model.mean()),
        "measured_over_model": ratio,
        "two_core_speedup": speedup,
        "plan_cpu_hours": plan_cpu_s / 3600,
        "idle_2_core_hours": [plan_cpu_s / 2 / 3600, plan_cpu_s / speedup / 3600],
        "j_source": {
            f"{a}/{t}": round(float(v), 1)
            for (a, t), v in rows.groupby(["algorithm", "task"])["j_source"].median().items()
        },
        "targets": {},
    }
    result["cells_trained"] = {f"{a}/{t}": int(n) for (a, t), n in result["cells_trained"].items()}
    with tempfile.TemporaryDirectory(prefix="laptop-pilot-") as tmp:
        for target in TARGETS:
            result["targets"][target] = {}
            for name, keep in BUDGETS.items():
                if target != TARGETS[0] and name != "the pilot":
                    continue  # the smaller budgets for the paper's target only: each analysis takes minutes here
                t0 = time.perf_counter()
                scores = _analyse(rows[keep(rows)].reset_index(drop=True), Path(tmp), name.replace(" ", "-"), target)
                result["targets"][target][name] = scores
                if target == "gap" and name == "the pilot":
                    result["analysis_s"] = time.perf_counter() - t0
    RESULT.with_suffix(".json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    RESULT.with_suffix(".md").write_text(render(result))
    return result


def _r2(v: float | None) -> str:
    return "—" if v is None or not np.isfinite(v) else f"{v:.2f}"


def render(r: dict[str, Any]) -> str:
    """The first-study page's generated section, from ``analysis/results/laptop_pilot.json``."""
    done = r["trained_trials"] == r["planned_trials"]
    cells = ", ".join(f"{k} {n}" for k, n in r["cells_trained"].items())
    low, high = r["idle_2_core_hours"]
    lines = [
        "# The laptop pilot",
        "",
        f"Generated by `{r['command']}` from a run of the `{r['study']}` preset on this project's shared 2-core "
        f"development machine (at nice {max(n or 0 for n in r['nice'])}, beside other work): "
        f"{r['trained_trials']} of its {r['planned_trials']} trials "
        + ("(the whole study)" if done else "(stopped there; trials run in plan order, so the last cells are short)")
        + f", {r['failed_trials']} failed. Trials per cell: {cells}. The CPU time was measured for the "
        f"{r['measured_trials']} trials trained under `analysis/laptop_pilot.py run`.",
        "",
        "| cost | measured |",
        "|---|---:|",
        f"| CPU time per trial, all processes of the sweep (Ray included; {r['train_steps']:,} steps, "
        f"{r['eval_episodes']} evaluation episodes per engine) | **{r['cpu_s_per_trial']:.0f} s** |",
        f"| the same by the per-cell rates of `benchmarks/results/core_hours.json` (training and evaluation only) | "
        f"{r['model_cpu_s_per_trial']:.0f} s |",
        f"| the whole study's CPU time (the rates' per-cell mix, scaled by measured / rates = "
        f"{r['measured_over_model']:.2f}) | {r['plan_cpu_hours']:.2f} core-hours |",
        f"| **wall time of all {r['planned_trials']} trials on an idle 2-core laptop** (two at once run "
        f"{r['two_core_speedup']:.2f}x to 2x one) | **{60 * low:.0f} to {60 * high:.0f} min** |",
        f"| wall time of the measured run(s) here (shared, low priority: says little) | {r['wall_s'] / 3600:.1f} h |",
        f"| the analysis (`shaprl analyze`, gap, report included) | {r['analysis_s'] / 60:.1f} min |",
        "",
        "Median source return of the trained policies: "
        + ", ".join(f"{k} {v:g}" for k, v in r["j_source"].items())
        + ".",
        "",
        "What the surrogates can say, per target, for the pilot and (for the gap) two smaller budgets cut out of "
        "it (one seed; every other configuration): the cross-validated R^2 (its 95% interval's lower end in brackets), "
        "the context baseline (each row predicted by its task x direction mean: what one knows without a "
        "configuration), the seed ceiling (the most any model of the configuration can reach), and whether the "
        f"scope is worth reading: informative (the report's test) and {MIN_GAIN} or more above the context baseline.",
    ]
    for target, budgets in r["targets"].items():
        lines += ["", f"## Target: {target}", ""]
        lines += [
            "| rows kept | scope | rows | configurations | CatBoost R^2 | context R^2 | seed ceiling | worth reading |",
            "|---|---|---:|---:|---:|---:|---:|---|",
        ]
        for budget, scopes in budgets.items():
            if not scopes:
                lines.append(f"| {budget} | — | | | too few configurations for the folds | | | no |")
            for s in scopes:
                lines.append(
                    f"| {budget} | {s['scope']} | {s['rows']} | {s['configs']} | {_r2(s['cv_r2'])} "
                    f"[{_r2(s['cv_r2_low'])}] | {_r2(s['context_r2'])} | {_r2(s['ceiling'])} | "
                    f"{'yes' if s['worth_reading'] else 'no'} |"
                )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="run or resume the laptop study, measuring its CPU time")
    p.add_argument("--out", type=Path, required=True, help="the pilot's study folder (outside the repository)")
    p.add_argument("--interval", type=float, default=2.0, help="seconds between CPU readings")
    p.add_argument(
        "--stop-at",
        type=lambda s: datetime.fromisoformat(s).replace(tzinfo=UTC),
        help="stop the sweep at this UTC time (e.g. 2026-12-15T07:25); a rerun resumes",
    )
    p = sub.add_parser("report", help="turn the pilot into analysis/results/laptop_pilot.json and .md")
    p.add_argument("--out", type=Path, required=True, help="the pilot's study folder")
    p = sub.add_parser("render", help="rewrite analysis/results/laptop_pilot.md from its .json")
    args = parser.parse_args(argv)
    if args.command == "run":
        return run(args.out, args.interval, args.stop_at)
    if args.command == "report":
        report(args.out)
    else:
        RESULT.with_suffix(".md").write_text(render(json.loads(RESULT.with_suffix(".json").read_text())))
    print(f"laptop_pilot: wrote {RESULT}.json and .md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
