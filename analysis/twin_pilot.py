"""The twin's first finding: the `twin-pilot` study's rows, analysed, and what they can and cannot say.

    python analysis/twin_pilot.py size                             # how it was sized -> results/twin_pilot_sizing.md
    nohup nice -n 5 shaprl sweep --study twin-pilot --out runs/twin-pilot --progress log &   # resumable
    python analysis/twin_pilot.py collect --run runs/twin-pilot    # rows (no models) -> analysis/data/twin-pilot/
    python analysis/twin_pilot.py report                           # -> analysis/results/twin_pilot.{json,md}
    python analysis/twin_pilot.py render                           # the .md again, from the .json

The study (``shaprl_ray/study/presets/twin-pilot.toml``): PPO on Hopper, trained in MuJoCo and
tested in the twin and the other way round, 60 Table-1 configurations x 2 seeds, 100k steps,
checkpoints at 25/50/75/100%. ``shaprl plan`` priced it under 12 core-hours.

``size`` shows how the preset was sized: ``shaprl size`` on the paper's published PPO and A2C rows of
Hopper (the nearest data there is), its curves of top-1 agreement and of P(informative) for PPO at
each size, and each size's cost by ``shaprl plan``.

``collect`` copies the run's ``study.toml``, ``plan.parquet`` and row files into
``analysis/data/twin-pilot/`` (the repository's copy: no models, no Tune state). ``report``
analyses that copy with ``shaprl analyze``'s default options (target: the gap) and records:

- the rows: trials finished of planned, the measured core-hours (the final rows' ``cpu_s``) against
  ``shaprl plan``'s estimate for the same study;
- per scope: whether it is informative (CV R^2, its interval, the permutation test), and each
  hyperparameter's mean |SHAP| with its interval against its null (Holm across the scope);
- the learning curves (median and quartiles over configurations per budget) and whether the
  quarter-budget ranking agrees with the final one;
- where no scope is informative: ``shaprl size`` on these rows, the size it predicts would be, and
  that size's cost by ``shaprl plan``.

On a new machine the run resumes from the repository's copy: ``cp -r analysis/data/twin-pilot
runs/twin-pilot`` first, and the sweep trains only the planned trials without a row (it checks
that the stored study and plan are the preset's).

The README's findings region is generated from ``twin_pilot.md`` (``python docs/generate.py``).
A study cut short is reported as such: its figures are of the trials it has.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import pandas as pd

from shaprl_ray.common import markdown_table

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "analysis" / "data" / "twin-pilot"
RESULT = ROOT / "analysis" / "results" / "twin_pilot"
SIZING = ROOT / "analysis" / "results" / "twin_pilot_sizing"
PRESET = "twin-pilot"


def collect(run: Path) -> int:
    """Copy the run's study, plan and row files into :data:`DATA` (a new folder, then a rename, so a
    reader never sees half a copy). The study saves no models, so its rows name none."""
    from shaprl_ray.store.results import PLAN_FILE, RESULTS_DIR, STUDY_FILE, read_results

    rows = sorted((run / RESULTS_DIR).glob("*.parquet"))
    if not rows or not (run / STUDY_FILE).is_file():
        raise SystemExit(f"twin_pilot: {run} holds no study with rows")
    DATA.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".twin-pilot-", dir=DATA.parent))
    (staging / RESULTS_DIR).mkdir()
    for name in (STUDY_FILE, PLAN_FILE):
        shutil.copy2(run / name, staging / name)
    for path in rows:
        shutil.copy2(path, staging / RESULTS_DIR / path.name)
    frame = read_results(staging, budget="all")
    if frame["model_path"].notna().any():
        shutil.rmtree(staging)
        raise SystemExit("twin_pilot: the rows name saved models; the repository keeps rows of studies without them")
    if DATA.exists():
        shutil.rmtree(DATA)
    staging.rename(DATA)
    print(f"{frame.trial_id.nunique()} trials, {len(frame)} rows -> {DATA.relative_to(ROOT)}")
    return 0


def size(published: Path | None) -> int:
    """``shaprl size`` on the published Hopper rows of PPO and A2C; writes :data:`SIZING` ``.json``/``.md``."""
    from dataclasses import replace

    from shaprl_ray.analysis.options import AnalysisOptions
    from shaprl_ray.analysis.sizing import size_dataset
    from shaprl_ray.analysis.sizing_answer import record_dict
    from shaprl_ray.analysis.sizing_options import SizingOptions, Targets
    from shaprl_ray.store.importers import import_shap_rlrobo, published_data
    from shaprl_ray.store.results import ResultStore, read_results
    from shaprl_ray.study.cost import estimate
    from shaprl_ray.study.study import parse_study

    folder = published or published_data(ROOT)
    if not folder.is_dir():
        raise SystemExit(f"twin_pilot size: no published data at {folder} (--data DIR, or $SHAPRL_SHARED)")
    with tempfile.TemporaryDirectory() as tmp:
        import_shap_rlrobo(folder, Path(tmp) / "all")
        rows = read_results(Path(tmp) / "all")
        rows = rows[(rows["task"] == "Hopper") & rows["algorithm"].isin(["PPO", "A2C"])]
        ResultStore(Path(tmp) / "hopper").write_rows(rows.to_dict("records"), name="hopper")
        options = SizingOptions(
            analysis=replace(AnalysisOptions(), scopes=("algorithm",)),
            targets=replace(Targets(), scopes=("PPO",)),
            informative_replicates=3,
        )
        record = record_dict(size_dataset(Path(tmp) / "hopper", options))
    for scope in record["scopes"]:
        for points in scope["curves"].values():
            for p in points:
                study = parse_study({"preset": PRESET, "configs": p["configs"], "seeds": p["seeds"]})
                p["cost_cpu_h"] = estimate(study).cpu_h
    SIZING.parent.mkdir(parents=True, exist_ok=True)
    SIZING.with_suffix(".json").write_text(json.dumps(record, indent=1, default=float) + "\n")
    SIZING.with_suffix(".md").write_text(sizing_markdown(record))
    print(SIZING.with_suffix(".md").read_text())
    return 0


def sizing_markdown(record: dict[str, Any]) -> str:
    """Per scope and size: top-1 agreement and P(informative) with their intervals, and the cost."""
    lines = [
        "# Sizing the twin pilot",
        "",
        "`shaprl size` on the paper's published rows of PPO and A2C on Hopper (both directions, "
        f"{record['data']['configs']} configurations x {record['data']['seeds']} seeds per cell): at each size per "
        "cell, the probability that the top hyperparameter is the full data's, and that the scope is informative "
        "(95% intervals; extrapolated sizes marked), and what a `twin-pilot` study of that size costs by "
        "`shaprl plan`.",
        "",
        "| scope | configurations x seeds | top-1 [95%] | P(informative) [95%] | core-hours |",
        "|---|---|---:|---:|---:|",
    ]
    for scope in record["scopes"]:
        informative = {(p["configs"], p["seeds"]): p for p in scope["curves"].get("informative", [])}
        for p in scope["curves"]["top1"]:
            q = informative.get((p["configs"], p["seeds"]))
            mark = " (extrapolated)" if p["extrapolated"] else ""
            lines.append(
                f"| {scope['scope']} | {p['configs']} x {p['seeds']}{mark} | {_interval(p)} | "
                f"{_interval(q) if q else '-'} | {p['cost_cpu_h']:.1f} |"
            )
    return "\n".join(lines) + "\n"


def _interval(p: dict[str, Any]) -> str:
    if p.get("estimate") is None:
        return "-"
    return f"{p['estimate']:.2f} [{p['low']:.2f}, {p['high']:.2f}]"


def _checkpoint_overhead(every: Any) -> dict[str, float]:
    """The checkpoints' extra CPU, each trial's by ``benchmarks/bench_checkpoints.py``'s
    :func:`overhead_of` (the earlier budgets' evaluations over the rest of its CPU): overall, and its
    quartiles over trials."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_checkpoints import overhead_of

    trials = [overhead_of(rows) for _, rows in every.groupby("trial_id")]
    per_trial = pd.Series([t["overhead"] for t in trials])
    return {
        "share": sum(t["extra_cpu_s"] for t in trials) / sum(t["base_cpu_s"] for t in trials),
        "median": float(per_trial.median()),
        "q25": float(per_trial.quantile(0.25)),
        "q75": float(per_trial.quantile(0.75)),
        "max": float(per_trial.max()),
    }


def _measured(frame: Any) -> dict[str, Any]:
    from shaprl_ray.study.cost import estimate, measured
    from shaprl_ray.study.study import load_study

    study = load_study(PRESET)
    cpu_h, trials, priced = measured(study, frame.to_dict("records"))
    finished = priced.cpu_h
    return {
        "planned": study.n_trials,
        "finished": trials,
        "ok": int((frame["status"] == "ok").sum()),
        "failed": int((frame["status"] == "failed").sum()),
        "measured_cpu_h": cpu_h,
        "estimated_cpu_h": estimate(study).cpu_h,
        "estimated_cpu_h_finished": finished,
        "ratio": cpu_h / finished if finished else None,
    }


def _scopes(summary: dict[str, Any]) -> list[dict[str, Any]]:
    out = []
    for s in summary["surrogates"]:
        ranking = summary["rankings"].get(s["scope"], [])
        out.append(
            {
                "scope": s["scope"],
                "n_configs": s["n_configs"],
                "cv_r2": s["cv_r2"],
                "cv_r2_low": s["cv_r2_low"],
                "cv_r2_high": s["cv_r2_high"],
                "p_permutation": s["p_permutation"],
                "permutations": s.get("permutations"),
                "permutation_exceed": s.get("permutation_exceed"),
                "informative": s["informative"],
                "r2_ceiling": s.get("r2_ceiling"),
                "hyperparameters": [
                    {
                        k: r.get(k)
                        for k in (
                            "feature",
                            "mean_abs_shap",
                            "ci_low",
                            "ci_high",
                            "p_null",
                            "null_exceed",
                            "significant",
                        )
                    }
                    for r in ranking
                ],
            }
        )
    return out


def _sizing(dataset: Path) -> dict[str, Any]:
    """``shaprl size`` on the rows, and the cost of the size it recommends (or why it cannot say)."""
    from shaprl_ray.analysis.sizing import size_dataset
    from shaprl_ray.analysis.sizing_answer import record_dict
    from shaprl_ray.errors import ShaprlError
    from shaprl_ray.study.cost import estimate
    from shaprl_ray.study.study import parse_study

    try:
        record = size_dataset(dataset)
    except ShaprlError as error:
        return {"error": str(error)}
    r = record.recommendation
    out: dict[str, Any] = {"record": record_dict(record)}
    if r.reached and r.configs and r.seeds:
        study = parse_study({"preset": PRESET, "configs": r.configs, "seeds": r.seeds})
        out["cost_cpu_h"] = estimate(study).cpu_h
        out["trials"] = study.n_trials
    else:  # what the largest size it tried would cost, so "none reaches" has a price
        points = [p for scope in out["record"]["scopes"] for p in scope["curves"].get("top1", [])]
        if points:
            largest = max(points, key=lambda p: (p["configs"], p["seeds"]))
            study = parse_study({"preset": PRESET, "configs": largest["configs"], "seeds": largest["seeds"]})
            size = (largest["configs"], largest["seeds"])
            chances = [
                p["estimate"]
                for sc in out["record"]["scopes"]
                for p in sc["curves"].get("informative", [])
                if (p["configs"], p["seeds"]) == size and p["estimate"] is not None
            ]
            out["largest"] = {
                "configs": size[0],
                "seeds": size[1],
                "trials": study.n_trials,
                "cost_cpu_h": estimate(study).cpu_h,
                "informative": max(chances, default=None),
            }
    return out


def _prior(frame: Any) -> dict[str, Any] | None:
    """What the sizing on the paper's data (:data:`SIZING`, ``size``) predicted for the pilot's size:
    PPO's P(informative) at the grid sizes on either side of its configurations, at its seeds."""
    path = SIZING.with_suffix(".json")
    if not path.is_file():
        return None
    configs = int(frame.groupby(["direction"])["config_id"].nunique().min())
    seeds = int(frame.groupby(["direction", "config_id"]).size().min())
    scope = next((s for s in json.loads(path.read_text())["scopes"] if s["scope"] == "PPO"), None)
    points = [p for p in (scope or {}).get("curves", {}).get("informative", []) if p["seeds"] == seeds]
    below = max((p for p in points if p["configs"] <= configs), key=lambda p: p["configs"], default=None)
    above = min((p for p in points if p["configs"] >= configs), key=lambda p: p["configs"], default=None)
    if below is None or above is None:
        return None
    return {"configs": configs, "seeds": seeds, "below": below, "above": above}


def report(out: Path) -> int:
    from shaprl_ray.analysis.options import AnalysisOptions
    from shaprl_ray.analysis.pipeline import run_analysis
    from shaprl_ray.report.page import render_report
    from shaprl_ray.store.results import read_results

    if not DATA.is_dir():
        raise SystemExit(f"twin_pilot: no rows at {DATA.relative_to(ROOT)}; run `collect` first")
    every = read_results(DATA, budget="all")
    frame = read_results(DATA, budget="final")
    summary = run_analysis(DATA, out, AnalysisOptions())
    render_report(summary, out)
    data = json.loads((out / "summary.json").read_text())
    # The return in the other engine, the second question a user asks (and the one seeds blur less).
    other = out.with_name(out.name + "-j_target")
    run_analysis(DATA, other, AnalysisOptions(target="j_target"))
    j_target = json.loads((other / "summary.json").read_text())
    result: dict[str, Any] = {
        "rows": {**_measured(frame), "checkpoint_overhead": _checkpoint_overhead(every)},
        "scopes": _scopes(data),
        "j_target_scopes": _scopes(j_target),
        "learning": data.get("learning"),
        "alpha": data["options"].get("alpha", 0.05),
        "analysis": str(out),
        "versions": data["study"]["versions"],
    }
    if not any(s["informative"] for s in result["scopes"]):
        result["sizing"] = _sizing(DATA)
        result["prior"] = _prior(frame)
    RESULT.parent.mkdir(parents=True, exist_ok=True)
    RESULT.with_suffix(".json").write_text(json.dumps(result, indent=1, default=float) + "\n")
    return render()


def _fmt(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _p(x: float | None) -> str:
    return "-" if x is None else (f"{x:.3f}" if x >= 0.001 else f"{x:.1e}")


def _in_short(result: dict[str, Any]) -> str:
    """The finding in one paragraph: which targets have an informative scope, and the seeds' share."""

    def which(scopes: list[dict[str, Any]]) -> str:
        found = [s["scope"] for s in scopes if s["informative"]]
        return ", ".join(found) if found else "none"

    ceilings = [s["r2_ceiling"] for s in result["scopes"] if s.get("r2_ceiling") is not None]
    text = f"**In short**: informative scopes for the gap: {which(result['scopes'])}"
    if result.get("j_target_scopes"):
        text += f"; for the return in the other engine: {which(result['j_target_scopes'])}"
    if ceilings:
        text += (
            f". The configuration accounts for {min(ceilings):.2f}-{max(ceilings):.2f} of the gap's variance between "
            "trials (the ceiling: the share its seeds' agreement allows), so the rest is the seeds'"
        )
    return text + "."


def _informative_row(s: dict[str, Any]) -> str:
    perm = _p(s["p_permutation"])
    if s.get("permutations"):
        perm += f" ({s['permutation_exceed']} of {s['permutations']} reached it)"
    return (
        f"| {s['scope']} | {s['n_configs']} | {_fmt(s['cv_r2'])} [{_fmt(s['cv_r2_low'])}, {_fmt(s['cv_r2_high'])}] "
        f"| {perm} | {_fmt(s['r2_ceiling'])} | {'**yes**' if s['informative'] else 'no'} |"
    )


def _overhead_sentence(o: dict[str, float] | None) -> str:
    if not o:
        return ""
    return (
        f" The three earlier checkpoints' evaluations added **{100 * o['share']:.1f}%** to the trials' CPU "
        f"(median {100 * o['median']:.1f}% a trial, quartiles {100 * o['q25']:.1f}-{100 * o['q75']:.1f}%, "
        f"at most {100 * o['max']:.1f}%)."
    )


def markdown(result: dict[str, Any]) -> str:
    rows = result["rows"]
    partial = rows["finished"] < rows["planned"]
    lines = [
        "# The twin pilot",
        "",
        f"PPO on Hopper, both directions, 60 configurations x 2 seeds at 100k steps (`shaprl sweep --study {PRESET}`): "
        f"**{rows['finished']} of {rows['planned']} trials** finished ({rows['ok']} ok, {rows['failed']} failed)"
        + (", so every figure below is provisional: the study is still running." if partial else ".")
        + f" They used **{rows['measured_cpu_h']:.2f} core-hours** (their processes' CPU time) against "
        f"`shaprl plan`'s {rows['estimated_cpu_h_finished']:.2f} for as many trials "
        f"(measured / estimated {_fmt(rows['ratio'])}; the whole study: {rows['estimated_cpu_h']:.1f} estimated)."
        + _overhead_sentence(rows.get("checkpoint_overhead")),
        "",
        _in_short(result),
        "",
        "## Which scopes are informative",
        "",
        "Target: the gap J_source - J_target. A scope is informative when its surrogate predicts held-out "
        "configurations better than their mean (the 95% interval of CV R^2 above 0) and beats refits with the "
        f"hyperparameters permuted (p <= {result['alpha']}).",
        "",
        "| scope | configurations | CV R^2 [95%] | permutation p | ceiling (ICC) | informative |",
        "|---|---:|---:|---:|---:|---|",
    ]
    lines += [_informative_row(s) for s in result["scopes"]]
    if result.get("j_target_scopes"):
        lines += [
            "",
            "With the return in the other engine (J_target, higher is better) as the target instead:",
            "",
            "| scope | configurations | CV R^2 [95%] | permutation p | ceiling (ICC) | informative |",
            "|---|---:|---:|---:|---:|---|",
        ]
        lines += [_informative_row(s) for s in result["j_target_scopes"]]
    lines += [
        "",
        "## Which hyperparameters beat their nulls",
        "",
        "Mean |SHAP| with its 95% interval against refits with that hyperparameter permuted across configurations; "
        "significant: Holm's procedure across the scope's features. A hyperparameter of a scope that is not "
        "informative is not read, whatever its p.",
        "",
        "| scope | hyperparameter | mean \\|SHAP\\| [95%] | null p | significant |",
        "|---|---|---:|---:|---|",
    ]
    for s in result["scopes"]:
        for h in s["hyperparameters"]:
            lines.append(
                f"| {s['scope']} | {h['feature']} | {_fmt(h['mean_abs_shap'], 1)} [{_fmt(h['ci_low'], 1)}, "
                f"{_fmt(h['ci_high'], 1)}] | {_p(h['p_null'])} | {'yes' if h['significant'] else 'no'} |"
            )
    learning = result.get("learning")
    if learning:
        lines += [
            "",
            "## Over training",
            "",
            "Median [quartiles] over configurations (each its seeds' mean) at each budget:",
            "",
        ]
        points = {(p["context"], p["quantity"], p["budget"]): p for p in learning["curves"]}
        rows = []
        for context in sorted({p["context"] for p in learning["curves"]}):
            for quantity in ("j_source", "j_target", "gap"):
                cells = [points.get((context, quantity, b)) for b in learning["budgets"]]
                rows.append(
                    [context, quantity]
                    + ["-" if c is None else f"{c['median']:.0f} [{c['q25']:.0f}, {c['q75']:.0f}]" for c in cells]
                )
        header = ["context", "quantity", *(f"{b:,} steps" for b in learning["budgets"])]
        lines.append(markdown_table(header, rows, align="ll" + "r" * len(learning["budgets"])))
        for a in learning.get("agreement", []):
            lines.append(
                f"\nThe {a['scope']} ranking at {a['budget']:,} steps against {a['final_budget']:,}: Kendall tau "
                f"{_fmt(a['tau'])} [{_fmt(a['tau_low'])}, {_fmt(a['tau_high'])}], exact null p {_p(a['p_null'])}; "
                f"top hyperparameter {'the same' if a['top_same'] else 'different'}: "
                + ("**agrees**." if a["agrees"] else "does not agree (or cannot be told from noise).")
            )
    sizing = result.get("sizing")
    if sizing is not None:
        lines += ["", "## No scope is informative: how large a study would be", ""]
        if "error" in sizing:
            lines.append(f"`shaprl size` cannot say from these rows: {sizing['error']}")
        else:
            r = sizing["record"]["recommendation"]
            if r["reached"]:
                lines.append(
                    f"`shaprl size` on these rows predicts **{r['configs']} configurations x {r['seeds']} seeds** per "
                    f"cell ({sizing['trials']:,} trials) reach its targets"
                    + (" (extrapolated past the data)" if r["extrapolated"] else "")
                    + f", at **{sizing['cost_cpu_h']:.0f} core-hours** by `shaprl plan`."
                )
            else:
                lines.append(f"`shaprl size` finds no size within its grid that reaches its targets: {r['why']}.")
                big = sizing.get("largest")
                if big:
                    chance = big.get("informative")
                    lines.append(
                        f"\nThe largest it tried, {big['configs']} configurations x {big['seeds']} seeds per cell "
                        f"({big['trials']:,} trials), would cost **{big['cost_cpu_h']:.0f} core-hours** "
                        "by `shaprl plan`"
                        + (
                            f", and its predicted chance of an informative scope there is {chance:.2f}"
                            if chance is not None
                            else ""
                        )
                        + ". Where the rows carry no signal, agreement with their own ranking cannot grow with size: "
                        "these rows cannot size a study that would find one."
                    )
            prior = result.get("prior")
            if prior:
                b, a = prior["below"], prior["above"]
                lines.append(
                    f"\nSized on the paper's published Hopper rows instead (`analysis/results/twin_pilot_sizing.md`), "
                    f"PPO's chance of an informative scope at {prior['configs']} configurations x {prior['seeds']} "
                    f"seeds per cell lay between {_interval(b)} ({b['configs']} configurations) and {_interval(a)} "
                    f"({a['configs']}): on the paper's simulator pair the gap carries configuration signal that "
                    "this twin's did not show at this size."
                )
    lines += ["", "Regenerate: `python analysis/twin_pilot.py report` (after `collect`)."]
    return "\n".join(lines) + "\n"


def render() -> int:
    result = json.loads(RESULT.with_suffix(".json").read_text())
    RESULT.with_suffix(".md").write_text(markdown(result))
    print(RESULT.with_suffix(".md").read_text())
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    z = sub.add_parser("size", help="how the preset was sized: shaprl size on the published Hopper rows")
    z.add_argument("--data", type=Path, default=None, help="the published data (default: ../shared/data/shap-rlrobo)")
    c = sub.add_parser("collect", help="copy the run's rows (no models) into analysis/data/twin-pilot/")
    c.add_argument("--run", type=Path, default=ROOT / "runs" / PRESET, help="the study folder of the sweep")
    r = sub.add_parser("report", help="analyse the committed rows; write results/twin_pilot.{json,md}")
    r.add_argument("--out", type=Path, default=ROOT / "runs" / "twin-pilot-analysis", help="the analysis folder")
    sub.add_parser("render", help="rewrite results/twin_pilot.md from its JSON")
    args = parser.parse_args(argv)
    if args.command == "size":
        return size(args.data)
    if args.command == "collect":
        return collect(args.run)
    if args.command == "report":
        return report(args.out)
    return render()


if __name__ == "__main__":
    sys.exit(main())
