"""Bullet's solver choice and the substep count of the twins: fidelity against speed, in one run.

For each task and each variant of the twin (all else at the task's twin settings, in its declaration):

* free-motion error: the relative error of the joint accelerations against MuJoCo's ``qacc``
  (``datasheet.free_motion_error``); exact M + A gives ~1e-13;
* limit error: the relative shortfall of the push-back from a joint limit in the step after it is
  crossed (``datasheet.limit_response_error``); 0 for a converged solve;
* divergence from MuJoCo: median over start states of max |Δqpos| after 20 steps (m or rad), in
  contact and in the air (``datasheet.divergence``), and of max |Δqvel| after 1 step in contact;
* divergence from a converged reference: the same, against the twin with the same substeps and
  hold solved by sequential impulse with 200 iterations and 20 inner iterations (converged: see
  the free-motion and limit columns), so it measures the solver alone;
* peak joint speed: 99th percentile and max |qvel| under random actions;
* speed: CPU microseconds per environment step under random actions (``time.process_time``, so
  that other processes on a shared machine stay out of it), and MuJoCo's in the same run;
* the limit placement: each task's default, and its limits on the other side of its gears
  (``rotor_limits``);
* limit error is measured against the default's target (ERP = h / 0.02 s): for "Bullet's default
  ERP" it shows how much slower that recovers, not a solver error.

Writes ``benchmarks/results/twins_solvers.json`` and ``.md`` (with ``--merge``, the tasks measured
replace theirs in the results already there, which must have the same settings). Usage::

    nice -n 10 python benchmarks/bench_twin_solvers.py [--states 10] [--steps 2000] [--tasks ...] [--merge]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import shaprl_ray.envs as envs
from shaprl_ray.envs import datasheet
from shaprl_ray.envs.bullet import pybullet
from shaprl_ray.envs.twin import TWIN_VERSION
from shaprl_ray.tasks import get_task
from shaprl_ray.vocab import TASKS

DANTZIG = pybullet.CONSTRAINT_SOLVER_LCP_DANTZIG
REFERENCE: dict[str, Any] = {"engine_parameters": {"numSolverIterations": 200, "numNonContactInnerIterations": 20}}
BULLET_DEFAULT_ERP = {"erp": 0.2, "contactERP": 0.08, "frictionERP": 0.2}


def solver_variants(task: str) -> dict[str, dict[str, Any]]:
    """The default (SI, 20 iterations; inner iterations and limit placement per task) and single changes to it."""
    on_rotors = get_task(task).twin.rotor_limits
    return {
        "default": {},
        f"limits on the {'links' if on_rotors else 'rotors'}": {"rotor_limits": not on_rotors},
        **{f"{k} inner": {"engine_parameters": {"numNonContactInnerIterations": k}} for k in (1, 2, 4, 8)},
        "1 inner, residual 1e-7 (PyBullet's)": {
            "engine_parameters": {"numNonContactInnerIterations": 1, "solverResidualThreshold": 1e-7}
        },
        "10 iterations": {"engine_parameters": {"numSolverIterations": 10}},
        "50 iterations": {"engine_parameters": {"numSolverIterations": 50}},
        "Dantzig": {"engine_parameters": {"constraintSolverType": DANTZIG}},
        "Bullet's default ERP": {"engine_parameters": BULLET_DEFAULT_ERP},
        "cone friction": {"engine_parameters": {"enableConeFriction": 1}},
    }


def substep_variants(task: str) -> dict[str, dict[str, Any]]:
    """Substeps 1, 2, 4 with the task's hold rule (per MuJoCo step with springs, else per env step),
    and hold 1 (damping and springs every PyBullet step) at the default and at 2 substeps."""
    spec = get_task(task)
    substeps, hold = spec.twin.substeps, spec.twin.hold
    per_env_step = hold > substeps
    frame_skip = spec.frame_skip
    variants = [(s, s * frame_skip if per_env_step else s) for s in (1, 2, 4)] + [(substeps, 1), (2, 1)]
    out = {}
    for s, h in dict.fromkeys(variants):
        out[f"substeps {s}, hold {h}" + (" (default)" if (s, h) == (substeps, hold) else "")] = {
            "substeps": s,
            "hold": h,
        }
    return out


def us_per_step(task: str, engine: str, steps: int, **twin: Any) -> float:
    env = envs.make_env(task, engine, **twin)
    space = env.action_space
    assert isinstance(space, gym.spaces.Box)
    rng = np.random.default_rng(0)
    actions = rng.uniform(space.low, space.high, (steps, *space.shape)).astype(np.float32)
    env.reset(seed=0)
    start = time.process_time()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    elapsed = time.process_time() - start
    env.close()
    return 1e6 * elapsed / steps


def measure(
    task: str,
    twin: dict[str, Any],
    states: dict[str, list],
    mujoco: dict[str, Any],
    steps: int,
    references: dict[tuple, dict[str, Any]],
) -> dict[str, Any]:
    """One variant; ``references`` caches the converged solve's rollouts per (substeps, hold)."""
    start = time.perf_counter()
    row: dict[str, Any] = {
        "twin": twin,
        "free_motion_error": datasheet.twin_free_motion_error(task, **twin),
        "limit_response_error": datasheet.limit_response_error(task, **twin),
    }
    runs = {regime: datasheet.rollouts(task, s, **twin) for regime, s in states.items()}
    stepping = {k: twin[k] for k in ("substeps", "hold") if k in twin}
    key = tuple(sorted(stepping.items()))
    if key not in references:
        references[key] = {regime: datasheet.rollouts(task, s, **REFERENCE, **stepping) for regime, s in states.items()}
    row["mujoco"] = {regime: datasheet.compare(mujoco[regime], run) for regime, run in runs.items()}
    row["reference"] = {regime: datasheet.compare(references[key][regime], run) for regime, run in runs.items()}
    row["peak_velocity"] = datasheet.peak_velocities(task, "pybullet", steps, **twin)
    row["us_per_step"] = us_per_step(task, "pybullet", steps, **twin)
    row["seconds"] = round(time.perf_counter() - start, 1)
    return row


def _table(task: str, result: dict[str, Any], kind: str) -> list[str]:
    mj = result["mujoco_us_per_step"]
    lines = [
        f"| {task}: {kind} | free-motion error | limit error | Δqpos@20 contact | Δqpos@20 air | Δqvel@1 contact | "
        "Δqpos@20 vs reference | peak p99 / max | µs per step | twin / MuJoCo |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for label, row in result[kind].items():
        contact = row["mujoco"].get("contact", row["mujoco"]["air"])
        reference = row["reference"].get("contact", row["reference"]["air"])
        p = row["peak_velocity"]
        lines.append(
            f"| {label} | {row['free_motion_error']:.1e} | {row['limit_response_error']:.3f} | "
            f"{contact['20']['qpos']:.3f} | {row['mujoco']['air']['20']['qpos']:.3f} | {contact['1']['qvel']:.3f} | "
            f"{reference['20']['qpos']:.3f} | "
            f"{p['p99']:.1f} / {p['max']:.1f} | {row['us_per_step']:.0f} | {mj / row['us_per_step']:.2f} |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--states", type=int, default=10, help="start states per regime")
    parser.add_argument("--steps", type=int, default=2000, help="random-action steps for peaks and speed")
    parser.add_argument("--merge", action="store_true", help="keep the other tasks of the results measured alike")
    args = parser.parse_args()
    start = time.perf_counter()
    results: dict[str, Any] = {
        "twin_version": TWIN_VERSION,
        "reference": REFERENCE,
        "states": args.states,
        "steps": args.steps,
        "tasks": {},
    }
    out = Path(__file__).parent / "results"
    earlier = _earlier(out / "twins_solvers.json", results) if args.merge else None
    for task in args.tasks:
        states = datasheet.start_states(task, args.states)
        mujoco = {regime: datasheet.rollouts(task, s, "mujoco") for regime, s in states.items()}
        references: dict[tuple, dict[str, Any]] = {}
        mj_peak = datasheet.peak_velocities(task, "mujoco", args.steps)
        result: dict[str, Any] = {
            "mujoco_peak_velocity": mj_peak,
            "mujoco_us_per_step": us_per_step(task, "mujoco", args.steps),
            "solvers": {},
            "substeps": {},
        }
        for kind, variants in (("solvers", solver_variants(task)), ("substeps", substep_variants(task))):
            for label, twin in variants.items():
                result[kind][label] = measure(task, twin, states, mujoco, args.steps, references)
                print(
                    task,
                    kind,
                    label,
                    json.dumps({k: v for k, v in result[kind][label].items() if k != "twin"}),
                    flush=True,
                )
        results["tasks"][task] = result
    results["seconds"] = round(time.perf_counter() - start, 1)
    if earlier is not None:
        kept = earlier["tasks"]
        results["tasks"] = {t: results["tasks"].get(t) or kept[t] for t in TASKS if t in results["tasks"] or t in kept}
        results["kept"] = {"tasks": [t for t in kept if t not in args.tasks], "seconds": earlier["seconds"]}
    (out / "twins_solvers.json").write_text(json.dumps(results, indent=1) + "\n")
    lines = [
        f"Twin version {TWIN_VERSION}; {args.states} start states per regime, {args.steps} random steps; "
        f"reference: SI with 200 iterations, 20 inner; {results['seconds']:.0f} s"
        + (
            f" ({', '.join(results['kept']['tasks'])} kept from a run of {results['kept']['seconds']:.0f} s)"
            if "kept" in results
            else ""
        )
        + ". Regenerate: `nice -n 10 python benchmarks/bench_twin_solvers.py`.",
        "",
    ]
    for task, result in results["tasks"].items():
        p = result["mujoco_peak_velocity"]
        lines.append(
            f"**{task}**: MuJoCo {result['mujoco_us_per_step']:.0f} µs per step, peak joint speed p99 / max "
            f"{p['p99']:.1f} / {p['max']:.1f}."
        )
        lines.append("")
        for kind in ("solvers", "substeps"):
            lines += [*_table(task, result, kind), ""]
    (out / "twins_solvers.md").write_text("\n".join(lines))
    print("\n".join(lines))


def _earlier(path: Path, results: dict[str, Any]) -> dict[str, Any]:
    """The results at ``path`` that ``--merge`` adds to; exits unless they were measured alike."""
    settings = ("twin_version", "reference", "states", "steps")
    old = json.loads(path.read_text()) if path.is_file() else {}
    if not old or any(old[k] != results[k] for k in settings):
        raise SystemExit(f"--merge: {path} is missing or was measured with another {', '.join(settings)}")
    return old


if __name__ == "__main__":
    main()
