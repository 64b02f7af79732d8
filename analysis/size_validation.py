"""``shaprl size`` checked on the published data: sized from a 20% pilot, measured on the full data.

    python analysis/size_validation.py [--data ../shared/data/shap-rlrobo]   # -> results/size_validation.{json,md}
    python analysis/size_validation.py --render                           # the .md again, from the .json

1. The published rows (9,600: 4 algorithms x 8 contexts x 100 configurations x 3 seeds) are imported,
   and the **pilot** drawn from them: 20% of the configurations of every cell (seeded), with all their
   seeds.
2. :func:`~shaprl_ray.analysis.sizing.size_dataset` (default options) on the pilot and on the full
   data: the cheapest size each recommends, and the full data's curves.
3. **Measured** on the full data at the pilot's recommended size, at each algorithm's own cheapest
   size from the pilot and at :data:`FIXED` sizes (where those lie inside the published study): ``--replicates``
   subsamples of that size, each algorithm's ranking against the full data's (Kendall tau, top-1
   agreement: the mean over subsamples and its 95% interval), and the informative test on
   ``--informative-replicates`` of them at the recommended size and at 50 x 1 (the share, Jeffreys
   interval).
4. **Predicted** from the pilot alone, for that very measurement: each bootstrap draw of the pilot's
   importance model draws a dataset of the published size and as many subsamples of that size as
   are measured, and their mean agreement with it
   (:func:`~shaprl_ray.analysis.sizing_model.predicted_subsample_agreement`): the median and 95%
   interval over the draws; for informative, the share of as many tests, each informative with the
   probability of a draw of the pilot's probit. Both intervals carry the measurement's own sampling
   error. Beside them, what the pilot's and the full data's models say a fresh study of that size
   reaches against the truth.
5. A measured value outside its predicted interval is marked **missed**.

Writes ``analysis/results/size_validation.json`` and ``analysis/results/size_validation.md``;
``docs/generate.py`` copies the latter into ``docs/sizing.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from shaprl_ray.common import markdown_table
from shaprl_ray.store.importers import published_data

if TYPE_CHECKING:
    from shaprl_ray.analysis.sizing_options import SizingOptions

ROOT = Path(__file__).resolve().parents[1]
RESULT = ROOT / "analysis" / "results" / "size_validation"
DEFAULT_DATA = published_data(ROOT)
PILOT_SHARE = 0.2
#: Sizes measured beside the recommendations: a quarter, half and all of the published study's
#: configurations with one seed (the issue's 25 x 1 and 50 x 1), and half with every seed; the
#: informative test runs at the first and at the recommendation.
FIXED = ((50, 1), (25, 1), (100, 1), (50, 3))


def _pilot(full: Path, out: Path, share: float, seed: int) -> Path:
    """``share`` of the configurations of every cell of ``full`` (all their seeds), written as a dataset."""
    from shaprl_ray.analysis.sizing import layout, subsample
    from shaprl_ray.common import seeded_rng
    from shaprl_ray.store.results import ResultStore, read_results

    frame = read_results(full)
    shape = layout(frame[(frame["row_kind"] == "study") & (frame["status"] == "ok")].reset_index(drop=True))
    frame = frame[(frame["row_kind"] == "study") & (frame["status"] == "ok")].reset_index(drop=True)
    rows = subsample(shape, (round(share * shape.configs), shape.seeds), seeded_rng(seed, "pilot"))
    records = frame.iloc[rows].to_dict("records")
    ResultStore(out).write_rows(records, name="pilot")
    return out


def _inside(value: float, interval: list[float]) -> bool:
    """Whether ``value`` lies in ``[interval[1], interval[2]]``, to rounding (a share of 1 against an end of 1)."""
    return interval[1] - 1e-9 <= value <= interval[2] + 1e-9


def _triple(values: np.ndarray) -> list[float]:
    return [float(np.median(values)), *map(float, np.percentile(values, [2.5, 97.5]))]


def _mean_interval(values: np.ndarray) -> list[float]:
    mean, se = float(values.mean()), float(values.std(ddof=1) / np.sqrt(len(values)))
    return [mean, mean - 1.96 * se, mean + 1.96 * se]


def validate(
    full_path: Path, replicates: int, informative_replicates: int, seed: int, options: SizingOptions
) -> dict[str, Any]:
    """The pilot's sizing, the full data's, and the pilot's predictions against measurements on the full data."""
    from shaprl_ray.analysis import sizing_model
    from shaprl_ray.analysis.sizing import measure
    from shaprl_ray.analysis.sizing_answer import fit_scope, record_dict, size_from

    out: dict[str, Any] = {"options": {"pilot_share": PILOT_SHARE, "replicates": replicates, "seed": seed}}
    with tempfile.TemporaryDirectory(prefix="size-validation-") as tmp:
        pilot_path = Path(tmp) / "pilot"
        _pilot(full_path, pilot_path, PILOT_SHARE, seed)
        t = time.perf_counter()
        pilot_m = measure(pilot_path, options)
        pilot = size_from(pilot_m, options)
        print(f"pilot sized in {time.perf_counter() - t:.0f} s", flush=True)
        t = time.perf_counter()
        full_m = measure(full_path, options)
        full = size_from(full_m, options)
        print(f"full data sized in {time.perf_counter() - t:.0f} s", flush=True)
        out["pilot"] = {**record_dict(pilot), "dataset": f"published rows, a {PILOT_SHARE:.0%} pilot"}
        out["full"] = {**record_dict(full), "dataset": "published rows"}

        N, S = full_m.configs, full_m.seeds
        wanted = options.targets.scopes
        targeted = [sc.scope for sc in pilot.scopes if sc.scope_type in wanted or sc.scope in wanted]
        sizes: dict[tuple[int, int], str] = {}
        r = pilot.recommendation
        if r.reached and r.configs is not None and r.seeds is not None:
            sizes[(r.configs, r.seeds)] = "the pilot's recommendation"
        for sc in pilot.scopes:
            if sc.scope in targeted and sc.cheapest:
                sizes.setdefault((sc.cheapest["configs"], sc.cheapest["seeds"]), f"{sc.scope}'s own cheapest")
        for g in FIXED:
            sizes.setdefault(g, "a fixed size")
        inside = {g: why for g, why in sizes.items() if g[0] <= N and g[1] <= S and g != (N, S)}
        out["outside"] = [{"configs": g[0], "seeds": g[1], "why": why} for g, why in sizes.items() if g not in inside]

        pilot_fits = {sm.name: fit_scope(sm, pilot_m, options) for sm in pilot_m.scopes if sm.name in targeted}
        full_fits = {sm.name: fit_scope(sm, full_m, options) for sm in full_m.scopes if sm.name in targeted}
        rows = []
        for (n, s), why in inside.items():
            test = informative_replicates if why == "the pilot's recommendation" or (n, s) == FIXED[0] else 0
            at = replace(
                options,
                analysis=replace(options.analysis, scopes=("algorithm",)),
                configs=(n,),
                seeds=(s,),
                replicates=replicates,
                informative_replicates=test,
                null_permutations=2,
            )
            t = time.perf_counter()
            measured = {sm.name: sm for sm in measure(full_path, at).scopes}
            print(f"measured {n} x {s} on the full data in {time.perf_counter() - t:.0f} s", flush=True)
            for name in targeted:
                pf, ff, sm = pilot_fits[name], full_fits[name], measured[name]
                x = sm.samples[(n, s)]
                # as many simulated subsamples per draw as are measured: the prediction carries the
                # measurement's own sampling error
                tau_draws, top_draws = sizing_model.predicted_subsample_agreement(
                    pf.draws, (n, s), (N, S), len(x), seed
                )
                truth_pilot = sizing_model.study_agreement(pf.model, [(n, s)], pf.normals)
                truth_full = sizing_model.study_agreement(ff.model, [(n, s)], ff.normals)
                for i, (metric, values, draws) in enumerate(
                    (
                        ("tau", sizing_model.kendall(x, sm.reference), tau_draws),
                        ("top1", sizing_model.top_match(x, sm.reference).astype(float), top_draws),
                    )
                ):
                    predicted, observed = _triple(draws), _mean_interval(values)
                    rows.append(
                        {
                            "configs": n,
                            "seeds": s,
                            "why": why,
                            "scope": name,
                            "metric": metric,
                            "predicted": predicted,
                            "measured": observed,
                            "subsamples": len(values),
                            "covered": _inside(observed[0], predicted),
                            "truth_pilot": float(truth_pilot[i][0]),
                            "truth_full": float(truth_full[i][0]),
                        }
                    )
                verdicts = [v for g, v in sm.verdicts if g == (n, s)]
                if verdicts and pf.probit is not None:
                    from scipy import stats

                    k, total = sum(verdicts), len(verdicts)
                    share = [k / total, *map(float, stats.beta.ppf([0.025, 0.975], k + 0.5, total - k + 0.5))]
                    # the share of `total` tests, each informative with a drawn probability
                    p = pf.probit.draws([(n, s)], seed=seed)[:, 0]
                    shares = np.random.default_rng(seed).binomial(total, p) / total
                    predicted = [float(pf.probit.predict([(n, s)], seed=seed)[0, 0]), *_triple(shares)[1:]]
                    rows.append(
                        {
                            "configs": n,
                            "seeds": s,
                            "why": why,
                            "scope": name,
                            "metric": "informative",
                            "predicted": predicted,
                            "measured": share,
                            "subsamples": total,
                            "covered": _inside(share[0], predicted),
                            "truth_pilot": None,
                            "truth_full": None,
                        }
                    )
        out["rows"] = rows
    return out


def _fmt(values: list[float] | None) -> str:
    if not values or values[0] is None:
        return "-"
    return f"{values[0]:.2f} [{values[1]:.2f}, {values[2]:.2f}]"


def _size(rec: dict[str, Any]) -> str:
    r = rec["recommendation"]
    if not r["reached"]:
        return f"not reached ({r['why']})"
    extra = ", extrapolated" if r["extrapolated"] else ""
    return (
        f"**{r['configs']} configurations x {r['seeds']} seed(s)** per cell, {r['trials']:,} trials "
        f"(decided by {', '.join(r['decided_by'])}{extra})"
    )


def _own(scope: dict[str, Any]) -> str:
    c = scope["cheapest"]
    return f"{c['configs']} x {c['seeds']}" if c else "none"


def _curves(rec: dict[str, Any], sizes: list[tuple[int, int]]) -> list[str]:
    rows = []
    for scope in rec["scopes"]:
        for metric in ("tau", "top1", "informative"):
            points = {(p["configs"], p["seeds"]): p for p in scope["curves"][metric]}
            cells = []
            for g in sizes:
                p = points.get(g)
                if p is None or p["estimate"] is None:
                    cells.append("-")
                    continue
                mark = "*" if p["extrapolated"] else ""
                cells.append(f"{p['estimate']:.2f}{mark} [{p['low']:.2f}, {p['high']:.2f}]")
            rows.append([scope["scope"], metric, *cells])
    header = ["scope", "metric", *(f"{n} x {s}" for n, s in sizes)]
    return markdown_table(header, rows, align="ll" + "r" * len(sizes)).splitlines()


def report(result: dict[str, Any]) -> str:
    pilot, full = result["pilot"], result["full"]
    t = full["targets"]
    where = {"algorithm": "each algorithm's scope", "pooled": "the pooled scope", "task_direction": "each context's"}
    goal = f"Kendall tau >= {t['tau']:g} and top-1 >= {t['top1']:g} in " + ", ".join(
        where.get(x, x) for x in t["scopes"]
    )
    missed = [r for r in result["rows"] if not r["covered"]]
    lines = [
        "# Sizing from a pilot, checked on the published data",
        "",
        f"Generated by `python analysis/size_validation.py` from the SHAP-RLROBO per-seed results "
        f"({full['data']['rows']:,} rows: {full['data']['cells']} algorithm x task x direction cells of "
        f"{full['data']['configs']} configurations x {full['data']['seeds']} seeds). The pilot is "
        f"{result['options']['pilot_share']:.0%} of the configurations of every cell ({pilot['data']['configs']} "
        f"per cell, all {pilot['data']['seeds']} seeds: {pilot['data']['rows']:,} rows), seed "
        f"{result['options']['seed']}. Target ({full['target']}): {goal}.",
        "",
        f"- From the pilot: {_size(pilot)}.",
        f"- From the full data: {_size(full)}.",
        "- Each target scope's own cheapest size (configurations x seeds per cell), from the full data and from "
        "the pilot: "
        + "; ".join(
            f"{a['scope']} {_own(a)} and {_own(b)}"
            for a, b in zip(full["scopes"], pilot["scopes"], strict=True)
            if a["scope_type"] in t["scopes"] or a["scope"] in t["scopes"]
        )
        + ".",
        "",
        "## The pilot's prediction against the full data's measurement",
        "",
        "Measured: subsamples of that size from the published data, each algorithm's hyperparameter ranking "
        "against the full data's (mean over the subsamples, their number in brackets, 95% interval); informative: "
        "the share of the tested subsamples (Jeffreys interval). Predicted: from the pilot alone, the same "
        "measurement (median and 95% interval over the importance model's bootstrap draws, each drawing a dataset "
        "of the published size and as many subsamples of it as were measured; for informative, the share of as "
        "many tests at the probability of a draw of the pilot's probit), so the interval carries the "
        "measurement's own sampling error. Against the truth: what a fresh study of that size reaches against an "
        "unlimited study's ranking, by the pilot's model and by the full data's (the estimate `shaprl size` "
        "sizes by).",
        "",
        "| size | why | scope | metric | predicted from the pilot | measured on the full data | covered | "
        "vs the truth: pilot's model | full data's model |",
        "|---|---|---|---|---:|---:|---|---:|---:|",
    ]
    for r in result["rows"]:
        truth = [f"{r[k]:.2f}" if r[k] is not None else "-" for k in ("truth_pilot", "truth_full")]
        lines.append(
            f"| {r['configs']} x {r['seeds']} | {r['why']} | {r['scope']} | {r['metric']} | {_fmt(r['predicted'])} | "
            f"{_fmt(r['measured'])} ({r['subsamples']}) | {'yes' if r['covered'] else '**missed**'} | "
            f"{truth[0]} | {truth[1]} |"
        )
    covered = len(result["rows"]) - len(missed)
    lines += ["", f"{covered} of {len(result['rows'])} measured values lie inside the pilot's predicted interval."]
    for o in result["outside"]:
        lines.append(
            f"- Not measurable here: {o['configs']} x {o['seeds']} ({o['why']}) lies beyond the published study."
        )
    N, S = full["data"]["configs"], full["data"]["seeds"]
    sizes = [(10, 1), (25, 1), (50, 1), (N, 1), (N, S), (2 * N, 1), (4 * N, 1)]
    lines += [
        "",
        "## The full data's curves",
        "",
        "Estimates against the truth with their 95% intervals (* extrapolated past the published study), "
        "configurations x seeds per cell:",
        "",
        *_curves(full, sizes),
        "",
        f"Sizing took {full['timing']['total']:.0f} s for the full data and {pilot['timing']['total']:.0f} s for the "
        f"pilot here ({full['options']['threads']} worker processes, a shared machine).",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="the shap-rlrobo folder (default: %(default)s)")
    parser.add_argument("--replicates", type=int, default=30, help="subsamples measured at each size")
    parser.add_argument("--informative-replicates", type=int, default=10, help="of those, tested for informative")
    parser.add_argument("--seed", type=int, default=0, help="seed of the pilot")
    parser.add_argument("--render", action="store_true", help="only rewrite the .md from the .json")
    args = parser.parse_args(argv)
    if args.render:
        RESULT.with_suffix(".md").write_text(report(json.loads(RESULT.with_suffix(".json").read_text())))
        return 0
    if not args.data.is_dir():
        sys.exit(f"size_validation: the published dataset is not at {args.data}; pass --data <folder with exp3/>")
    from shaprl_ray.analysis.sizing_options import SizingOptions
    from shaprl_ray.store.importers import import_shap_rlrobo

    with tempfile.TemporaryDirectory(prefix="size-validation-") as tmp:
        dataset = Path(tmp) / "published"
        import_shap_rlrobo(args.data, dataset)
        result = validate(dataset, args.replicates, args.informative_replicates, args.seed, SizingOptions())
    RESULT.with_suffix(".json").write_text(json.dumps(result, indent=1, allow_nan=False) + "\n")
    RESULT.with_suffix(".md").write_text(report(result))
    print(f"written to {RESULT.with_suffix('.json')} and {RESULT.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
