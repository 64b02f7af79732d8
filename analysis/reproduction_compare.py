"""Compare the reproduction with the published rows, and the twin with the paper's testbed.

    python analysis/reproduction_compare.py [--runs /work/runs/reproduction] [--data DIR]
        [--slice analysis/results/reproduction_slice.json] [--out analysis/results/reproduction]

Reads the studies that ``analysis/reproduction_run.py`` trained (``<runs>/combined``), the
published per-seed rows of the same configurations (``exp3/combined_<ENV>.csv`` through the
importer; ``--data`` or ``$SHAPRL_SHARED/data/shap-rlrobo``) and writes ``<out>.json`` and
``<out>.md`` (which ``python docs/generate.py`` puts in the README). Per cell (algorithm, task,
direction) and quantity (J_source, J_target, gap):

- **Reproduction**: the paper testbed's new rows against the published ones with a two-sided
  permutation test stratified by configuration (labels exchanged only between the published and
  new seeds of one configuration; statistic: the mean over configurations of the difference of
  their means; exact over every exchange), Holm-adjusted over the cells of one quantity; a 95%
  stratified bootstrap interval of the difference; and the difference the test detects with 80%
  power at 5% (normal approximation with the configurations' pooled seed variance), so that "no
  difference found" can be read against what the test could have found.
- **Side by side**: the twin's gap beside the paper testbed's for the same configurations and
  training seeds (an mj2pb trial trains the same MuJoCo policy in both testbeds, so there the two
  differ only in the target environment), the same stratified test between them, and the share
  ``mean |gap| twin / mean |gap| paper testbed`` with a bootstrap interval: the part of the paper
  testbed's gap that the engines alone produce, the rest being its task port's.

Without the published data or the runs it says so and writes nothing.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from shaprl_ray.analysis.multiple_testing import holm_adjusted
from shaprl_ray.store.importers import published_data

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
QUANTITIES = ("j_source", "j_target", "gap")
LABELS = {"j_source": "J_source", "j_target": "J_target", "gap": "gap"}
ALPHA = 0.05
EXACT_LIMIT = 200_000  # exchanges enumerated exactly up to this many; sampled above
SAMPLES = 20_000
BOOT = 2000
# Normal quantiles of a two-sided 5% test and 80% power.
Z_ALPHA, Z_POWER = 1.959964, 0.841621


# --- statistics ----------------------------------------------------------------------------------
def stratified_difference(groups: Sequence[tuple[np.ndarray, np.ndarray]]) -> float:
    """Mean over configurations of mean(b) - mean(a)."""
    return float(np.mean([b.mean() - a.mean() for a, b in groups]))


def stratified_permutation_p(groups: Sequence[tuple[np.ndarray, np.ndarray]], seed: int = 0) -> float:
    """Two-sided p of :func:`stratified_difference` when a and b are exchangeable within each group.

    Exact over every exchange when there are at most :data:`EXACT_LIMIT`, else :data:`SAMPLES`
    random ones (the observed one counted, so p is never 0).
    """
    groups = [(np.asarray(a, float), np.asarray(b, float)) for a, b in groups]
    observed = abs(stratified_difference(groups))
    tolerance = 1e-9 * max(1.0, observed)
    n_exchanges = math.prod(math.comb(len(a) + len(b), len(b)) for a, b in groups)
    # Per group: every (mean b - mean a) an exchange can give.
    per_group: list[np.ndarray] = []
    rng = np.random.default_rng(seed)
    for a, b in groups:
        both, k = np.concatenate([a, b]), len(b)
        if n_exchanges <= EXACT_LIMIT:
            picks = [list(c) for c in itertools.combinations(range(len(both)), k)]
        else:
            picks = [list(rng.choice(len(both), k, replace=False)) for _ in range(SAMPLES)]
        total = both.sum()
        diffs = [both[p].mean() - (total - both[p].sum()) / (len(both) - k) for p in picks]
        per_group.append(np.asarray(diffs))
    if n_exchanges <= EXACT_LIMIT:
        stat = np.zeros(1)
        for d in per_group:  # every combination of the groups' exchanges, as an outer sum
            stat = (stat[:, None] + d[None, :]).ravel()
        stat /= len(groups)
        return float(np.mean(np.abs(stat) >= observed - tolerance))
    stat = np.mean(np.column_stack(per_group), axis=1)
    return float((np.sum(np.abs(stat) >= observed - tolerance) + 1) / (SAMPLES + 1))


def bootstrap_interval(groups: Sequence[tuple[np.ndarray, np.ndarray]], seed: int = 0) -> tuple[float, float]:
    """95% percentile interval of :func:`stratified_difference`, resampling seeds within each group."""
    rng = np.random.default_rng(seed)
    stats = []
    for _ in range(BOOT):
        resampled = [(rng.choice(a, len(a)), rng.choice(b, len(b))) for a, b in groups]
        stats.append(stratified_difference(resampled))
    low, high = np.percentile(stats, [2.5, 97.5])
    return float(low), float(high)


def detectable_difference(groups: Sequence[tuple[np.ndarray, np.ndarray]]) -> float | None:
    """The shift the stratified test finds with 80% power at 5% (normal approximation), from the
    groups' pooled within-group variance; None with too few seeds to estimate it."""
    squares, dof, weights = 0.0, 0, 0.0
    for a, b in groups:
        for x in (a, b):
            squares += float(((x - x.mean()) ** 2).sum())
            dof += len(x) - 1
        weights += 1 / len(a) + 1 / len(b)
    if dof < 1:
        return None
    se = math.sqrt(squares / dof * weights) / len(groups)
    return (Z_ALPHA + Z_POWER) * se


def abs_gap_share(groups: Sequence[tuple[np.ndarray, np.ndarray]], seed: int = 0) -> dict[str, float | None]:
    """``mean |b| / mean |a|`` over configurations (a: paper testbed gaps, b: twin gaps) and its 95%
    bootstrap interval, resampling configurations and the seeds within them."""

    def share(gs: Sequence[tuple[np.ndarray, np.ndarray]]) -> float:
        a = np.mean([np.abs(x).mean() for x, _ in gs])
        b = np.mean([np.abs(y).mean() for _, y in gs])
        return float(b / a) if a > 0 else math.nan

    rng = np.random.default_rng(seed)
    stats = []
    for _ in range(BOOT):
        picked = [groups[i] for i in rng.integers(0, len(groups), len(groups))]
        stats.append(share([(rng.choice(a, len(a)), rng.choice(b, len(b))) for a, b in picked]))
    finite = [s for s in stats if math.isfinite(s)]
    value = share(groups)
    low, high = np.percentile(finite, [2.5, 97.5]) if finite else (math.nan, math.nan)
    return {
        k: (None if not math.isfinite(v) else float(v)) for k, v in (("share", value), ("low", low), ("high", high))
    }


# --- data ----------------------------------------------------------------------------------------
def published_rows(data: Path, slice_: dict[str, Any]) -> pd.DataFrame:
    """The published rows of the slice's configurations, through the importer (with its config ids)."""
    from shaprl_ray.store.importers import config_id, shap_rlrobo_rows

    wanted = set()
    for c in slice_["configurations"]:
        hp = {k: c["hyperparameters"].get(k) for k in _hyperparameters()}
        wanted.add(config_id(c["task"], c["direction"], c["algorithm"], hp))
    files = {f"combined_{c['source_env']}.csv" for c in slice_["configurations"]}
    rows = [r for f in sorted(files) for r in shap_rlrobo_rows(data / "exp3" / f) if r["config_id"] in wanted]
    return pd.DataFrame(rows)


def _hyperparameters() -> tuple[str, ...]:
    from shaprl_ray.vocab import HYPERPARAMETERS

    return HYPERPARAMETERS


def cells(slice_: dict[str, Any]) -> list[tuple[str, str, str]]:
    """The slice's (algorithm, task, direction) cells, in its order."""
    return list(dict.fromkeys((c["algorithm"], c["task"], c["direction"]) for c in slice_["configurations"]))


def _groups(a: pd.DataFrame, b: pd.DataFrame, column: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per configuration present in both, (values of a, values of b)."""
    out = []
    for cid in sorted(set(a["config_id"]) & set(b["config_id"])):
        x = a.loc[a["config_id"] == cid, column].dropna().to_numpy(float)
        y = b.loc[b["config_id"] == cid, column].dropna().to_numpy(float)
        if len(x) and len(y):
            out.append((x, y))
    return out


def compare(published: pd.DataFrame, runs: pd.DataFrame, slice_: dict[str, Any], seed: int = 0) -> dict[str, Any]:
    """The reproduction and side-by-side results (the JSON this script writes)."""
    paper = runs[(runs["testbed"] == "pybullet-gym") & (runs["status"] == "ok")]
    twin = runs[(runs["testbed"] == "twin") & (runs["status"] == "ok")]
    reproduction, side = [], []
    for algorithm, task, direction in cells(slice_):
        cell = {"algorithm": algorithm, "task": task, "direction": direction}
        pub, new, tw = of_cell(published, cell), of_cell(paper, cell), of_cell(twin, cell)
        for q in QUANTITIES:
            groups = _groups(pub, new, q)
            entry: dict[str, Any] = {**cell, "quantity": q, "configurations": len(groups)}
            if groups:
                low, high = bootstrap_interval(groups, seed)
                entry.update(
                    published_mean=float(np.mean([a.mean() for a, _ in groups])),
                    reproduced_mean=float(np.mean([b.mean() for _, b in groups])),
                    published_seeds=int(sum(len(a) for a, _ in groups)),
                    reproduced_seeds=int(sum(len(b) for _, b in groups)),
                    difference=stratified_difference(groups),
                    ci_low=low,
                    ci_high=high,
                    p=stratified_permutation_p(groups, seed),
                    detectable=detectable_difference(groups),
                )
            reproduction.append(entry)
        groups = _groups(new, tw, "gap")
        entry = {**cell, "configurations": len(groups)}
        if groups:
            entry.update(
                published_gap=float(np.mean([a.mean() for a, _ in _groups(pub, tw, "gap")] or [math.nan])),
                paper_testbed_gap=float(np.mean([a.mean() for a, _ in groups])),
                twin_gap=float(np.mean([b.mean() for _, b in groups])),
                paper_testbed_seeds=int(sum(len(a) for a, _ in groups)),
                twin_seeds=int(sum(len(b) for _, b in groups)),
                difference=stratified_difference(groups),
                p=stratified_permutation_p(groups, seed),
                engine_share=abs_gap_share(groups, seed),
                same_source=_same_source(new, tw),
            )
        side.append(entry)
    for q in QUANTITIES:
        tested = [e for e in reproduction if e["quantity"] == q and "p" in e]
        for e, adjusted in zip(tested, holm_adjusted([e["p"] for e in tested]), strict=True):
            e["p_holm"] = adjusted
            e["reproduces"] = adjusted is None or adjusted >= ALPHA  # no difference found at ALPHA
    tested = [e for e in side if "p" in e]
    for e, adjusted in zip(tested, holm_adjusted([e["p"] for e in tested]), strict=True):
        e["p_holm"] = adjusted
    both = [(a, b) for e in side if "p" in e for a, b in _groups(of_cell(paper, e), of_cell(twin, e), "gap")]
    overall = abs_gap_share(both, seed) if both else None
    return {
        "reproduction": reproduction,
        "side_by_side": side,
        "engine_share_overall": overall,
        "runs": run_facts(runs),
    }


def of_cell(frame: pd.DataFrame, cell: dict[str, Any]) -> pd.DataFrame:
    return frame[
        (frame["algorithm"] == cell["algorithm"])
        & (frame["task"] == cell["task"])
        & (frame["direction"] == cell["direction"])
    ]


def _same_source(paper: pd.DataFrame, twin: pd.DataFrame) -> bool | None:
    """For mj2pb: whether every twin trial's J_source equals the paper testbed trial's of the same
    configuration and seed (the same MuJoCo training); None for pb2mj."""
    if paper.empty or set(paper["direction"]) != {"mj2pb"}:
        return None
    merged = twin.merge(paper, on=["config_id", "seed"], suffixes=("_twin", "_paper"))
    return bool(len(merged)) and bool(np.allclose(merged["j_source_twin"], merged["j_source_paper"]))


def run_facts(runs: pd.DataFrame) -> dict[str, Any]:
    """What ran: trials per testbed and status, core time, training that ended early (estimated)."""
    facts: dict[str, Any] = {"trials": {}, "core_hours": {}, "mean_trial_s": {}, "ended_early": {}}
    for testbed, g in runs.groupby("testbed"):
        facts["trials"][testbed] = {str(k): int(v) for k, v in g["status"].value_counts().items()}
        facts["core_hours"][testbed] = float(g["wall_s"].sum() / 3600)
        facts["mean_trial_s"][testbed] = {a: float(x["wall_s"].mean()) for a, x in g.groupby("algorithm")}
        ok = g[g["status"] == "ok"]
        # steps_per_s x wall_s bounds the steps trained from above (wall_s adds the agent's set-up and
        # the final evaluation): below 90% of the budget, the early stop ended training.
        steps = ok["steps_per_s"] * ok["wall_s"]
        facts["ended_early"][testbed] = float((steps < 0.9 * ok["train_steps"]).mean()) if len(ok) else None
    facts["train_steps"] = sorted({int(v) for v in runs["train_steps"]})
    facts["eval_episodes"] = sorted({int(v) for v in runs["eval_episodes"]})
    facts["versions"] = {
        c: sorted({str(v) for v in runs[c].dropna()})
        for c in (
            "shaprl_version",
            "sb3_version",
            "torch_version",
            "gymnasium_version",
            "mujoco_version",
            "pybullet_version",
        )
        if c in runs
    }
    return facts


# --- markdown ------------------------------------------------------------------------------------
def _n(v: float | None, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{digits}g}"


def _p(v: float) -> str:
    return f"{v:.3f}" if v >= 0.001 else f"{v:.1e}"


def _power_caveat(rep: Sequence[dict[str, Any]]) -> list[str]:
    """How much "no difference found" says: the detectable difference against the published value."""
    ratios = [
        e["detectable"] / abs(e["published_mean"]) for e in rep if e["published_mean"] and np.isfinite(e["detectable"])
    ]
    if not ratios:
        return []
    return [
        f"No difference found is weak evidence here: the detectable difference is a median "
        f"{np.median(ratios):.2g} times the published value (range {min(ratios):.2g} to {max(ratios):.2g}), "
        "so only differences about as large as the values themselves would show.",
        "",
    ]


def markdown(result: dict[str, Any], command: str) -> str:
    facts = result["runs"]
    rep = [e for e in result["reproduction"] if "p" in e]
    differ = [e for e in rep if not e["reproduces"]]
    lines = [
        "# Reproducing the paper",
        "",
        f"Generated by `{command}` from the studies of `analysis/reproduction_run.py` "
        f"({', '.join(f'{t}: ' + ', '.join(f'{n} {s}' for s, n in c.items()) for t, c in facts['trials'].items())} "
        f"trials; budget {', '.join(f'{s:,}' for s in facts['train_steps'])} steps at most with the paper's "
        f"protocol, {', '.join(map(str, facts['eval_episodes']))} evaluation episodes per engine) and the "
        "published rows of the same configurations.",
        "",
        "### The paper's testbed against the published rows",
        "",
        f"{len(rep) - len(differ)} of {len(rep)} comparisons (cell x quantity) find no difference at 5% "
        "(permutation test stratified by configuration, Holm-adjusted over the cells of each quantity). "
        "Difference: reproduced - published, the mean over configurations; detectable: the difference the "
        "test finds with 80% power.",
        "",
        *_power_caveat(rep),
        "| algorithm | task | direction | quantity | configs | seeds (published / new) | published | reproduced "
        "| difference [95% CI] | detectable | p | p (Holm) | difference found |",
        "|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for e in rep:
        lines.append(
            f"| {e['algorithm']} | {e['task']} | {e['direction']} | {LABELS[e['quantity']]} | {e['configurations']} "
            f"| {e['published_seeds']} / {e['reproduced_seeds']} | {_n(e['published_mean'])} "
            f"| {_n(e['reproduced_mean'])} | {_n(e['difference'])} [{_n(e['ci_low'])}, {_n(e['ci_high'])}] "
            f"| {_n(e['detectable'])} | {_p(e['p'])} | {_p(e['p_holm'])} | {'no' if e['reproduces'] else 'YES'} |"
        )
    if differ:
        lines += ["", "Differs from the published rows (Holm-adjusted p < 0.05):", ""]
        lines += [
            f"- {e['algorithm']} {e['task']} {e['direction']} {LABELS[e['quantity']]}: reproduced "
            f"{'higher' if e['difference'] > 0 else 'lower'} by {_n(abs(e['difference']))} "
            f"({_n(e['reproduced_mean'])} against {_n(e['published_mean'])})"
            for e in differ
        ]
    side = [e for e in result["side_by_side"] if "p" in e]
    overall = result["engine_share_overall"]
    lines += [
        "",
        "### The twin beside the paper's testbed",
        "",
        "The same configurations and training seeds in the twin testbed. Engine share: mean |gap| in the twin "
        "over mean |gap| in the paper's testbed (reproduced), with a 95% bootstrap interval over configurations "
        "and seeds; the rest of the paper testbed's gap is its task port's. Same MuJoCo policy: every mj2pb "
        "twin trial's J_source equals the paper testbed trial's of the same seed (one training, two targets).",
        "",
        "| algorithm | task | direction | configs | seeds (paper / twin) | gap published | gap paper testbed "
        "| gap twin | p (Holm) | engine share [95% CI] | same MuJoCo policy |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for e in side:
        s = e["engine_share"]
        same = {None: "n/a", True: "yes", False: "NO"}[e["same_source"]]
        lines.append(
            f"| {e['algorithm']} | {e['task']} | {e['direction']} | {e['configurations']} "
            f"| {e['paper_testbed_seeds']} / {e['twin_seeds']} | {_n(e['published_gap'])} "
            f"| {_n(e['paper_testbed_gap'])} | {_n(e['twin_gap'])} | {_p(e['p_holm'])} "
            f"| {_n(s['share'], 2)} [{_n(s['low'], 2)}, {_n(s['high'], 2)}] | {same} |"
        )
    if overall:
        lines += [
            "",
            f"Over every cell, the twin's mean |gap| is {_n(overall['share'], 2)} "
            f"[{_n(overall['low'], 2)}, {_n(overall['high'], 2)}] of the paper testbed's.",
        ]
    lines += [
        "",
        "### What it cost",
        "",
        "| testbed | core hours | mean trial s (PPO / A2C) | training ended early (est.) |",
        "|---|---:|---:|---:|",
    ]
    for t in facts["core_hours"]:
        mean = facts["mean_trial_s"][t]
        lines.append(
            f"| {t} | {facts['core_hours'][t]:.2f} | {_n(mean.get('PPO'))} / {_n(mean.get('A2C'))} "
            f"| {_n(100 * facts['ended_early'][t] if facts['ended_early'][t] is not None else None, 2)}% |"
        )
    versions = "; ".join(f"{k.removesuffix('_version')} {', '.join(v)}" for k, v in facts["versions"].items())
    lines += ["", f"Versions: {versions}."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", default="/work/runs/reproduction", help="the output folder of reproduction_run.py")
    p.add_argument("--data", help="the published data set (holds exp3/); default: $SHAPRL_SHARED/data/shap-rlrobo")
    p.add_argument("--slice", default=str(RESULTS / "reproduction_slice.json"))
    p.add_argument("--out", default=str(RESULTS / "reproduction"), help="writes <out>.json and <out>.md")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    args = p.parse_args(argv)

    from shaprl_ray.errors import ShaprlError
    from shaprl_ray.store.results import read_results

    data = Path(args.data) if args.data else published_data(HERE.parent)
    if not (data / "exp3").is_dir():
        print(f"reproduction_compare: no published data at {data} (set --data or SHAPRL_SHARED); nothing written")
        return 2 if args.data else 0
    try:
        slice_ = json.loads(Path(args.slice).read_text())
        runs = read_results(Path(args.runs) / "combined")
        published = published_rows(data, slice_)
    except (OSError, ValueError, ShaprlError) as e:
        print(f"reproduction_compare: error: {e}", file=sys.stderr)
        return 2
    result = compare(published, runs, slice_, args.seed)
    command = "python analysis/reproduction_compare.py" + "".join(
        f" {a}" for a in (argv if argv is not None else sys.argv[1:])
    )
    out = Path(args.out)
    for suffix, text in ((".json", json.dumps(result, indent=1) + "\n"), (".md", markdown(result, command))):
        tmp = out.with_name(out.name + suffix + ".tmp")
        tmp.write_text(text)
        tmp.replace(out.with_name(out.name + suffix))
    print(f"written {out}.json and {out}.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
