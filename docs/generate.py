"""Regenerate the generated regions of the README and the docs from their sources.

    python docs/generate.py            # rewrite the regions in place
    python docs/generate.py --check    # exit 1, naming the stale regions, if any differs

A generated region is written between two markers, and only the text between them is replaced::

    <!-- generated: schema -->
    ...
    <!-- end: schema -->

Every table of figures in the docs comes from a results file that a script in the repository
writes (``analysis/paper_published.py``, ``benchmarks/bench_*.py``); :data:`REGIONS` names the
source of each region. A single figure or code constant inside a sentence is an inline value,
read from a results file or from the code::

    the driver grows <!-- value: scheduling:figures.driver_rss_growth_kib_per_trial .1f -->30.7<!-- /value --> KiB
    runs of <!-- value: code:shaprl_ray.training.sweep.TRIALS_PER_RUN , -->20,000<!-- /value --> trials

(``SOURCE FORMAT``: ``NAME:dotted.path`` in ``benchmarks/results/NAME.json``, or
``code:module.attribute``; the format is a Python format spec, ``len``, or ``min`` for seconds as
minutes). On the benchmark pages (:data:`FIGURE_PAGES`) a
measured figure typed outside these (a number with a unit of time, memory, speed or a ratio) is
an error: :func:`typed_figures` finds them. ``tests/test_docs.py`` fails on a stale region or
value and on a typed figure.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from shaprl_ray.common import markdown_table

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
ANALYSIS_RESULTS = ROOT / "analysis" / "results"
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
MARKER = re.compile(r"(<!-- generated: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- end: (?P=name) -->)", re.S)
VALUE = re.compile(r"(<!-- value: (?P<source>[\w.:-]+)(?: (?P<format>[^ ]+))? -->)(?P<body>[^<\n]*)(<!-- /value -->)")
#: Pages that quote measurements, whose figures must all be generated (:func:`typed_figures`).
FIGURE_PAGES = [ROOT / "README.md", *(ROOT / "docs" / f"{page}.md" for page in ("benchmarks", "cluster", "twins"))]
_UNIT = r"(?:[ ]?(?:ms|s|min|h|hours?|days?|KiB|MiB|GiB|KB|MB|GB|core-hours|CPU[ -]s|trials/s|steps/s)|x|%)"
#: A measured figure: a number and its unit (``1.57x``, not the product ``2 x 3``); one right after a
#: comparison (a target: ``>= 1.8x``) is not.
FIGURE = re.compile(r"(?<![\w.#/<>=≥≤-])(?<![<>=] )~?\d[\d,]*(?:\.\d+)?" + _UNIT + r"(?![\w/])")


def _results(name: str) -> dict[str, Any] | None:
    path = RESULTS / f"{name}.json"
    return json.loads(path.read_text()) if path.is_file() else None


def value(source: str, spec: str | None) -> str:
    """The inline value ``source`` as ``spec``: ``NAME:dotted.path`` of a results file, or ``code:module.attribute``."""
    import importlib

    where, _, path = source.partition(":")
    if where == "code":  # a module's attribute, or an attribute of one (a dataclass field's default)
        parts = path.split(".")
        for cut in range(len(parts) - 1, 0, -1):
            try:
                found: Any = importlib.import_module(".".join(parts[:cut]))
                break
            except ModuleNotFoundError:
                continue
        else:
            raise SystemExit(f"docs/generate.py: value {source!r}: no module of the package in it")
        for name in parts[cut:]:
            found = getattr(found, name)
    else:
        found = _results(where)
        if found is None:
            raise SystemExit(f"docs/generate.py: value {source!r}: no benchmarks/results/{where}.json")
        for key in path.split("."):
            found = found[key]
    if spec == "len":
        return str(len(found))
    if spec == "min":  # seconds, as whole minutes
        return f"{found / 60:.0f}"
    return format(found, spec or "")


def typed_figures(text: str) -> list[str]:
    """The measured figures typed by hand in ``text``: outside generated regions, inline values and code."""

    def blank(match: re.Match[str]) -> str:  # keeps the lines where they were
        return "\n" * match.group().count("\n")

    text = MARKER.sub(blank, VALUE.sub("", text))
    text = re.sub(r"^```.*?^```$", blank, text, flags=re.S | re.M)
    text = re.sub(r"`[^`\n]*`", "", text)
    text = re.sub(r"<!--.*?-->", blank, text, flags=re.S)
    return [
        f"line {number}: {match.group()}"
        for number, line in enumerate(text.splitlines(), 1)
        for match in FIGURE.finditer(line)
    ]


def results_table(name: str) -> Callable[[], str]:
    """A region that is ``benchmarks/results/NAME.json``'s table, as its benchmark wrote it."""

    def region() -> str:
        data = _results(name)
        return data["table"] if data is not None else f"Not measured yet: `python benchmarks/bench_{name}.py`."

    region.__doc__ = f"``benchmarks/results/{name}.json``'s table"
    return region


def schema() -> str:
    """The results dataset's columns (``shaprl_ray.store.schema.COLUMNS``)."""
    from shaprl_ray.store.schema import schema_markdown

    return schema_markdown()


def study_example() -> str:
    """The example study file, every key explained (``shaprl_ray/study/example.toml``)."""
    from shaprl_ray.study.study import EXAMPLE_STUDY

    return "```toml\n" + EXAMPLE_STUDY.read_text().strip("\n") + "\n```"


def paper_results() -> str:
    """``analysis/results/paper_published.md`` (written by ``analysis/paper_published.py``), one heading level down."""
    text = (ANALYSIS_RESULTS / "paper_published.md").read_text()
    body = text.split("\n", 1)[1].strip()  # its title is the README section's own heading
    return re.sub(r"^(#+) ", r"#\1 ", body, flags=re.M)


def study_file(path: str) -> Callable[[], str]:
    """A region that is the study file at ``path`` (relative to the repository), as a TOML block."""

    def region() -> str:
        return "```toml\n" + (ROOT / path).read_text().strip("\n") + "\n```"

    region.__doc__ = f"``{path}``"
    return region


def include(path: str) -> Callable[[], str]:
    """A region that is the file at ``path`` (relative to the repository), as its script wrote it."""

    def region() -> str:
        return (ROOT / path).read_text().strip()

    region.__doc__ = f"``{path}``"
    return region


def _f(value: float, digits: int = 2) -> str:
    return f"{value:,.{digits}f}"


def _overhead(d: dict[str, Any]) -> list[str]:
    f = d["figures"]
    return [
        "one trial through the sweep / the same bare SB3 script",
        f"<= {f['target_ratio']}",
        f"**{f['projected_ratio_paper_trial']:.4f}** projected for a 100k-step trial "
        f"({1000 * f['per_trial_overhead_amortised_s']:.0f} ms a trial once the trial actors are up); a lone "
        f"trial {f['ratio_ray_up']:.1f}x ({_f(f['fixed_overhead_one_trial_s'], 1)} s of actor start-up and imports)",
        "`python benchmarks/bench_overhead.py`",
    ]


def _concurrency(d: dict[str, Any]) -> list[str]:
    f = d["figures"]
    met = "met" if f["throughput_ratio_trials"] >= f["target_ratio"] else "not met"
    return [
        "2 trials at once on 2 cores / 1 trial",
        f">= {f['target_ratio']}x",
        f"**{f['throughput_ratio_trials']:.2f}x** ({met}); each trial runs {f['per_trial_speed_ratio']:.2f}x as "
        "fast beside a neighbour",
        "`python benchmarks/bench_concurrency.py`",
    ]


def _scheduling(d: dict[str, Any]) -> list[str]:
    f = d["figures"]
    return [
        f"{f['trials']:,} near-zero trials through the sweep's Tune setup",
        "-",
        f"{f['trials_per_s_after_early']:.0f} trials/s after start-up ({f['driver_ms_per_trial']:.1f} ms of driver "
        "time a trial)",
        "`python benchmarks/bench_scheduling.py`",
    ]


def _driver_memory(d: dict[str, Any]) -> list[str]:
    runs = sorted(d["runs"], key=lambda r: -r["chunk"])
    cells = "; ".join(
        f"{r['growth_kib_per_trial']:.1f} KiB a trial in Tuner runs of {r['chunk']:,} "
        f"({r['paper_driver_mib']:,.0f} MiB projected at 9,600 trials)"
        for r in runs
    )
    return ["driver memory over a long sweep", "flat", cells, "`python benchmarks/bench_driver_memory.py`"]


def _analysis(d: dict[str, Any]) -> list[str]:
    f = d["figures"]
    return [
        f"whole analysis of the {f['rows']:,} published rows, report included",
        f"< {f['target_s']:.0f} s on the idle machine ({f['target_ratio']:.0f} bare fits)",
        f"**{f['ratio_analysis_to_bare_fit']:.0f} bare CatBoost fits** of the same data, "
        f"{f['projected_idle_s']:.0f} s projected on the idle machine"
        + ("" if f["under_target"] else " (not met)")
        + f"; {f['analysis_s']:.0f} s measured here (a fit {f['bare_catboost_fit_s']:.2f} s)",
        "`python benchmarks/bench_analysis.py`",
    ]


def analysis_headline() -> str:
    """One sentence on the published analysis's time, for the README (``benchmarks/results/analysis.json``)."""
    data = _results("analysis")
    if data is None:
        return "The analysis's time is not measured yet: `python benchmarks/bench_analysis.py`."
    f = data["figures"]
    verdict = "within" if f["under_target"] else "**over**"
    return (
        f"The full analysis of the paper's {f['rows']:,} published rows, every null and refit at its default, "
        f"took **{f['analysis_s']:.0f} s on 2 cores** here: {f['ratio_analysis_to_bare_fit']:,.0f} times one "
        f"CatBoost fit, {verdict} its {f['target_s'] / 60:.0f}-minute budget of {f['target_ratio']:,.0f} "
        "([benchmarks](docs/benchmarks.md#4-analysis-bench_analysispy))."
    )


def analysis_breakdown() -> str:
    """Where the published analysis's time goes (``benchmarks/results/analysis.json``)."""
    data = _results("analysis")
    if data is None:
        return "Not measured yet: `python benchmarks/bench_analysis.py`."
    f, m, o = data["figures"], data["machine"], data["figures"]["options"]
    load = f"{m['loadavg_at_start'][0]:.1f} at the start, {m['loadavg_at_end'][0]:.1f} at the end"
    verdict = "met" if f["under_target"] else "**not met**"
    return (
        f"Measured at commit `{m['git']['commit']}` on {m['nproc']} cores (load average {load}), with the "
        f"default options: {o['folds']} x {o['repeats']} cross-validation (the forests on {o['forest_repeats']} "
        f"repeats), {o['permutations']} permutations of the CV score, {o['null_permutations']} null refits per "
        f"feature, {o['threads']} worker processes. The analysis took **{f['ratio_analysis_to_bare_fit']:.0f} "
        f"bare CatBoost fits** ({f['analysis_s']:.0f} s here, a fit {f['bare_catboost_fit_s']:.3f} s), against "
        f"a target of {f['target_ratio']:.0f} ({f['target_s']:.0f} s over the idle machine's "
        f"{f['reference_fit_idle_s']} s fit): "
        f"{f['projected_idle_s']:.0f} s projected on the idle machine, target {verdict}. CPU seconds are the "
        "tasks' own clocks summed over the workers.\n\n" + data["table"]
    )


def calibration() -> str:
    """False positives of the importance test on noise features (``benchmarks/results/calibration.json``)."""
    data = _results("calibration")
    if data is None:
        return "Not measured yet: `python benchmarks/bench_calibration.py`."
    setup, m = data["setup"], data["machine"]
    return (
        f"Measured at commit `{m['git']['commit']}`{' (with uncommitted changes)' if m['git']['dirty'] else ''}: "
        f"{setup['datasets']} null datasets (every algorithm x task x "
        f"direction cell of the published study, {setup['replicates']} permutations each of its hyperparameters but "
        f"{setup['kept']}), {setup['folds']} x {setup['repeats']} cross-validation, "
        f"{data['figures']['alpha = 0.05']['tests']} noise features tested. The goal is a rate of at most 1.1x "
        "nominal; the interval is Clopper-Pearson's. A rate below nominal is a conservative test: it "
        "spends power, which the corrected t-test over only R x K fold models does.\n\n" + data["table"]
    )


def _core_hours(d: dict[str, Any]) -> list[str]:
    e = d["figures"]["estimate_cpu_clock"]
    per = ", ".join(f"{a} {h:,.0f}" for a, h in e["core_hours_per_algorithm"].items())
    return [
        "core-hours of the `paper` study",
        "-",
        f"**~{e['core_hours']:,.0f} core-hours** ({per}); {e['wall_days']['2_cores']:.0f} days on 2 cores, "
        f"{e['wall_days']['16_cores']:.0f} on 16",
        "`python benchmarks/bench_core_hours.py`",
    ]


def core_hours_summary() -> str:
    """The ``paper`` study's core-hours per algorithm (``benchmarks/results/core_hours.json``'s summary)."""
    data = _results("core_hours")
    return data["summary"] if data is not None else "Not measured yet: `python benchmarks/bench_core_hours.py`."


def paper_projection() -> tuple[dict[str, float], dict[str, dict[str, float]]]:
    """The ``paper`` study's core-hours with each backend by ``shaprl plan``'s cost model (one trial
    a core), in all and per algorithm: the same rates.json every estimate reads, so the projection
    moves with the rates it is made from."""
    from shaprl_ray.study.cost import estimate
    from shaprl_ray.study.study import parse_study

    hours: dict[str, float] = {}
    per: dict[str, dict[str, float]] = {}
    for backend in ("sb3", "sbx"):
        cost = estimate(parse_study({"preset": "paper", "backend": backend}), cores=1)
        hours[backend] = cost.cpu_h
        for cell in cost.cells:
            per.setdefault(cell.algorithm, {}).setdefault(backend, 0.0)
            per[cell.algorithm][backend] += cell.cpu_h
    return hours, per


def _backends(d: dict[str, Any]) -> list[str]:
    g = d["figures"]["goals"]
    ratios = ", ".join(f"{a} {v['ratio_min']:.2f}-{v['ratio_max']:.2f}x" for a, v in g.items())
    hours, _ = paper_projection()
    return [
        "SBX's train steps per CPU second / SB3's (`backend = \"sbx\"`)",
        ">= 2.0x SAC, DDPG; >= 1.2x PPO, A2C (or why not)",
        f"{ratios}; the `paper` study {hours['sb3']:,.0f} -> {hours['sbx']:,.0f} core-hours",
        "`python benchmarks/bench_backends.py`",
    ]


def backends() -> str:
    """SB3 against SBX (``benchmarks/results/backends.json``, written by ``benchmarks/bench_backends.py``)."""
    data = _results("backends")
    if data is None:
        return "Not measured yet (`python benchmarks/bench_backends.py`)."
    f, m = data["figures"], data["machine"]
    lines = [
        f"Measured on one pinned core of a {m['nproc']}-core machine shared with other work (load "
        f"{m['loadavg_at_start'][0]:.0f}-{m['loadavg_at_end'][0]:.0f}: CPU seconds, not wall time), SB3 "
        f"{m['versions']['sb3_version']} against SBX {data['setup']['sbx_version']} "
        f"(jax {data['setup']['jax_version']}):",
        "",
        data["table"],
        "",
    ]
    limit = f["compute_limit"]
    for task, lim in limit.items():
        if task == "matmul_gflops":
            continue
        lines.append(
            f"- SAC on {task}: one update at SB3's sizes is {lim['sac_update_gflop']:.2f} GFLOP; this core's "
            f"single-thread matrix product ran at {limit['matmul_gflops']['1024']:.0f} GFLOP/s (1024 x 1024; "
            f"{limit['matmul_gflops']['256']:.0f} at 256 x 256), a limit of "
            f"{lim['limit_updates_per_s']:.0f} updates/s: "
            f"SB3 reaches {lim['sb3_fraction']:.0%} of it, SBX {lim['sbx_fraction']:.0%} (goal: 60%)."
        )
    for algorithm, goal in f["goals"].items():
        cells = [c for key, c in data["cells"].items() if key.startswith(f"{algorithm}/")]

        def per_step(backend: str, part: str, cells: list[dict[str, Any]] = cells) -> float:
            """Mean CPU microseconds a training step spends in the updates (``update``) or elsewhere."""
            shares = [c[backend]["update_share"] for c in cells]
            steps = [1e6 / c[backend]["train_steps_per_cpu_s"] for c in cells]
            parts = [t * (u if part == "update" else 1 - u) for t, u in zip(steps, shares, strict=True)]
            return sum(parts) / len(parts)

        met = "met" if goal["met"] else "**not met**"
        lines.append(
            f"- {algorithm}: {goal['ratio_min']:.2f}-{goal['ratio_max']:.2f}x against the goal's {goal['goal']:.1f}x, "
            f"{met}. Per training step (CPU microseconds, mean over the tasks): the updates "
            f"{per_step('sb3', 'update'):,.0f} with SB3, {per_step('sbx', 'update'):,.0f} with SBX; everything else "
            f"(the environment, the policy's call per step, the buffers) {per_step('sb3', 'rest'):,.0f} and "
            f"{per_step('sbx', 'rest'):,.0f}."
        )
    hours, per = paper_projection()
    lines += [
        "",
        "Projected `paper` study by `shaprl plan` (rates.json: core_hours.json's SB3 rates, SBX's as those times "
        "each cell's ratio here, plus its compilation per trial): "
        f"**{hours['sb3']:,.0f} core-hours with SB3, {hours['sbx']:,.0f} with SBX** ("
        + ", ".join(f"{a} {v['sb3']:,.0f} -> {v['sbx']:,.0f}" for a, v in per.items())
        + ").",
    ]
    return "\n".join(lines)


def backend_defaults() -> str:
    """Every constructor argument's default, SB3's class against the SBX one a study builds (their signatures)."""
    import inspect

    import stable_baselines3

    from shaprl_ray.training.sbx_agents import AGENTS

    def defaults(cls: Any) -> dict[str, Any]:
        skip = ("self", "policy", "env", "_init_setup_model", "verbose", "seed", "device", "tensorboard_log")
        return {k: p.default for k, p in inspect.signature(cls.__init__).parameters.items() if k not in skip}

    lines = ["| algorithm | argument | SB3 | SBX (as built) |", "|---|---|---|---|"]
    for algorithm, agent in AGENTS.items():
        ours, theirs = defaults(agent), defaults(getattr(stable_baselines3, algorithm))
        for name in [*theirs, *(k for k in ours if k not in theirs)]:
            a = f"`{theirs[name]!r}`" if name in theirs else "(none)"
            b = f"`{ours[name]!r}`" if name in ours else "(none: SB3's behaviour)"
            lines.append(f"| {algorithm} | `{name}` | {a} | {b} |")
    return "\n".join(lines)


def _image(d: dict[str, Any]) -> list[str]:
    f = d["figures"]
    return [
        "the image (`docker/Dockerfile`), built and run for real",
        "-",
        f"{f['size_gb']:.2f} GB; built in {f['build_s'] / 60:.1f} min, the demo in it {f['demo_s'] / 60:.1f} min, "
        f"the smoke study on a 2-container cluster {f['cluster_smoke_s'] / 60:.1f} min",
        "`SHAPRL_IMAGE_RESULTS=1 bash .ci/image` (as root)",
    ]


def image() -> str:
    """The image stage's figures (``benchmarks/results/image.json``, written by ``.ci/image``)."""
    data = _results("image")
    if data is None:
        return "The image stage has not been measured yet (`bash .ci/image`)."
    f, m = data["figures"], data["machine"]
    return (
        f"Measured by CI's image stage on a {m['nproc']}-core machine shared with other work (load "
        f"{m['loadavg_at_start'][0]:.0f}-{m['loadavg_at_end'][0]:.0f}, so upper bounds): the image is "
        f"**{f['size_gb']:.2f} GB** (`podman image inspect`; most of it the venv: torch, CatBoost, Ray, "
        f"pybullet); the base took {f['base_s']:.0f} s, the build {f['build_s']:.0f} s, the demo in the image "
        f"{f['demo_s']:.0f} s, and the smoke study on the two-container cluster {f['cluster_smoke_s']:.0f} s "
        f"(its trials split {f['cluster_train_tasks_by_node'][0]} / {f['cluster_train_tasks_by_node'][1]} "
        "between the nodes)."
    )


def _twins(d: dict[str, Any]) -> list[str]:
    ratios = ", ".join(f"{task} {t['ratio']:.2f}" for task, t in d["tasks"].items())
    return [
        f"PyBullet twin (v{d['twin_version']}) env steps per CPU second / MuJoCo's",
        ">= 0.5 (HalfCheetah: what Bullet's own step allows)",
        ratios,
        "`python benchmarks/bench_twins.py`",
    ]


def _plan(d: dict[str, Any]) -> list[str]:
    lo, hi = d["goal"]
    ratios = ", ".join(f"`{Path(r['study']).name}` {r['cpu_ratio']:.2f}" for r in d["studies"])
    return [
        "measured core-hours of a study / `shaprl plan`'s estimate",
        f"{lo:.2f}-{hi:.2f}",
        ratios,
        "`python benchmarks/bench_plan.py`",
    ]


def _checkpoints(d: dict[str, Any]) -> list[str]:
    cells = d["cells"]
    bound = max(cells, key=lambda c: c["at_most_at_100k"])
    typical = sum(c["typical_at_100k"] <= d["goal"] for c in cells)
    at_most = sum(c["at_most_at_100k"] <= d["goal"] for c in cells)
    algorithms = list(dict.fromkeys(c["algorithm"] for c in cells))
    met = [a for a in algorithms if all(c["at_most_at_100k"] <= d["goal"] for c in cells if c["algorithm"] == a)]
    return [
        "extra CPU of a trial's default checkpoints (3 more evaluations) at 100k steps",
        f"<= {d['goal']:.0%}",
        f"with every evaluation episode at the time limit **{at_most} of {len(cells)}** algorithm x task cells "
        f"within (every task of {', '.join(met) or 'no algorithm'}; the largest {bound['at_most_at_100k']:.1%}, "
        f"{bound['algorithm']} {bound['task']}); {typical} of {len(cells)} with the episodes as long as the "
        "short trials' policies ran",
        "`python benchmarks/bench_checkpoints.py`",
    ]


def plan_accuracy() -> str:
    """``shaprl plan``'s estimate against measured studies (``benchmarks/results/plan.json``, ``bench_plan.py``)."""
    data = _results("plan")
    if data is None:
        return "Not measured yet: `python benchmarks/bench_plan.py`."
    lo, hi = data["goal"]
    rows = [
        [
            f"`{Path(r['study']).name}`",
            f"{r['measured_trials']} of {r['trials']}",
            f"{r['estimated_cpu_h']:.3f}",
            f"{r['measured_cpu_h']:.3f}",
            f"**{r['cpu_ratio']:.2f}**" + ("" if lo <= r["cpu_ratio"] <= hi else " (outside the goal)"),
            "-"
            if r["measured_wall_s"] is None
            else f"{r['estimated_wall_s'] / 60:.0f} / {r['measured_wall_s'] / 60:.0f} min",
        ]
        for r in data["studies"]
    ]
    m = data["machine"]
    header = [
        "study",
        "trials measured",
        "estimated core-h",
        "measured core-h",
        "measured / estimated",
        "wall: estimated / measured",
    ]
    return (
        markdown_table(header, rows)
        + f"\n\nGoal: measured / estimated core-hours within {lo:.2f}-{hi:.2f}. The measured core-hours are the rows' "
        "`cpu_s` (each trial process's CPU time); the wall times are this shared machine's (load average "
        f"{m['loadavg_at_start'][0]:.1f} at the start), so only the CPU ratio tests the model. "
        f"Commit {m['git']['commit']}."
    )


def checkpoint_overhead() -> str:
    """The checkpoints' extra CPU (``benchmarks/results/checkpoints.json``, ``bench_checkpoints.py``)."""
    import importlib.util

    data = _results("checkpoints")
    if data is None:
        return "Not measured yet: `python benchmarks/bench_checkpoints.py`."
    spec = importlib.util.spec_from_file_location("bench_checkpoints", ROOT / "benchmarks" / "bench_checkpoints.py")
    assert spec is not None and spec.loader is not None
    bench = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec.loader.exec_module(bench)
    m = data["machine"]
    text = bench.grid_table(data["cells"]) if data["cells"] else ""
    if data["studies"]:
        text += "\n\nIn finished studies, per trial:\n\n" + bench.studies_table(data["studies"])
    return (
        text + f"\n\nGoal: at most {data['goal']:.0%} extra at the default 10 episodes and 100k steps. The paired "
        "control trains the cell's trial again without checkpoints: its CPU difference against the rows' own "
        f"accounting. Load average {m['loadavg_at_start'][0]:.1f} at the start; commit {m['git']['commit']}."
    )


BENCHMARKS: dict[str, Callable[[dict[str, Any]], list[str]]] = {
    "overhead": _overhead,
    "concurrency": _concurrency,
    "scheduling": _scheduling,
    "driver_memory": _driver_memory,
    "analysis": _analysis,
    "core_hours": _core_hours,
    "backends": _backends,
    "plan": _plan,
    "checkpoints": _checkpoints,
    "twins": _twins,
    "image": _image,
}


def benchmarks() -> str:
    """One row per benchmark from its ``benchmarks/results/<name>.json``."""
    rows = [row(data) for name, row in BENCHMARKS.items() if (data := _results(name)) is not None]
    return markdown_table(["question", "target", "measured", "command"], rows, align="llll")


def pybullet_gym_ids() -> str:
    """The paper's PyBullet environments, from the tasks' declarations: this project's ids beside pybullet-gym's."""
    from shaprl_ray.envs.pybullet_gym import PYBULLET_GYM_COMMIT
    from shaprl_ray.tasks import SPECS

    lines = [
        f"| task | gymnasium id (testbed `pybullet-gym`) | pybullet-gym's id (commit {PYBULLET_GYM_COMMIT[:7]}) "
        "| twin (testbed `twin`) |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {name} | `{spec.pybullet_gym.id}` | `{spec.pybullet_gym.original_id}` | `{spec.twin.id}` |"
        for name, spec in SPECS.items()
        if spec.pybullet_gym is not None
    ]
    return "\n".join(lines)


def pybullet_gym_differences() -> str:
    """How the paper's PyBullet environments differ from gymnasium v5 (``differences_markdown()``)."""
    from shaprl_ray.envs.pybullet_gym import differences_markdown

    return differences_markdown()


def reproduction() -> str:
    """``analysis/results/reproduction.md`` (written by ``analysis/reproduction_compare.py``), its title dropped."""
    path = ANALYSIS_RESULTS / "reproduction.md"
    if not path.is_file():
        return "Not run yet: `python analysis/reproduction_run.py`, then `python analysis/reproduction_compare.py`."
    return path.read_text().split("\n", 1)[1].strip()


def presets() -> str:
    """Every preset: its grid, budget, trials, and what it costs by the cost model (``shaprl plan``)."""
    from shaprl_ray.study.cost import _duration, _hours, estimate
    from shaprl_ray.study.study import PRESETS, load_study

    lines = [
        "| preset | algorithms | tasks | directions | testbed, protocol | configs x seeds | steps, eval episodes "
        "| trials | core-hours | wall on 2 cores | wall on 64 cores |",
        "|---|---|---|---|---|---|---|---:|---:|---:|---:|",
    ]
    for name in PRESETS:
        s = load_study(name)
        two, many = estimate(s, cores=2), estimate(s, cores=64)
        hours = ("—" if two.unpriced else _hours(two.cpu_h)) + (" (fixed budget's)" if s.protocol == "paper" else "")
        lines.append(
            f"| `{name}` | {', '.join(s.algorithms)} | {', '.join(s.tasks)} | {', '.join(s.directions)} | "
            f"{s.testbed}, {s.protocol} | {s.configs} x {s.seeds} | {s.train_steps:,}, {s.eval_episodes} | "
            f"{s.n_trials:,} | {hours} | {_duration(two.wall_s)} | {_duration(many.wall_s)} |"
        )
    lines += [
        "",
        "From `shaprl plan PRESET` (`shaprl_ray/study/cost.py`): each trial's training steps at its algorithm x task x "
        "source engine's measured rate, plus an evaluation of `eval_episodes` episodes in each engine at every budget "
        "(the checkpoints and the final one), each episode at the 1,000-step limit unless the rates hold measured "
        "lengths; one core per trial, two trials on this 2-core machine at their measured speed beside each other. The "
        "`paper` protocol stops early (cheaper) but evaluates 5 episodes every 10,000 steps on the training "
        "environment (dearer), so its figure is the fixed budget's. Rates: `shaprl_ray/study/rates.json`, "
        "`python benchmarks/rates.py`.",
    ]
    return "\n".join(lines)


def layers() -> str:
    """The package's layers, as ``shaprl_ray/__init__.py`` lists them, with each layer's modules from the package."""
    import shaprl_ray

    package = ROOT / "shaprl_ray"
    listing = (shaprl_ray.__doc__ or "").split("::", 1)[1].strip("\n").splitlines()
    lines = ["| layer | modules | what it holds |", "|---|---|---|"]
    for entry in listing:
        names, description = re.split(r"\s{2,}", entry.strip(), maxsplit=1)
        cells = []
        for name in (n.strip() for n in names.split(",")):
            folder = package / name
            if folder.is_dir():
                modules = sorted(p.stem for p in folder.glob("*.py") if p.stem != "__init__")
                modules += sorted(f"{p.name}/" for p in folder.iterdir() if (p / "__init__.py").is_file())
                cells.append(f"`{name}/`: " + ", ".join(f"`{m}`" for m in modules))
            else:
                cells.append(f"`{name}.py`")
        lines.append(f"| {names} | {'; '.join(cells)} | {description} |")
    return "\n".join(lines)


def cli() -> str:
    """``shaprl --help`` and every subcommand's ``--help``, from the parsers themselves."""
    import contextlib
    import io
    import os

    from shaprl_ray.cli import build_parser

    # argparse wraps at the terminal's width: fix it while rendering, so the page is the same everywhere.
    columns = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"
    try:
        parser = build_parser()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parts = ["## `shaprl`", "", "```text", parser.format_help().rstrip(), "```"]
        for name, command in sub.choices.items():
            out = io.StringIO()
            with contextlib.redirect_stdout(out):
                command.print_help()
            parts += ["", f"## `shaprl {name}`", "", "```text", out.getvalue().rstrip(), "```"]
    finally:
        if columns is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = columns
    return "\n".join(parts)


def _cell(text: str) -> str:
    """``text`` as a Markdown table cell (its pipes escaped)."""
    return text.replace("|", "\\|")


def _keys(info: dict[str, Any]) -> str:
    return ", ".join(f"`{k}`" for k in info) or "none"


def twin_cards() -> str:
    """One card per task, Gymnasium-style, from its declaration (``shaprl_ray/tasks/``) and both environments.

    The spaces, control period, time limit and ``info`` keys are read from the environments
    themselves, and the twin's must equal MuJoCo's.
    """
    import gymnasium as gym
    import numpy as np

    import shaprl_ray.envs as envs  # registers the twins
    from shaprl_ray.envs.physics import PHYSICS_PARAMETERS
    from shaprl_ray.envs.twin import TWIN_VERSION
    from shaprl_ray.tasks import SPECS

    cards: list[str] = []
    for name, spec in SPECS.items():
        mj, pb = gym.make(spec.mujoco_id), gym.make(spec.twin.id)
        dt = float(mj.unwrapped.dt)  # type: ignore[attr-defined]  # MujocoEnv's control period
        assert pb.observation_space == mj.observation_space and pb.action_space == mj.action_space, name
        (_, reset_info), (_, pb_reset_info) = mj.reset(seed=0), pb.reset(seed=0)
        zero = np.zeros(envs.action_box(mj).shape, np.float32)
        step_info, pb_step_info = mj.step(zero)[4], pb.step(zero)[4]
        assert list(reset_info) == list(pb_reset_info) and list(step_info) == list(pb_step_info), name
        limit = getattr(mj.spec, "max_episode_steps", None)
        twin = spec.twin
        port = spec.pybullet_gym
        paper = (
            f'`gym.make("{port.id}")`, the port of pybullet-gym\'s `{port.original_id}`'
            if port is not None
            else "none: this task is on the twin testbed only"
        )
        cards += [
            f"### {name}",
            "",
            "| | |",
            "|---|---|",
            f'| MuJoCo | `gym.make("{spec.mujoco_id}")` (gymnasium\'s own) |',
            f'| PyBullet twin | `gym.make("{twin.id}")` (after `import shaprl_ray.envs`), '
            f"twin version {TWIN_VERSION} |",
            f"| the paper's PyBullet (testbed `pybullet-gym`) | {paper} |",
            f"| observation space | `{mj.observation_space}` |",
            f"| action space | `{mj.action_space}` (joint torques, clipped to this range times the gear) |",
            f"| control period | {dt:g} s ({spec.frame_skip} physics steps of {dt / spec.frame_skip:g} s) |",
            f"| gymnasium v5's definition | {_cell(spec.definition)} |",
            f"| `info` keys | step: {_keys(step_info)}; reset: {_keys(reset_info)} |",
            f"| episode end | {'terminated as above' if spec.terminates else 'never terminates'}; "
            f"truncated at {limit} steps |",
            f"| reset noise | `{spec.reset_noise.__name__}`, scale {spec.reset_noise_scale:g} |",
            f"| return of random actions | {spec.random_return:g} (the mean of 30 episodes, `J_random` of the "
            "transfer ratio) |",
            f"| twin's `gym.make` arguments | `substeps={twin.substeps}`, `hold={twin.hold}`, "
            f"`engine_parameters={dict(twin.engine_parameters)}`, `rotor_limits={twin.rotor_limits}`, "
            "`physics={...}` (relative scales of "
            f'{", ".join(PHYSICS_PARAMETERS)}), `render_mode="rgb_array"`, `width`, `height` |',
            f"| why these settings | {_cell(twin.why)} |",
            "",
        ]
        mj.close()
        pb.close()
    return "\n".join(cards).rstrip()


def cluster_cost() -> str:
    """The paper study's instance-hours on ``cluster.yaml``'s workers, from ``core_hours.json``: the arithmetic."""
    import yaml

    data = _results("core_hours")
    if data is None:
        return "Not measured yet: `python benchmarks/bench_core_hours.py`."
    config = yaml.safe_load((ROOT / "cluster.yaml").read_text())
    worker = config["available_node_types"]["cpu_worker"]
    head = config["available_node_types"]["head"]["node_config"]["InstanceType"]
    kind, vcpus, n = worker["node_config"]["InstanceType"], worker["resources"]["CPU"], worker["max_workers"]
    volume = worker["node_config"]["BlockDeviceMappings"][0]["Ebs"]["VolumeSize"]
    core_hours = data["figures"]["estimate_cpu_clock"]["core_hours"]
    best, worst = core_hours / vcpus, core_hours / (vcpus / 2)
    return "\n".join(
        [
            f"- The `paper` study is **{core_hours:,.0f} core-hours** (`benchmarks/results/core_hours.json`, "
            f"measured on a 2-core {data['machine'].get('cpu_model') or 'machine'}, one trial a core; the figure "
            "moves with the CPU it is measured on).",
            f"- A `{kind}` worker runs {vcpus} trials at once on {vcpus} vCPUs, which are {vcpus // 2} physical cores "
            "with two hyperthreads each. If a hyperthread were as fast as a core: "
            f"{core_hours:,.0f} / {vcpus} = **{best:,.0f} worker-hours**; if two trials on one core ran no faster than "
            f"one: {core_hours:,.0f} / {vcpus // 2} = **{worst:,.0f} worker-hours**. The truth is in between "
            "(not measured on EC2).",
            f"- With all {n} workers up, that is {best / n:,.1f} to {worst / n:,.1f} hours of wall time, plus one "
            f"`{head}` head for as long (and the first workers' start, minutes).",
            f"- Cost = worker-hours x the `{kind}` spot price + wall hours x the `{head}` on-demand price + the EBS "
            f"volumes ({volume} GB per node while it runs) + S3 (the dataset is a few MB). "
            "Prices change by region and hour: "
            f"`aws ec2 describe-spot-price-history --instance-types {kind} --product-descriptions Linux/UNIX "
            "--max-items 5`.",
        ]
    )


def cluster_quota() -> str:
    """The EC2 vCPU quotas ``cluster.yaml`` needs at its largest, from its node types, as commands."""
    import yaml

    config = yaml.safe_load((ROOT / "cluster.yaml").read_text())
    nodes = config["available_node_types"]
    spot = {
        "L-34B43A08": ("All Standard (A, C, D, H, I, M, R, T, Z) Spot Instance Requests", "cpu_worker"),
        "L-3819A6DF": ("All G and VT Spot Instance Requests", "gpu_worker"),
    }
    lines = [
        f"- `{code}`, {title}: **{nodes[kind]['max_workers'] * nodes[kind]['resources']['CPU']:,} vCPUs** "
        f"({nodes[kind]['max_workers']} x `{nodes[kind]['node_config']['InstanceType']}`)"
        for code, (title, kind) in spot.items()
    ]
    head = nodes[config["head_node_type"]]["node_config"]["InstanceType"]
    lines.append(f"- `L-1216C47A`, Running On-Demand Standard instances: the `{head}` head's vCPUs, and any others")
    need = nodes["cpu_worker"]["max_workers"] * nodes["cpu_worker"]["resources"]["CPU"]
    lines += [
        "",
        "```bash",
        "aws service-quotas get-service-quota --region us-west-2 --service-code ec2 --quota-code L-34B43A08",
        "aws service-quotas request-service-quota-increase --region us-west-2 --service-code ec2 "
        f"--quota-code L-34B43A08 --desired-value {need}",
        "```",
    ]
    return "\n".join(lines)


def cluster_image() -> str:
    """The image build commands of ``cluster.yaml``'s header (``tests/test_cluster_config.py`` checks them)."""
    header = (ROOT / "cluster.yaml").read_text().split("\ncluster_name:", 1)[0]
    commands = [
        line.lstrip("# ").rstrip()
        for line in header.splitlines()
        if line.lstrip("# ").startswith(("git checkout", "docker build", "docker push"))
    ]
    return "```bash\n" + "\n".join(commands) + "\n```"


def laptop_study() -> str:
    """The ``laptop`` preset's file, as it ships."""
    text = (ROOT / "shaprl_ray" / "study" / "presets" / "laptop.toml").read_text()
    return "```toml\n" + text.strip() + "\n```"


def install() -> str:
    """The install's time and size (``benchmarks/results/install.json``, written by ``benchmarks/bench_install.py``)."""
    data = _results("install")
    if data is None:
        return "Not measured yet: `python benchmarks/bench_install.py`."
    f, m = data["figures"], data["machine"]
    largest = ", ".join(f"{name} {mb:,.0f} MB" for name, mb in f["largest_mb"].items())
    return (
        f"`make .venv/.installed` from nothing took **{f['install_s'] / 60:.1f} min** on a {m['nproc']}-core machine "
        f"(load average {m['loadavg_at_end'][0]:.0f} at the end) with every wheel already on local disk, and the "
        f"venv takes **{f['venv_gb']:.1f} GB** ({largest}; torch {f['torch']}). A fresh machine also downloads "
        "those wheels. Regenerate: `python benchmarks/bench_install.py`."
    )


def laptop_pilot() -> str:
    """``analysis/results/laptop_pilot.md`` (by ``analysis/laptop_pilot.py report``), title dropped, headings down."""
    path = ANALYSIS_RESULTS / "laptop_pilot.md"
    if not path.is_file():
        return "Not run yet: `python analysis/laptop_pilot.py run --out OUT`, then `... report --out OUT`."
    body = path.read_text().split("\n", 1)[1].strip()
    return re.sub(r"^(#+) ", r"#\1 ", body, flags=re.M)


def backend_equivalence() -> str:
    """``analysis/results/backend_equivalence.md`` (``analysis/backend_equivalence.py report``), untitled."""
    path = ROOT / "analysis" / "results" / "backend_equivalence.md"
    if not path.is_file():
        return "Not measured yet (`python analysis/backend_equivalence.py run`, then `collect` and `report`)."
    return path.read_text().split("\n", 1)[1].strip()


def twin_pilot() -> str:
    """``analysis/results/twin_pilot.md`` (``analysis/twin_pilot.py report``), its title dropped, headings down."""
    path = ROOT / "analysis" / "results" / "twin_pilot.md"
    if not path.is_file():
        return twin_pilot_progress(ROOT / "analysis" / "data" / "twin-pilot")
    body = path.read_text().split("\n", 1)[1].strip()
    return re.sub(r"^(#+) ", r"#\1 ", body, flags=re.M)


def twin_pilot_progress(data: Path) -> str:
    """How far the unfinished pilot's committed rows go: trials per direction of those planned, and
    the core-hours they took (the final rows' ``cpu_s``)."""
    import pandas as pd

    from shaprl_ray.store.results import PLAN_FILE, read_results

    analyse = "`python analysis/twin_pilot.py collect --run runs/twin-pilot` and `report`"
    if not (data / PLAN_FILE).is_file():
        return f"Not run yet: `shaprl sweep --study twin-pilot --out runs/twin-pilot`, then {analyse}."
    planned = pd.read_parquet(data / PLAN_FILE).groupby("direction").size()
    rows = read_results(data)
    done = rows[rows["status"] == "ok"].groupby("direction").size()
    per_direction = ", ".join(f"{d} {int(done.get(d, 0))} of {n}" for d, n in planned.items())
    return (
        f"Not analysed yet: the run is unfinished. {int(done.sum())} of {int(planned.sum())} planned trials have "
        f"rows ({per_direction}), committed under `analysis/data/twin-pilot/`; they took "
        f"{rows['cpu_s'].sum() / 3600:.1f} core-hours. It resumes from them (`cp -r analysis/data/twin-pilot "
        f"runs/twin-pilot`, then `shaprl sweep --study twin-pilot --out runs/twin-pilot`) and is analysed when "
        f"complete ({analyse})."
    )


def size_validation() -> str:
    """``analysis/results/size_validation.md`` (``analysis/size_validation.py``), its title dropped, headings down."""
    path = ROOT / "analysis" / "results" / "size_validation.md"
    if not path.is_file():
        return "Not run yet: `python analysis/size_validation.py`."
    body = path.read_text().split("\n", 1)[1].strip()
    return re.sub(r"^(#+) ", r"#\1 ", body, flags=re.M)


def size_benchmark() -> str:
    """``shaprl size``'s time on the published data (``benchmarks/results/size.json``, ``bench_size.py``)."""
    data = _results("size")
    if data is None:
        return "Not measured yet: `python benchmarks/bench_size.py`."
    f, m = data["figures"], data["machine"]
    verdict = "within" if f["under_target"] else "**over**"
    return (
        f"`shaprl size` on the published 9,600 rows with its default options took **{f['ratio_size_to_bare_fit']:.0f} "
        f"bare CatBoost fits** ({f['size_s']:.0f} s on {m['nproc']} cores, load average {m['loadavg_at_start'][0]:.1f} "
        f"at the start; a fit {f['bare_catboost_fit_s']:.2f} s here), {verdict} its 10-minute budget of "
        f"{f['target_ratio']:.0f} (600 s over the idle machine's {f['reference_fit_idle_s']} s fit): "
        f"{f['projected_idle_s']:.0f} s projected on the idle machine. Regenerate: `python benchmarks/bench_size.py`."
        f"\n\n{data['table']}"
    )


#: The tests behind the fault table: every test of the first file, and the named ones of the others.
FAULT_TESTS = {
    "tests/test_data_safety.py": None,
    "tests/test_secrets.py": ("test_credentials_in_an_s3_uri_reach_no_row_command_line_or_tune_path",),
    "tests/test_policy_sensitivity.py": ("test_a_tampered_zip_and_a_foreign_folder_are_not_loaded",),
    "tests/test_study_fuzz.py": None,
}


def faults() -> str:
    """What each fault does now: one row per test of :data:`FAULT_TESTS`, its name as the fault
    and the first line of its docstring as the outcome (the tests are the source, not this table)."""
    import ast

    lines = ["| Fault (the test that causes it) | What happens now |", "|---|---|"]
    for file, names in FAULT_TESTS.items():
        tree = ast.parse((ROOT / file).read_text())
        for node in tree.body:
            if not isinstance(node, ast.FunctionDef) or not node.name.startswith("test_"):
                continue
            if names is not None and node.name not in names:
                continue
            doc = ast.get_docstring(node)
            if not doc:
                raise SystemExit(f"docs/generate.py: {file}::{node.name} has no docstring to state its outcome")
            fault = node.name.removeprefix("test_").replace("_", " ")
            outcome = " ".join(doc.split("\n\n")[0].split())
            lines.append(f"| {_cell(fault[0].upper() + fault[1:])} (`{file}`) | {_cell(outcome)} |")
    return "\n".join(lines)


REGIONS: dict[str, Callable[[], str]] = {
    "schema": schema,
    "study-example": study_example,
    "study-perturbed-hopper": study_file("docs/studies/perturbed-hopper.toml"),
    "study-twin-hopper": study_file("docs/studies/twin-hopper.toml"),
    "study-point-mass": study_file("docs/studies/point-mass.toml"),
    "paper-results": paper_results,
    "twin-speed": include("benchmarks/results/twins.md"),  # benchmarks/bench_twins.py
    "twin-datasheet": include("benchmarks/results/twins_datasheet.md"),  # shaprl twins
    "twin-versions": include("benchmarks/results/twins_versions.md"),  # benchmarks/bench_twin_versions.py
    "benchmarks": benchmarks,
    "overhead-table": results_table("overhead"),
    "concurrency-table": results_table("concurrency"),
    "scheduling-table": results_table("scheduling"),
    "driver-memory-table": results_table("driver_memory"),
    "core-hours-table": results_table("core_hours"),
    "core-hours-summary": core_hours_summary,
    "analysis-breakdown": analysis_breakdown,
    "calibration": calibration,
    "analysis-headline": analysis_headline,
    "image": image,
    "pybullet-gym-ids": pybullet_gym_ids,
    "pybullet-gym-differences": pybullet_gym_differences,
    "reproduction": reproduction,
    "presets": presets,
    "cli": cli,
    "layers": layers,
    "twin-cards": twin_cards,
    "cluster-cost": cluster_cost,
    "cluster-image": cluster_image,
    "cluster-quota": cluster_quota,
    "laptop-study": laptop_study,
    "install": install,
    "laptop-pilot": laptop_pilot,
    "backends": backends,
    "backend-defaults": backend_defaults,
    "backend-equivalence": backend_equivalence,
    "size-validation": size_validation,
    "twin-pilot": twin_pilot,
    "plan-accuracy": plan_accuracy,
    "checkpoint-overhead": checkpoint_overhead,
    "size-benchmark": size_benchmark,
    "faults": faults,
}


def render(text: str) -> tuple[str, list[str]]:
    """``text`` with every generated region and inline value rewritten, and the names of those that changed."""
    changed: list[str] = []

    def replace_value(match: re.Match[str]) -> str:
        body = value(match["source"], match["format"])
        if body != match["body"]:
            changed.append(f"value {match['source']}")
        return f"{match.group(1)}{body}{match.group(5)}"

    text = VALUE.sub(replace_value, text)

    def replace(match: re.Match[str]) -> str:
        name = match["name"]
        if name not in REGIONS:
            raise SystemExit(f"docs/generate.py: unknown generated region {name!r}; known: {', '.join(REGIONS)}")
        body = REGIONS[name]().rstrip("\n") + "\n"
        if body != match["body"]:
            changed.append(name)
        return f"{match.group(1)}{body}{match.group(4)}"

    return MARKER.sub(replace, text), changed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 if a region is stale")
    args = parser.parse_args(argv)
    stale, typed = [], []
    for path in DOCUMENTS:
        text = path.read_text()
        new, changed = render(text)
        stale += [f"{path.relative_to(ROOT)}: {name}" for name in changed]
        if changed and not args.check:
            path.write_text(new)
        if path in FIGURE_PAGES:
            typed += [f"{path.relative_to(ROOT)} {where}" for where in typed_figures(text)]
    if typed:
        print(
            "figures typed by hand (make each an inline value or a generated region): " + "; ".join(typed),
            file=sys.stderr,
        )
    if args.check and stale:
        print("stale generated regions (run `python docs/generate.py`): " + ", ".join(stale), file=sys.stderr)
    return 1 if typed or (args.check and stale) else 0


if __name__ == "__main__":
    sys.exit(main())
