"""Regenerate the generated regions of the README and the docs from their sources.

    python docs/generate.py            # rewrite the regions in place
    python docs/generate.py --check    # exit 1, naming the stale regions, if any differs

A generated region is written between two markers, and only the text between them is replaced::

    <!-- generated: schema -->
    ...
    <!-- end: schema -->

Every table of figures in the docs comes from a results file that a script in the repository
writes (``analysis/paper_published.py``, ``benchmarks/bench_*.py``); :data:`REGIONS` names the
source of each region. ``tests/test_docs.py`` fails when a region is stale.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
MARKER = re.compile(r"(<!-- generated: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- end: (?P=name) -->)", re.S)


def _results(name: str) -> dict[str, Any] | None:
    path = RESULTS / f"{name}.json"
    return json.loads(path.read_text()) if path.is_file() else None


def schema() -> str:
    """The results dataset's columns (``shaprl_ray.store.schema.COLUMNS``)."""
    from shaprl_ray.store.schema import schema_markdown

    return schema_markdown()


def study_example() -> str:
    """The example study file of :mod:`shaprl_ray.study.study`'s docstring (the one place it is written)."""
    import shaprl_ray.study.study as study

    example = (study.__doc__ or "").split("::\n\n", 1)[1].split("\n\nTables merge", 1)[0]
    return "```toml\n" + textwrap.dedent(example).strip("\n") + "\n```"


def paper_results() -> str:
    """``analysis/paper_published.md`` (written by ``analysis/paper_published.py``), one heading level down."""
    text = (ROOT / "analysis" / "paper_published.md").read_text()
    body = text.split("\n", 1)[1].strip()  # its title is the README section's own heading
    return re.sub(r"^(#+) ", r"#\1 ", body, flags=re.M)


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
    cells = "; ".join(f"{r['growth_kib_per_trial']:.1f} KiB a trial in Tuner runs of {r['chunk']:,}" for r in runs)
    return ["driver memory over a long sweep", "flat", cells, "`python benchmarks/bench_driver_memory.py`"]


def _analysis(d: dict[str, Any]) -> list[str]:
    f = d["figures"]
    return [
        f"whole analysis of the {f['rows']:,} published rows, report included",
        f"< {f['target_s']:.0f} s",
        f"**{f['analysis_s']:.1f} s** ({f['ratio_analysis_to_bare_fit']:.0f}x one bare CatBoost fit of the same "
        f"data, {f['bare_catboost_fit_s']:.2f} s)",
        "`python benchmarks/bench_analysis.py`",
    ]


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


def _image(d: dict[str, Any]) -> list[str]:
    f = d["figures"]
    return [
        "the image (`docker/Dockerfile`), built and run for real",
        "-",
        f"{f['size_gb']:.2f} GB; built in {f['build_s'] / 60:.1f} min, the main job in it {f['demo_s'] / 60:.1f} min, "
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
        f"pybullet); the base took {f['base_s']:.0f} s, the build {f['build_s']:.0f} s, the main job in the image "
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


BENCHMARKS: dict[str, Callable[[dict[str, Any]], list[str]]] = {
    "overhead": _overhead,
    "concurrency": _concurrency,
    "scheduling": _scheduling,
    "driver_memory": _driver_memory,
    "analysis": _analysis,
    "core_hours": _core_hours,
    "twins": _twins,
    "image": _image,
}


def benchmarks() -> str:
    """One row per benchmark from its ``benchmarks/results/<name>.json``."""
    lines = ["| question | target | measured | command |", "|---|---|---|---|"]
    for name, row in BENCHMARKS.items():
        data = _results(name)
        if data is not None:
            lines.append("| " + " | ".join(row(data)) + " |")
    return "\n".join(lines)


def pybullet_gym_ids() -> str:
    """The paper's four PyBullet environments: this project's ids beside pybullet-gym's own."""
    from shaprl_ray.envs.pybullet_gym import ENVIRONMENTS, PYBULLET_GYM_COMMIT

    lines = [
        f"| task | gymnasium id (testbed `pybullet-gym`) | pybullet-gym's id (commit {PYBULLET_GYM_COMMIT[:7]}) "
        "| twin (testbed `twin`) |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {task} | `{ours}` | `{theirs}` | `shaprl/{task}PyBullet-v5` |"
        for task, (ours, theirs, _) in ENVIRONMENTS.items()
    ]
    return "\n".join(lines)


def pybullet_gym_differences() -> str:
    """How the paper's PyBullet environments differ from gymnasium v5 (``differences_markdown()``)."""
    from shaprl_ray.envs.pybullet_gym import differences_markdown

    return differences_markdown()


def reproduction() -> str:
    """``analysis/reproduction.md`` (written by ``analysis/reproduction_compare.py``), its title dropped."""
    path = ROOT / "analysis" / "reproduction.md"
    if not path.is_file():
        return "Not run yet: `python analysis/reproduction_run.py`, then `python analysis/reproduction_compare.py`."
    return path.read_text().split("\n", 1)[1].strip()


REGIONS: dict[str, Callable[[], str]] = {
    "schema": schema,
    "study-example": study_example,
    "paper-results": paper_results,
    "twin-speed": include("benchmarks/results/twins.md"),  # benchmarks/bench_twins.py
    "twin-datasheet": include("benchmarks/results/twins_datasheet.md"),  # shaprl twins
    "twin-versions": include("benchmarks/results/twins_versions.md"),  # benchmarks/bench_twin_versions.py
    "benchmarks": benchmarks,
    "image": image,
    "pybullet-gym-ids": pybullet_gym_ids,
    "pybullet-gym-differences": pybullet_gym_differences,
    "reproduction": reproduction,
}


def render(text: str) -> tuple[str, list[str]]:
    """``text`` with every generated region rewritten, and the names of those that changed."""
    changed: list[str] = []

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
    stale = []
    for path in DOCUMENTS:
        text = path.read_text()
        new, changed = render(text)
        stale += [f"{path.relative_to(ROOT)}: {name}" for name in changed]
        if changed and not args.check:
            path.write_text(new)
    if args.check and stale:
        print("stale generated regions (run `python docs/generate.py`): " + ", ".join(stale), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
