"""The twins' datasheet written out: ``shaprl twins`` measures it and writes JSON and Markdown.

:func:`run` (its arguments are the CLI's) measures :func:`~shaprl_ray.envs.datasheet.datasheet`
and writes ``twins_datasheet.json`` and ``twins_datasheet.md`` (:func:`markdown`, the tables the
docs include); ``--fast`` uses a few hundred steps for a smoke test; ``--merge`` measures only
``--tasks`` and keeps the other tasks of the sheet already there, which must have been measured
alike (twin version, budget, seed, libraries).
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from shaprl_ray.common import markdown_table
from shaprl_ray.envs.datasheet import FAST, FULL, Budget, datasheet
from shaprl_ray.envs.twin import TWIN_VERSION
from shaprl_ray.errors import ShaprlError, check_name
from shaprl_ray.vocab import ENGINES, TASKS


def _fmt(x: float | None, digits: int = 3) -> str:
    return "—" if x is None else f"{x:.{digits}g}"


def _interval(cell: float | dict[str, Any] | None) -> str:
    """A transfer cell: the mean [95% interval] over seeds; a sheet measured with one seed has a number."""
    if cell is None:
        return "—"
    if not isinstance(cell, dict):
        return f"{cell:.1f} (one seed)"
    if cell["low"] is None:
        return f"{cell['mean']:.1f} (one seed)"
    return f"{cell['mean']:.0f} [{cell['low']:.0f}, {cell['high']:.0f}]"


def markdown(sheet: dict[str, Any]) -> str:
    """The datasheet's tables in Markdown."""
    b = sheet["budget"]
    lines = [
        f"Twin version {sheet['twin_version']}; {b['start_states']} start states per regime, "
        f"{b['fall_seeds']} fall seeds, {b['peak_steps']:,} random steps for peaks, PPO {b['ppo_steps']:,} steps per "
        f"engine, {b['episodes']} evaluation episodes; {sheet['seconds']:.0f} s. Regenerate: `{sheet['command']}`.",
        "",
        "Divergence from MuJoCo from the same states under the same random actions, median over start states of the "
        "largest difference of any coordinate (qpos: m or rad; qvel: m/s or rad/s) after 1 and 20 steps. Free-motion: "
        "relative error of the joint accelerations against MuJoCo's. For scale, the last column is MuJoCo against "
        "itself with its other integrator (RK4 for Euler and back).",
        "",
        "| task | free-motion | air Δqvel @1 | air Δqpos @20 | contact Δqvel @1 | contact Δqpos @20 | "
        "MuJoCo other integrator Δqpos @20 |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for task, t in sheet["tasks"].items():
        d, other = t["divergence"], t["mujoco_other_integrator"]
        contact = d.get("contact")
        regime = "contact" if contact else "air"
        lines.append(
            f"| {task} | {t['free_motion_error']:.0e} | {_fmt(d['air']['1']['qvel'])} | "
            f"{_fmt(d['air']['20']['qpos'])} | "
            f"{_fmt(contact and contact['1']['qvel'])} | {_fmt(contact and contact['20']['qpos'])} | "
            f"{_fmt(other[regime]['20']['qpos'])} ({regime}) |"
        )
    lines += [
        "",
        "Zero-action episode length (steps, mean over seeds) and peak joint speed under random actions "
        "(rad/s, max / 99th percentile over the robot's joints):",
        "",
        "| task | fall MuJoCo | fall twin | peak MuJoCo | peak twin |",
        "|---|---:|---:|---:|---:|",
    ]
    for task, t in sheet["tasks"].items():
        f, pk = t["fall_time"], t["peak_velocity"]
        fall = {e: None if f[e] is None else float(np.mean(f[e])) for e in ENGINES}
        lines.append(
            f"| {task} | {_fmt(fall['mujoco'], 4)} | {_fmt(fall['pybullet'], 4)} | "
            f"{pk['mujoco']['max']:.1f} / {pk['mujoco']['p99']:.1f} | "
            f"{pk['pybullet']['max']:.1f} / {pk['pybullet']['p99']:.1f} |"
        )
    if all("transfer" in t for t in sheet["tasks"].values()):
        seeds = b.get("transfer_seeds", 1)
        lines += [
            "",
            f"Mean return of PPO (Stable-Baselines3 defaults, {seeds} training seed{'s' if seeds > 1 else ''} from "
            f"{sheet['seed']}) trained {b['ppo_steps']:,} steps in one engine, evaluated deterministically in each "
            f"({b['episodes']} episodes): the mean over seeds and its 95% t interval; the gap is the return where "
            "trained minus the return in the other engine, seed by seed.",
            "",
        ]
        rows = []
        for task, t in sheet["tasks"].items():
            r = t["transfer"]
            mj, pb = r["mujoco"], r["pybullet"]
            cells = [mj["mujoco"], mj["pybullet"], mj.get("gap"), pb["pybullet"], pb["mujoco"], pb.get("gap")]
            rows.append([task, *(_interval(c) for c in cells)])
        header = ["task", "MuJoCo → MuJoCo", "MuJoCo → twin", "gap mj2pb", "twin → twin", "twin → MuJoCo", "gap pb2mj"]
        lines.append(markdown_table(header, rows))
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    """Measure the datasheet and write it; bad input raises :class:`~shaprl_ray.errors.ShaprlError`
    before anything runs or is written."""
    for task in args.tasks:
        check_name("task", task, TASKS)
    if args.ppo_steps is None:
        args.ppo_steps = FULL.ppo_steps
    if args.ppo_steps < 1:
        raise ShaprlError(f"--ppo-steps must be positive, not {args.ppo_steps}")
    if args.workers < 1:
        raise ShaprlError(f"--workers must be positive, not {args.workers}")
    budget = FAST if args.fast else Budget(ppo_steps=args.ppo_steps)
    out = Path(args.out)
    kept = _kept_tasks(out / "twins_datasheet.json", budget, args.seed) if args.merge else {}
    command = (
        "shaprl twins"
        + (" --fast" if args.fast else "")
        + (f" --ppo-steps {args.ppo_steps}" if args.ppo_steps != FULL.ppo_steps and not args.fast else "")
    )
    sheet = datasheet(list(args.tasks), budget, args.seed, command, workers=args.workers)
    if kept:
        sheet["tasks"] = {t: sheet["tasks"].get(t) or kept[t] for t in TASKS if t in sheet["tasks"] or t in kept}
        sheet["seconds"] = round(sum(t["seconds"] for t in sheet["tasks"].values()), 1)
    out.mkdir(parents=True, exist_ok=True)
    for name, text in (
        ("twins_datasheet.json", json.dumps(sheet, indent=1) + "\n"),
        ("twins_datasheet.md", markdown(sheet)),
    ):
        tmp = out / f".{name}.tmp"
        tmp.write_text(text)
        os.replace(tmp, out / name)  # a reader never sees half a file
    print(markdown(sheet))
    print(f"written to {out / 'twins_datasheet.json'} and {out / 'twins_datasheet.md'}")
    return 0


def _kept_tasks(path: Path, budget: Budget, seed: int) -> dict[str, Any]:
    """The tasks of the sheet at ``path`` that ``--merge`` keeps; refused unless it was measured alike."""
    from shaprl_ray.common import library_versions

    old = json.loads(path.read_text()) if path.is_file() else {}
    now = library_versions()
    if (
        not old
        or (old["twin_version"], old["budget"], old["seed"]) != (TWIN_VERSION, budget.__dict__, seed)
        or any(now.get(name) != version for name, version in old["versions"].items())
    ):
        raise ShaprlError(f"--merge: {path} is missing or measured another twin version, budget, seed or libraries")
    return old["tasks"]
