"""The twins before and after a version change, measured the same way in one run.

Each version runs in its own Python process with its own source tree first on the path (the
current tree, and ``--old``, a checkout of an older commit), through the environments' public API
only (``make_env``, ``set_state``, ``state``), so any twin version can be measured:

* divergence from MuJoCo: from MuJoCo's own states of random-action episodes (on the floor), and
  the same lifted clear of it ("air"), under the same random actions: the median of the largest
  |Δqpos| (m or rad) after 20 steps and |Δqvel| after 1 step;
* zero-action episode length (mean over seeds);
* peak joint speed under random actions (max and 99th percentile over the robot's joints);
* gymnasium's ``check_env``;
* environment steps per CPU second (``time.process_time``) against MuJoCo's in the same process.

Usage (v1 is commit 5c788a5)::

    git worktree add --detach /tmp/twin-v1 5c788a5
    nice -n 10 python benchmarks/bench_twin_versions.py --old /tmp/twin-v1

Writes ``benchmarks/results/twins_versions.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from shaprl_ray.vocab import ENGINES

ROOT = Path(__file__).resolve().parents[1]
_PLANAR_ROOT = 3


def _state(env: Any) -> tuple[np.ndarray, np.ndarray]:
    return (env.data.qpos.copy(), env.data.qvel.copy()) if hasattr(env, "data") else env.state()


def _joints(task: str, qvel: np.ndarray) -> np.ndarray:
    return qvel[0 if task == "InvertedPendulum" else _PLANAR_ROOT :]


def _start_states(envs: Any, task: str, n: int) -> dict[str, list]:
    env = envs.make_env(task, "mujoco").unwrapped
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    states: list[tuple[np.ndarray, np.ndarray]] = []
    t = 0
    while len(states) < n:
        _, _, terminated, _, _ = env.step(rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32))
        t += 1
        if terminated or t % 50 == 0:
            env.reset(seed=int(rng.integers(2**31)))
        elif t % 7 == 0 and (env.data.ncon > 0 or task == "InvertedPendulum"):
            states.append(_state(env))
    if task == "InvertedPendulum":
        return {"air": states}
    lift = 1.0 + 0.5 * 9.81 * (20 * env.dt) ** 2
    return {"contact": states, "air": [(q + lift * (np.arange(len(q)) == 1), v) for q, v in states]}


def _divergence(envs: Any, task: str, states: list) -> dict[str, float]:
    mj, pb = envs.make_env(task, "mujoco").unwrapped, envs.make_env(task, "pybullet").unwrapped
    rng = np.random.default_rng(1)
    dq20, dv1 = [], []
    for qpos, qvel in states:
        actions = rng.uniform(mj.action_space.low, mj.action_space.high, (20, *mj.action_space.shape)).astype(
            np.float32
        )
        mj.set_state(qpos, qvel)
        pb.set_state(qpos, qvel)
        for t, action in enumerate(actions, start=1):
            mj.step(action)
            pb.step(action)
            (mq, mv), (pq, pv) = _state(mj), _state(pb)
            if t == 1:
                dv1.append(np.max(np.abs(pv - mv)))
            if t == 20:
                dq20.append(np.max(np.abs(pq - mq)))
    return {"qpos_20": float(np.median(dq20)), "qvel_1": float(np.median(dv1))}


def _fall(envs: Any, task: str, engine: str, seeds: int) -> float | None:
    if task == "HalfCheetah":
        return None
    env = envs.make_env(task, engine)
    lengths = []
    for seed in range(seeds):
        env.reset(seed=seed)
        length = 1000
        for t in range(1, 1001):
            _, _, terminated, truncated, _ = env.step(np.zeros(env.action_space.shape, np.float32))
            if terminated or truncated:
                length = t
                break
        lengths.append(length)
    return float(np.mean(lengths))


def _peaks(envs: Any, task: str, engine: str, steps: int) -> dict[str, Any]:
    env = envs.make_env(task, engine)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    speeds = []
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(
            rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
        )
        speeds.append(np.abs(_joints(task, _state(env.unwrapped)[1])))
        if terminated or truncated:
            env.reset()
    s = np.array(speeds)
    return {
        "max": float(s.max()),
        "p99": float(np.percentile(s, 99, axis=0).max()),
        "per_joint_max": s.max(axis=0).round(1).tolist(),
    }


def _check_env(envs: Any, task: str) -> str:
    from gymnasium.utils.env_checker import check_env

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            check_env(envs.make_env(task, "pybullet").unwrapped, skip_render_check=True)
    except AssertionError as error:
        return f"fails: {error}"
    return "passes"


def _rate(envs: Any, task: str, engine: str, steps: int) -> float:
    env = envs.make_env(task, engine)
    rng = np.random.default_rng(0)
    actions = rng.uniform(env.action_space.low, env.action_space.high, (steps, *env.action_space.shape)).astype(
        np.float32
    )
    env.reset(seed=0)
    start = time.process_time()
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return steps / (time.process_time() - start)


def measure(states: int, steps: int, seeds: int) -> dict[str, Any]:
    """Everything of the module docstring, for the twin version first on ``sys.path``."""
    import shaprl_ray.envs as envs

    out: dict[str, Any] = {"source": str(Path(envs.__file__).resolve().parents[2]), "tasks": {}}
    for task in envs.TASKS:
        start = _start_states(envs, task, states)
        rates = {e: max(_rate(envs, task, e, steps) for _ in range(3)) for e in ENGINES}
        out["tasks"][task] = {
            "divergence": {regime: _divergence(envs, task, s) for regime, s in start.items()},
            "fall": {e: _fall(envs, task, e, seeds) for e in ENGINES},
            "peak": {e: _peaks(envs, task, e, steps) for e in ENGINES},
            "check_env": _check_env(envs, task),
            "steps_per_s": rates,
            "ratio": rates["pybullet"] / rates["mujoco"],
        }
    return out


def _run(source: Path, args: argparse.Namespace) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=str(source))
    argv = [
        sys.executable,
        str(Path(__file__).resolve()),
        "--measure",
        "--states",
        str(args.states),
        "--steps",
        str(args.steps),
        "--seeds",
        str(args.seeds),
    ]
    done = subprocess.run(argv, env=env, cwd=source, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def _cell(x: float | None, fmt: str = "{:.3f}") -> str:
    return "—" if x is None else fmt.format(x)


def markdown(result: dict[str, Any]) -> str:
    old, new = result["old_label"], result["new_label"]
    a, b = result[old]["tasks"], result[new]["tasks"]
    lines = [
        f"Twin {old} (`{result['old_commit']}`) against {new}, measured by one run of "
        f"`benchmarks/bench_twin_versions.py` ({result['states']} start states per regime, {result['steps']} random "
        f"steps, {result['seeds']} fall seeds; {result['seconds']:.0f} s). MuJoCo's figures are the same for both.",
        "",
        f"| task | Δqpos@20 contact {old} → {new} | Δqpos@20 air | Δqvel@1 contact | fall MuJoCo | "
        f"fall {old} → {new} | peak MuJoCo max / p99 | peak {old} → {new} | check_env {old} → {new} | "
        f"twin / MuJoCo {old} → {new} |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|---:|",
    ]
    for task in [t for t in b if t in a]:  # a task the older version lacks has nothing to compare
        x, y = a[task], b[task]
        dx, dy = x["divergence"], y["divergence"]
        contact = "contact" in dy
        row = [
            f"{_cell(dx['contact']['qpos_20'])} → {_cell(dy['contact']['qpos_20'])}" if contact else "—",
            f"{_cell(dx['air']['qpos_20'])} → {_cell(dy['air']['qpos_20'])}",
            f"{_cell(dx['contact']['qvel_1'])} → {_cell(dy['contact']['qvel_1'])}" if contact else "—",
            _cell(y["fall"]["mujoco"], "{:.1f}"),
            f"{_cell(x['fall']['pybullet'], '{:.1f}')} → {_cell(y['fall']['pybullet'], '{:.1f}')}",
            f"{y['peak']['mujoco']['max']:.1f} / {y['peak']['mujoco']['p99']:.1f}",
            f"{x['peak']['pybullet']['max']:.1f} / {x['peak']['pybullet']['p99']:.1f} → "
            f"{y['peak']['pybullet']['max']:.1f} / {y['peak']['pybullet']['p99']:.1f}",
            f"{x['check_env'].split(':')[0]} → {y['check_env'].split(':')[0]}",
            f"{x['ratio']:.2f} → {y['ratio']:.2f}",
        ]
        lines.append(f"| {task} | " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old", type=Path, help="source tree of the older twin version")
    parser.add_argument("--old-label", default="v1")
    parser.add_argument("--states", type=int, default=10)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure:
        print(json.dumps(measure(args.states, args.steps, args.seeds)))
        return
    if args.old is None or not (args.old / "shaprl_ray" / "envs").is_dir():
        parser.error(
            f"--old must be a source tree of shaprl-ray (git worktree add --detach DIR 5c788a5), not {args.old}"
        )
    from shaprl_ray.envs.twin import TWIN_VERSION

    start = time.perf_counter()
    new_label = f"v{TWIN_VERSION}"
    commit = subprocess.run(
        ["git", "-C", str(args.old), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    result = {
        "old_label": args.old_label,
        "new_label": new_label,
        "old_commit": commit,
        "states": args.states,
        "steps": args.steps,
        "seeds": args.seeds,
        args.old_label: _run(args.old.resolve(), args),
        new_label: _run(ROOT, args),
    }
    result["seconds"] = round(time.perf_counter() - start, 1)
    out = ROOT / "benchmarks" / "results"
    (out / "twins_versions.json").write_text(json.dumps(result, indent=1) + "\n")
    (out / "twins_versions.md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
