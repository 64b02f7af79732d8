"""The laptop study's pilot: run it, measure its CPU time, and turn it into the first-study page's numbers.

    nice -n 10 python analysis/laptop_pilot.py run --out /work/runs/pilot     # rerun to resume
    python analysis/laptop_pilot.py report --out /work/runs/pilot             # -> analysis/laptop_pilot.{json,md}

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
``analysis/laptop_pilot.json`` and ``analysis/laptop_pilot.md``, which ``docs/generate.py`` copies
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
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from sklearn.metrics import r2_score

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "analysis" / "laptop_pilot"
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


def _context_r2(rows: pd.DataFrame, y: np.ndarray, folds: list[tuple[np.ndarray, np.ndarray]]) -> float:
    """Out-of-fold R^2 of the context baseline: each test row gets its task x direction cell's training mean."""
    cells = (rows["task"] + "/" + rows["direction"]).to_numpy()
    oof = np.empty_like(y)
    for train, test in folds:
        means = pd.Series(y[train]).groupby(cells[train]).mean()
        oof[test] = pd.Series(cells[test]).map(means).fillna(y[train].mean()).to_numpy(dtype=float)
    return float(r2_score(y, oof))


def score_scopes(frame: pd.DataFrame, y: pd.Series, options: Any) -> list[dict[str, Any]]:
    """Cross-validated R^2 of every scope's CatBoost surrogate, its constant and context baselines, its ceiling.

    The surrogate and its folds are the analysis pipeline's own (``scopes_of``, ``cross_validate``,
    ``folds_of`` with the analysis seed), so the surrogate's R^2 is the one ``shaprl analyze`` reports.
    """
    from dataclasses import replace

    from shaprl_ray.analysis.pipeline import scopes_of
    from shaprl_ray.analysis.surrogate import cross_validate, design_matrix, feature_set, folds_of, seed_variance

    params = replace(options.surrogate, seed=options.seed)
    out = []
    for scope in scopes_of(frame, options.scopes)[0]:
        rows, ys = frame[scope.mask].reset_index(drop=True), y[scope.mask].to_numpy(dtype=float)
        groups = rows["config_id"].to_numpy()
        if len(np.unique(groups)) < options.folds:
            continue
        features = feature_set(rows)
        cv = cross_validate(design_matrix(rows, features), ys, groups, features, params, folds=options.folds)
        context = _context_r2(rows, ys, folds_of(groups, options.folds, params.seed))
        out.append(
            {
                "scope": scope.name,
                "rows": cv.n_rows,
                "configs": cv.n_configs,
                "cv_r2": cv.cv_r2,
                "constant_r2": cv.constant_cv_r2,
                "context_r2": context,
                "ceiling": seed_variance(ys, groups)["r2_ceiling"],
                "beats_context": bool(cv.cv_r2 > context + MIN_GAIN),
            }
        )
    return out


# A surrogate must beat the context baseline by this much of R^2 to count (the pipeline's margin over the constant).
MIN_GAIN = 0.05
TARGETS = ("gap", "j_target", "transfer_ratio")
#: Sub-budgets of the pilot: which rows each keeps.
BUDGETS: dict[str, Any] = {
    "the pilot": lambda f: np.ones(len(f), bool),
    "one seed": lambda f: (f["trial_id"].str.endswith("-s0")).to_numpy(),
    "half the configurations": lambda f: (f["config_id"].str[-3:].astype(int) % 2 == 0).to_numpy(),
}


def report(out: Path) -> dict[str, Any]:
    """The pilot's cost and the quality of its surrogates, as ``analysis/laptop_pilot.{json,md}``."""
    from shaprl_ray.analysis.options import AnalysisOptions
    from shaprl_ray.analysis.pipeline import load, run_analysis
    from shaprl_ray.store.results import ResultStore, read_results
    from shaprl_ray.study.study import load_study

    study = load_study(STUDY)
    rows = read_results(out)
    planned = len(ResultStore(out).read_plan())
    cpu = json.loads((out / "cpu.json").read_text())["runs"]
    trained = len(rows)
    cpu_s, wall_s = sum(r["cpu_s"] for r in cpu), sum(r["wall_s"] for r in cpu)
    concurrency = json.loads((ROOT / "benchmarks" / "results" / "concurrency.json").read_text())["figures"]
    speedup = float(concurrency["throughput_ratio_trials"])  # 2 trials at once on 2 cores, against 1
    per_trial = rows.groupby("algorithm")["wall_s"].median().to_dict()
    result: dict[str, Any] = {
        "study": STUDY,
        "command": "python analysis/laptop_pilot.py report --out OUT",
        "planned_trials": planned,
        "trained_trials": trained,
        "failed_trials": int((rows["status"] != "ok").sum()),
        "train_steps": study.train_steps,
        "eval_episodes": study.eval_episodes,
        "cpu_s": cpu_s,
        "wall_s": wall_s,
        "cpu_s_per_trial": cpu_s / trained,
        "load_average_at_end": [r["load_average_at_end"][0] for r in cpu],
        "median_trial_wall_s_loaded": per_trial,
        "two_core_speedup": speedup,
        "projected_idle_2_core_hours": planned * cpu_s / trained / speedup / 3600,
        "j_source": rows.groupby(["algorithm", "task"])["j_source"].median().round(1).to_dict(),
        "targets": {},
    }
    result["j_source"] = {f"{a}/{t}": v for (a, t), v in result["j_source"].items()}
    options = AnalysisOptions()
    for target in TARGETS:
        frame, y, _ = load(out, target)
        result["targets"][target] = {
            name: score_scopes(
                frame[keep(frame)].reset_index(drop=True), y[keep(frame)].reset_index(drop=True), options
            )
            for name, keep in BUDGETS.items()
        }
    analysis = out / "analysis"
    t0 = time.perf_counter()
    summary = run_analysis(out, analysis, options)
    result["analysis_s"] = time.perf_counter() - t0
    result["analysis_scopes"] = {s.scope: round(float(s.cv_r2 or np.nan), 3) for s in summary.surrogates}
    mine = {s["scope"]: round(s["cv_r2"], 3) for s in result["targets"]["gap"]["the pilot"]}
    assert mine == result["analysis_scopes"], (mine, result["analysis_scopes"])  # the pipeline's own numbers
    RESULT.with_suffix(".json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    RESULT.with_suffix(".md").write_text(render(result))
    return result


def _r2(v: float) -> str:
    return "—" if not np.isfinite(v) else f"{v:.2f}"


def render(r: dict[str, Any]) -> str:
    """The first-study page's generated section, from ``analysis/laptop_pilot.json``."""
    done = r["trained_trials"] == r["planned_trials"]
    lines = [
        "# The laptop pilot",
        "",
        f"Generated by `{r['command']}` from a run of the `{r['study']}` preset on this project's shared 2-core "
        f"development machine: {r['trained_trials']} of its {r['planned_trials']} trials "
        + (
            "(the whole study)"
            if done
            else "(the run was stopped there; the trials run in plan order, so the last algorithm and task are short)"
        )
        + f", {r['failed_trials']} failed.",
        "",
        "| cost | measured |",
        "|---|---:|",
        f"| CPU time, all processes of the sweep (Ray included) | {r['cpu_s'] / 3600:.2f} core-hours |",
        f"| CPU time per trial ({r['train_steps']:,} steps, {r['eval_episodes']} evaluation episodes per engine) | "
        f"{r['cpu_s_per_trial']:.0f} s |",
        f"| wall time on the shared machine (load average about {np.mean(r['load_average_at_end']):.0f}) | "
        f"{r['wall_s'] / 3600:.1f} h |",
        f"| **projected wall time of all {r['planned_trials']} trials on an idle 2-core laptop** "
        f"(2 trials at once run {r['two_core_speedup']:.2f}x one) | **{r['projected_idle_2_core_hours']:.1f} h** |",
        f"| the analysis (`shaprl analyze`, report included) | {r['analysis_s'] / 60:.1f} min |",
        "",
        "Median source return of the trained policies: "
        + ", ".join(f"{k} {v:g}" for k, v in r["j_source"].items())
        + ".",
        "",
        "Cross-validated R^2 of each surrogate beside two baselines on the same folds: the constant, and the "
        "context baseline (the training mean of the row's task x direction: what one knows without a "
        "configuration). A surrogate is worth reading where it beats the context baseline by "
        f"{MIN_GAIN} or more; the seed ceiling is the most any model of the configuration can reach.",
    ]
    for target, budgets in r["targets"].items():
        lines += ["", f"## Target: {target}", ""]
        lines += [
            "| rows kept | scope | rows | configurations | CatBoost R^2 | context R^2 | constant R^2 | "
            "seed ceiling | beats context |",
            "|---|---|---:|---:|---:|---:|---:|---:|---|",
        ]
        for budget, scopes in budgets.items():
            for s in scopes:
                lines.append(
                    f"| {budget} | {s['scope']} | {s['rows']} | {s['configs']} | {_r2(s['cv_r2'])} | "
                    f"{_r2(s['context_r2'])} | {_r2(s['constant_r2'])} | {_r2(s['ceiling'])} | "
                    f"{'yes' if s['beats_context'] else 'no'} |"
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
    p = sub.add_parser("report", help="turn the pilot into analysis/laptop_pilot.json and .md")
    p.add_argument("--out", type=Path, required=True, help="the pilot's study folder")
    p = sub.add_parser("render", help="rewrite analysis/laptop_pilot.md from its .json")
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
