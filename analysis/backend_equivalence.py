"""Do SB3's and SBX's learners train the same policies? Measured, per algorithm, task and configuration.

    nohup nice -n 5 python analysis/backend_equivalence.py run --out runs/equivalence --workers 2 &
    python analysis/backend_equivalence.py collect --out runs/equivalence   # -> analysis/results/*.parquet
    python analysis/backend_equivalence.py report     # -> analysis/results/*.{json,md}

``run`` trains every trial of the design below with :func:`shaprl_ray.training.trial.run_trial`
(the sweep's own trial) and writes each row as it finishes into ``OUT/<backend>/results/`` (one
folder per backend, as a study folder holds one); a rerun trains only the trials without a row, so
a stop loses at most the trials in flight. The trials run seed by seed (every cell's seed 0 first,
both backends side by side), so a run cut short still covers every cell, with fewer seeds.
``collect`` gathers the rows into ``analysis/results/backend_equivalence.parquet`` (rows, no models), the
file ``report`` reads. The rows committed there count as done: ``run`` on a new machine (an empty
``OUT``) trains only the trials the repository has no row of, and ``collect`` keeps those rows
beside the new ones, so a lost run folder loses no finished trial.

The design: every algorithm, on Hopper and InvertedPendulum, direction mj2pb (trained in MuJoCo,
evaluated in MuJoCo and in the PyBullet twin), at three configurations (SB3's defaults and two
corners of Table 1, :data:`CONFIGS`), 5 seeds, in both backends: 240 trials. The budget keeps it
near 3 core-hours on this machine: 20,000 steps for PPO and A2C (10 to 156 rollouts), 5,000 for
DDPG and SAC (4,900 gradient steps each; they cost ~12x PPO's per step), 5 evaluation episodes per
engine.

``report`` compares, per cell (algorithm x task x configuration) and for J_source, J_target and
the gap: each backend's mean over seeds, and the difference SBX - SB3 with its 95% Welch interval
(seeds are not paired: the same seed draws other random numbers in torch and JAX). Per algorithm
it pools the six cells as standardised differences (each cell's difference over its pooled seed
standard deviation, a fixed-effect mean with Hedges' variances) and runs TOST at a margin of
**0.5 seed standard deviations**: less than the standard error of the 3-seed mean the paper study
puts on each configuration (1/sqrt(3) = 0.58 of one), so a backend inside it moves a result less
than reseeding already does. Cochran's Q tests the cells against one common difference, so a mean
near 0 from cells that differ both ways is not called equivalent; each verdict carries TOST's power
at its standard error (:func:`seeds_for_power` says how many seeds 80% would need), and a last row
pools all four algorithms' cells. With 5 seeds per cell a single cell can only show equivalence at
~1.2 standard deviations, so the per-cell rows give the interval and no verdict.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "analysis" / "results" / "backend_equivalence"
STUDY = "backend-equivalence"
TASKS = ("Hopper", "InvertedPendulum")
SEEDS = 5
BACKENDS = ("sb3", "sbx")
TRAIN_STEPS = {"PPO": 20_000, "A2C": 20_000, "DDPG": 5_000, "SAC": 5_000}
EVAL_EPISODES = 5
MARGIN_SD = 0.5
METRICS = ("j_source", "j_target", "gap")
#: SB3's defaults (``vocab.SB3_DEFAULTS``; SAC's ``ent_coef`` is "auto", written as null so the trial
#: passes none) and two corners of Table 1, every hyperparameter moved from the default.
CONFIGS: dict[str, dict[str, dict[str, Any]]] = {
    "PPO": {
        "default": {"learning_rate": 3e-4, "gamma": 0.99, "clip_range": 0.2, "n_steps": 2048},
        "fast": {"learning_rate": 1e-3, "gamma": 0.95, "clip_range": 0.1, "n_steps": 512},
        "slow": {"learning_rate": 1e-4, "gamma": 0.999, "clip_range": 0.3, "n_steps": 1024},
    },
    "A2C": {
        "default": {"learning_rate": 7e-4, "gamma": 0.99, "gae_lambda": 1.0, "vf_coef": 0.5},
        "fast": {"learning_rate": 1e-3, "gamma": 0.95, "gae_lambda": 0.9, "vf_coef": 0.25},
        "slow": {"learning_rate": 1e-4, "gamma": 0.999, "gae_lambda": 0.99, "vf_coef": 1.0},
    },
    "DDPG": {
        "default": {"learning_rate": 1e-3, "gamma": 0.99, "tau": 0.005, "buffer_size": 1_000_000},
        "fast": {"learning_rate": 3e-3, "gamma": 0.95, "tau": 0.01, "buffer_size": 100_000},
        "slow": {"learning_rate": 3e-4, "gamma": 0.999, "tau": 0.001, "buffer_size": 10_000},
    },
    "SAC": {
        "default": {"learning_rate": 3e-4, "gamma": 0.99, "tau": 0.005, "ent_coef": None},
        "fast": {"learning_rate": 1e-3, "gamma": 0.95, "tau": 0.01, "ent_coef": 0.05},
        "slow": {"learning_rate": 1e-4, "gamma": 0.999, "tau": 0.001, "ent_coef": 0.2},
    },
}


def design() -> list[tuple[str, dict[str, Any]]]:
    """(backend, plan row) of every trial, seed by seed, the two backends of a cell side by side."""
    from shaprl_ray.study.plan import plan_row
    from shaprl_ray.vocab import HYPERPARAMETERS

    trials = []
    for seed in range(SEEDS):
        for algorithm, configs in CONFIGS.items():
            for task in TASKS:
                for name, config in configs.items():
                    for backend in BACKENDS:
                        # plan_row checks a config against Table 1; SB3's defaults lie outside it in
                        # two places (A2C's gae_lambda 1.0, SAC's "auto"), so they are set after.
                        row = dict(
                            plan_row(
                                f"{STUDY}-{backend}",
                                algorithm,
                                task,
                                "mj2pb",
                                configs["fast"],
                                seed,
                                TRAIN_STEPS[algorithm],
                                EVAL_EPISODES,
                                config_id=f"{algorithm}-{task}-{name}",
                            )
                        )
                        row.update({k: config.get(k, row[k]) for k in HYPERPARAMETERS if k in config})
                        trials.append((backend, row))
    return trials


def run(out: Path, workers: int, worker: int | None) -> int:
    """Train the trials without a row; with ``workers`` > 1, as that many processes (this one waits)."""
    if worker is None and workers > 1:
        import subprocess

        command = [sys.executable, __file__, "run", "--out", str(out), "--workers", str(workers), "--worker"]
        procs = [subprocess.Popen([*command, str(k)]) for k in range(workers)]
        return max(p.wait() for p in procs)
    from shaprl_ray.store.results import ResultStore
    from shaprl_ray.training.trial import run_trial

    # A cell's two backends go to the same worker, so both advance seed by seed at the same pace.
    mine = [t for i, t in enumerate(design()) if workers == 1 or (i // len(BACKENDS)) % workers == worker]
    stores = {b: ResultStore(out / b) for b in BACKENDS}
    committed = _committed_keys()
    for backend, row in mine:
        store = stores[backend]
        if (backend, row["trial_id"]) in committed or store.row_status(row["trial_id"]) in ("ok", "failed"):
            continue
        (result,) = run_trial(row, threads=1, backend=backend)  # no checkpoints: the final row only
        store.write_row(result)
        returns = " ".join(f"{m} {result[m]:.1f}" for m in ("j_source", "j_target") if result.get(m) is not None)
        print(
            f"{backend} {row['trial_id']}: {result['status']} {returns} "
            f"({result['wall_s']:.0f} s wall, {result['cpu_s']:.0f} s CPU)",
            flush=True,
        )
    return 0


def _committed() -> pd.DataFrame | None:
    """The repository's rows (``collect``'s file), or None before the first collect."""
    path = RESULT.with_suffix(".parquet")
    return pd.read_parquet(path) if path.is_file() else None


def _committed_keys() -> set[tuple[str, str]]:
    """(backend, trial id) of every finished row the repository holds (a trial id names a cell and
    seed, the same in both backends)."""
    frame = _committed()
    if frame is None:
        return set()
    done = frame[frame["status"].isin(["ok", "failed"])]
    return set(zip(done["backend"], done["trial_id"], strict=True))


def collect(out: Path) -> Path:
    """The rows of ``out``'s two backend folders and the committed rows they do not replace, as one
    parquet file beside this script (written beside it, then renamed: a reader never sees half)."""
    from shaprl_ray.store.results import read_results

    frames = [read_results(out / b) for b in BACKENDS if (out / b / "results").is_dir()]
    new = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=["backend", "trial_id"])
    from_run = len(new)
    old = _committed()
    if old is not None:
        fresh = set(zip(new["backend"], new["trial_id"], strict=True))
        keep = [key not in fresh for key in zip(old["backend"], old["trial_id"], strict=True)]
        new = pd.concat([old[keep], new], ignore_index=True)
    if new.empty:
        raise SystemExit(f"backend_equivalence collect: no rows in {out} or the repository")
    frame = new.sort_values(["trial_id", "backend"], ignore_index=True)
    path = RESULT.with_suffix(".parquet")
    partial = path.with_suffix(".parquet.partial")
    frame.to_parquet(partial, index=False)
    partial.replace(path)
    print(f"{len(frame)} rows ({from_run} from {out}, the rest committed before) -> {path.relative_to(ROOT)}")
    return path


def _cell(a: np.ndarray, b: np.ndarray) -> dict[str, Any]:
    """Means, the difference b - a with its 95% Welch interval, and the standardised difference."""
    n1, n2 = len(a), len(b)
    m1, m2 = float(np.mean(a)), float(np.mean(b))
    if min(n1, n2) < 2:  # one seed a side: the means, and no interval
        return {"n_sb3": n1, "n_sbx": n2, "sb3": m1, "sbx": m2, "diff": m2 - m1, "ci95": None, "std_diff": None}
    v1, v2 = (float(np.var(x, ddof=1)) for x in (a, b))
    se = math.sqrt(v1 / n1 + v2 / n2)
    if se > 0:
        df = (v1 / n1 + v2 / n2) ** 2 / ((v1 / n1) ** 2 / (n1 - 1) + (v2 / n2) ** 2 / (n2 - 1))
        half = float(stats.t.ppf(0.975, df)) * se
    else:
        half = 0.0
    # Pooled seed standard deviation, floored at one return unit (a cell whose seeds all agree).
    sd = max(math.sqrt(((n1 - 1) * v1 + (n2 - 1) * v2) / (n1 + n2 - 2)), 1.0)
    g = (m2 - m1) / sd
    return {
        "n_sb3": n1,
        "n_sbx": n2,
        "sb3": m1,
        "sbx": m2,
        "sb3_sd": math.sqrt(v1),
        "sbx_sd": math.sqrt(v2),
        "diff": m2 - m1,
        "ci95": [m2 - m1 - half, m2 - m1 + half],
        "std_diff": g,
        "std_diff_var": 1 / n1 + 1 / n2 + g**2 / (2 * (n1 + n2)),
    }


def _tost(cells: list[dict[str, Any]]) -> dict[str, Any] | None:
    """Fixed-effect mean of the cells' standardised differences, its 95% interval, TOST at the margin,
    Cochran's Q of the cells' disagreement, and the design's power: the chance TOST finds two identical
    learners equivalent at this standard error. Over the cells with two seeds a side at least; None
    without such a cell."""
    cells = [c for c in cells if c["std_diff"] is not None]
    if not cells:
        return None
    g = np.array([c["std_diff"] for c in cells])
    var = np.array([c["std_diff_var"] for c in cells])
    mean = float(g.mean())
    se = math.sqrt(var.sum()) / len(cells)
    p = max(stats.norm.sf((mean + MARGIN_SD) / se), stats.norm.cdf((mean - MARGIN_SD) / se))
    low, high = mean - 1.96 * se, mean + 1.96 * se
    # A mean near 0 from cells that differ both ways is no equivalence: Q tests the cells against one
    # common difference (chi-squared with cells - 1 degrees of freedom).
    weights = 1 / var
    q = float(np.sum(weights * (g - np.sum(weights * g) / weights.sum()) ** 2))
    q_p = float(stats.chi2.sf(q, len(cells) - 1)) if len(cells) > 1 else 1.0
    reach = MARGIN_SD / se - stats.norm.ppf(0.95)
    power = float(max(2 * stats.norm.cdf(reach) - 1, 0.0))
    equivalent = bool(p < 0.05 and q_p >= 0.05)
    verdict = "equivalent" if equivalent else ("different" if low > 0 or high < 0 else "inconclusive")
    if p < 0.05 and q_p < 0.05:
        verdict = "cells disagree"
    return {
        "cells": len(cells),
        "std_diff": mean,
        "ci95": [low, high],
        "tost_p": float(p),
        "q": q,
        "q_p": q_p,
        "power": power,
        "equivalent": equivalent,
        "verdict": verdict,
    }


def report() -> dict[str, Any]:
    """The comparison of the committed rows: ``analysis/results/backend_equivalence.{json,md}``."""
    frame = pd.read_parquet(RESULT.with_suffix(".parquet"))
    ok = frame[frame["status"] == "ok"]
    cells: dict[str, dict[str, Any]] = {}
    for algorithm, configs in CONFIGS.items():
        for task in TASKS:
            for name in configs:
                rows = ok[ok["config_id"] == f"{algorithm}-{task}-{name}"]
                a, b = (rows[rows["backend"] == backend] for backend in BACKENDS)
                if a.empty or b.empty:
                    continue
                cells[f"{algorithm}/{task}/{name}"] = {m: _cell(a[m].to_numpy(), b[m].to_numpy()) for m in METRICS}
    verdicts = {
        algorithm: {m: _tost([c[m] for key, c in cells.items() if key.startswith(f"{algorithm}/")]) for m in METRICS}
        for algorithm in CONFIGS
        if any(key.startswith(f"{algorithm}/") for key in cells)
    }
    # All algorithms' cells as one: four times the cells, so the power a single algorithm lacks, with
    # Q to say whether one algorithm's cells stand apart from the rest.
    pooled = {m: _tost([c[m] for c in cells.values()]) for m in METRICS}
    counts = frame.groupby("backend")["status"].value_counts().unstack(fill_value=0).to_dict("index")
    data = {
        "design": {
            "tasks": list(TASKS),
            "direction": "mj2pb",
            "seeds": SEEDS,
            "train_steps": TRAIN_STEPS,
            "eval_episodes": EVAL_EPISODES,
            "configs": CONFIGS,
            "margin_sd": MARGIN_SD,
            "planned_trials": len(design()),
        },
        "rows": {b: {k: int(v) for k, v in c.items()} for b, c in counts.items()},
        "versions": {
            c: sorted(frame[c].dropna().unique().tolist()) for c in ("backend_version", "jax_version", "torch_version")
        },
        "cells": cells,
        "verdicts": verdicts,
        "pooled": pooled,
    }
    RESULT.with_suffix(".json").write_text(json.dumps(data, indent=1) + "\n")
    RESULT.with_suffix(".md").write_text(markdown(data))
    return data


def _f(x: float) -> str:
    return f"{x:,.0f}" if abs(x) >= 100 else f"{x:,.1f}"


def _verdict(t: dict[str, Any] | None) -> str:
    """One table cell: the pooled difference, its interval, TOST's and Q's p, and the word."""
    if t is None:
        return "- (no cell with 2 seeds a side yet)"
    word = {"equivalent": "**equivalent**", "different": "**different**"}.get(t["verdict"], t["verdict"])
    interval = f"[{t['ci95'][0]:+.2f}, {t['ci95'][1]:+.2f}]"
    return f"{t['std_diff']:+.2f} {interval}, TOST p {t['tost_p']:.3f}, Q p {t['q_p']:.2f}: {word}"


def seeds_for_power(cells: int, power: float = 0.8) -> int:
    """Seeds per backend and cell at which TOST over ``cells`` cells finds two identical learners
    equivalent with probability ``power``: the pooled mean's standard error sqrt(2 / (seeds x cells))
    (each cell's standardised difference has variance ~2 / seeds) must be at most the margin over
    z_0.95 + z_((1 + power) / 2)."""
    z = stats.norm.ppf(0.95) + stats.norm.ppf((1 + power) / 2)
    return math.ceil(2 * (z / MARGIN_SD) ** 2 / cells)


def _verdicts_of(algorithm: str, verdicts: dict[str, str]) -> str:
    """``PPO inconclusive in all three`` or ``PPO: j_source different, gap inconclusive``."""
    if len(verdicts) == len(METRICS) and len(set(verdicts.values())) == 1:
        return f"{algorithm} {next(iter(verdicts.values()))} in all three"
    return f"{algorithm}: {', '.join(f'{m} {w}' for m, w in verdicts.items())}"


def _conclusion(data: dict[str, Any]) -> list[str]:
    """What the verdicts mean for a study that chooses ``backend = "sbx"``, with the design's power."""
    verdicts = {a: {m: t for m, t in v.items() if t is not None} for a, v in data["verdicts"].items()}
    powers = ", ".join(f"{a} {v['j_source']['power']:.0%}" for a, v in verdicts.items() if "j_source" in v)
    lines = (
        []
        if not powers
        else [
            "Equivalent: TOST p < 0.05 and the cells agree (Cochran's Q p >= 0.05); different: the interval excludes "
            "0; inconclusive: neither, which is not evidence of a difference. TOST's power at this design, the "
            f"chance it calls two identical learners equivalent (J_source): {powers}, all four pooled "
            f"{data['pooled']['j_source']['power']:.0%}; 80% power for one algorithm at this margin needs "
            f"{seeds_for_power(len(CONFIGS['PPO']) * len(TASKS))} seeds per backend and cell.",
            "",
        ]
    )
    same = [a for a, v in verdicts.items() if len(v) == len(METRICS) and all(t["equivalent"] for t in v.values())]
    other = {a: {m: t["verdict"] for m, t in v.items() if not t["equivalent"]} for a, v in verdicts.items()}
    other = {a: v for a, v in other.items() if v}
    provisional = sum(sum(c.values()) for c in data["rows"].values()) < data["design"]["planned_trials"]
    text = ["**What it means for a study" + (" (provisional: the design is not complete).**" if provisional else ".**")]
    if same:
        text.append(
            f"SBX's {', '.join(same)} train policies equivalent to SB3's at this margin, in both engines "
            "and in the gap."
        )
    pooled = {m: t for m, t in data["pooled"].items() if t is not None}
    if pooled and all(t["equivalent"] for t in pooled.values()):
        q = ", ".join(f"{t['q_p']:.2f}" for t in pooled.values())
        a, m, t = max(
            ((a, m, t) for a, v in verdicts.items() for m, t in v.items()), key=lambda x: abs(x[2]["std_diff"])
        )
        text.append(
            f"Over all {pooled['j_source']['cells']} cells, SBX's results are equivalent to SB3's at this margin "
            f"in J_source, J_target and the gap, and Cochran's Q finds no cells standing apart (p {q}). Per "
            f"algorithm the design cannot tell: the largest shift is {a}'s {m}, {t['std_diff']:+.2f} "
            f"[{t['ci95'][0]:+.2f}, {t['ci95'][1]:+.2f}] seed standard deviations."
        )
    elif pooled:
        named = ", ".join(f"{m} {t['verdict']}" for m, t in pooled.items() if not t["equivalent"])
        text.append(f"All four pooled: not shown equivalent ({named}).")
    if other:
        named = "; ".join(_verdicts_of(a, v) for a, v in other.items())
        text.append(
            f'Not shown equivalent ({named}). For these, `backend = "sbx"` stays opt-in and is not a '
            "stand-in for SB3: its rows answer their own study, and the analysis pools them with SB3's "
            "only under `--pool backend`."
        )
    if not same and not other:
        text.append("No algorithm has a cell with two seeds a side yet.")
    return [*lines, " ".join(text), ""]


def markdown(data: dict[str, Any]) -> str:
    d = data["design"]
    done = sum(sum(c.values()) for c in data["rows"].values())
    steps = ", ".join(f"{a} {s:,}" for a, s in d["train_steps"].items())
    rows = ", ".join(f"{b}: {sum(c.values())}" for b, c in data["rows"].items())
    lines = [
        "# SB3 and SBX: the same policies?",
        "",
        f"{done} of {d['planned_trials']} planned trials have a row ({rows}); tasks {', '.join(d['tasks'])}, "
        f"{d['direction']}, up to {d['seeds']} seeds per backend and cell, "
        f"training steps {steps}, {d['eval_episodes']} evaluation episodes per engine "
        f"(`python analysis/backend_equivalence.py report`).",
        "",
        "Per algorithm, the six cells (2 tasks x 3 configurations) pooled as standardised differences SBX - SB3 "
        "(in seed standard deviations), with the 95% interval and TOST at a margin of "
        f"+-{d['margin_sd']} seed standard deviations: less than the standard error the paper's 3 seeds leave on "
        "each configuration's mean (1/sqrt(3) = 0.58 of one), so a backend inside it moves a result less than "
        "reseeding already does.",
        "",
        "| algorithm | cells | J_source | J_target | gap |",
        "|---|---:|---|---|---|",
    ]
    for algorithm, v in data["verdicts"].items():
        n = v["j_source"]["cells"] if v["j_source"] else 0
        lines.append(f"| {algorithm} | {n} | " + " | ".join(_verdict(v[m]) for m in METRICS) + " |")
    pooled = data["pooled"]
    if pooled["j_source"] is not None:
        row = " | ".join(_verdict(pooled[m]) for m in METRICS)
        lines.append(f"| all four, pooled | {pooled['j_source']['cells']} | {row} |")
    lines += ["", *_conclusion(data)]
    lines += [
        "",
        "Per cell, each backend's mean over its seeds and the difference SBX - SB3 with its 95% Welch interval "
        "(no verdict: five seeds a side can show equivalence only at ~1.2 seed standard deviations):",
        "",
        "| algorithm | task | config | seeds sb3/sbx | J_source sb3 / sbx | diff [95% CI] | J_target sb3 / sbx "
        "| diff [95% CI] | gap sb3 / sbx | diff [95% CI] |",
        "|---|---|---|---|---:|---|---:|---|---:|---|",
    ]
    for key, cell in data["cells"].items():
        algorithm, task, name = key.split("/")
        parts = [algorithm, task, name, f"{cell['j_source']['n_sb3']}/{cell['j_source']['n_sbx']}"]
        for m in METRICS:
            c = cell[m]
            interval = f"[{c['ci95'][0]:+,.0f}, {c['ci95'][1]:+,.0f}]" if c["ci95"] else "(one seed)"
            parts += [f"{_f(c['sb3'])} / {_f(c['sbx'])}", f"{c['diff']:+,.0f} {interval}"]
        lines.append("| " + " | ".join(parts) + " |")
    versions = "; ".join(f"{k.removesuffix('_version')} {', '.join(v)}" for k, v in data["versions"].items() if v)
    lines += ["", f"Versions: {versions}.", ""]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    p = sub.add_parser("collect")
    p.add_argument("--out", type=Path, required=True)
    sub.add_parser("report")
    args = parser.parse_args()
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    if args.command == "run":
        return run(args.out, args.workers, args.worker)
    if args.command == "collect":
        collect(args.out)
        return 0
    print(markdown(report()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
