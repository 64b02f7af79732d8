"""The twin's datasheet: how closely each PyBullet twin follows its MuJoCo task, measured.

Per task, for the twin of version :data:`~shaprl_ray.envs.twin.TWIN_VERSION`:

* **free-motion error**: the relative error of the twin's joint accelerations against MuJoCo's
  ``qacc`` at random states in the air (:func:`free_motion_error`; exact physics gives ~1e-13);
* **divergence**: from the same states, under the same random actions, the largest difference of
  any generalized coordinate (m or rad) and velocity (m/s or rad/s) between the twin and MuJoCo
  after 1 and 20 environment steps; median over start states. "contact" states are MuJoCo's own
  states of a random-action episode with the robot on the floor; "air" states are the same lifted
  so high that the robot cannot reach the floor within 20 steps (InvertedPendulum has no floor:
  its random-episode states are "air"). For scale: MuJoCo against itself with its other
  integrator, from the same states (:func:`other_integrator`).
* **fall time**: episode length under zero action (mean over seeds; HalfCheetah never ends).
* **peak joint velocity**: the largest and the 99th-percentile |qvel| of the robot's joints (the
  planar root excluded) under random actions, per engine.
* **transfer**: the mean return of a PPO policy (Stable-Baselines3 defaults) trained in each engine,
  evaluated deterministically in both, for ``transfer_seeds`` training seeds: per cell the seeds'
  returns, their mean and its 95% t interval, and the gap (return where trained minus return in the
  other engine) with its interval over the same seeds (:func:`seed_interval`).

:func:`datasheet` measures them all; ``shaprl twins`` (:mod:`shaprl_ray.envs.twins_report`) writes
them as ``twins_datasheet.json`` and ``twins_datasheet.md``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

import shaprl_ray.envs as envs
from shaprl_ray.envs.bullet import BulletModel, pybullet
from shaprl_ray.envs.physics import scale_physics
from shaprl_ray.envs.task import mujoco_model
from shaprl_ray.envs.twin import TWIN_VERSION, twin_engine
from shaprl_ray.tasks import get_task
from shaprl_ray.vocab import ENGINES

HORIZONS = (1, 20)


@dataclass(frozen=True)
class Budget:
    """How much each measurement runs (:data:`FULL` for the datasheet, :data:`FAST` for tests)."""

    start_states: int = 20  # per regime (air, contact)
    fall_seeds: int = 10
    peak_steps: int = 5000
    ppo_steps: int = 100_000
    episodes: int = 10
    transfer_seeds: int = 5  # PPO training seeds per engine: one seed's gap may take either sign


FULL = Budget()
FAST = Budget(start_states=3, fall_seeds=2, peak_steps=200, ppo_steps=256, episodes=1, transfer_seeds=2)


def _mujoco(task: str, integrator: int | None = None) -> Any:
    env = envs.base_env(envs.make_env(task, "mujoco"))
    if integrator is not None:
        env.model.opt.integrator = integrator
    return env


def other_integrator(task: str) -> int:
    """MuJoCo's other integrator for ``task``: RK4 where the task uses Euler, Euler where it uses RK4."""
    model = _mujoco(task).model
    euler, rk4 = int(mujoco.mjtIntegrator.mjINT_EULER), int(mujoco.mjtIntegrator.mjINT_RK4)
    return rk4 if model.opt.integrator == euler else euler


def _twin(task: str, **twin: Any) -> Any:
    return envs.base_env(envs.make_env(task, "pybullet", **twin))


def _state(env: Any) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(env, "data"):
        return env.data.qpos.copy(), env.data.qvel.copy()
    return env.state()


def _actions(space: gym.spaces.Box, n: int, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(np.float32)


def _joints(task: str, qvel: np.ndarray) -> np.ndarray:
    """The velocities of the robot's own joints (the task's :attr:`~shaprl_ray.tasks.spec.Regimes.joint_dofs`)."""
    return qvel[..., list(get_task(task).regimes.joint_dofs)]


def free_states(
    model: mujoco.MjModel, lift_dof: int | None, n: int, seed: int = 0
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``n`` random (qpos, qvel, ctrl) with every joint inside the middle 80% of its range, the robot
    3 m up along ``lift_dof`` (a planar root's z, so nothing touches anything; None for a fixed base)
    and ctrl up to 1.5x its range (so that the clip is exercised)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        qpos = model.qpos0.copy()
        for j in range(model.njnt):
            a = model.jnt_qposadr[j]
            if model.jnt_limited[j]:
                lo, hi = model.jnt_range[j]
                qpos[a] = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))
            else:
                qpos[a] += rng.uniform(-0.3, 0.3)
        if lift_dof is not None:
            qpos[lift_dof] += 3.0
        ctrl = 1.5 * rng.uniform(model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1])
        out.append((qpos, rng.uniform(-1.0, 1.0, model.nv), ctrl))
    return out


def free_motion_error(
    model: mujoco.MjModel, bullet: BulletModel, lift_dof: int | None, n: int = 5, seed: int = 0
) -> float:
    """Largest relative error of the twin's joint accelerations against MuJoCo's ``qacc`` in free motion.

    From :func:`free_states`, one PyBullet step of ``bullet`` (built with ``substeps=1, hold=1`` on a
    ``model`` whose ``opt.timestep`` is one PyBullet step) gives (qvel' - qvel) / dt, which is the
    acceleration at the state for Bullet's semi-implicit Euler; MuJoCo's ``mj_forward`` gives
    ``qacc``. This checks gear, control clip, damping, springs, armature, gravity, inertia and axes.

    :return: max over states of max |qacc_twin - qacc| / max |qacc|.
    """
    data = mujoco.MjData(model)
    worst = 0.0
    for qpos, qvel, ctrl in free_states(model, lift_dof, n, seed):
        data.qpos[:], data.qvel[:], data.ctrl[:] = qpos, qvel, ctrl
        mujoco.mj_forward(model, data)
        bullet.set_state(qpos, qvel)
        bullet.step(ctrl, 1)
        qacc = (bullet.qvel - qvel) / bullet.dt
        worst = max(worst, float(np.max(np.abs(qacc - data.qacc)) / np.max(np.abs(data.qacc))))
    return worst


def twin_free_motion_error(
    task: str,
    substeps: int | None = None,
    engine_parameters: Mapping[str, float] | None = None,
    physics: dict[str, float] | None = None,
    **_: Any,
) -> float:
    """:func:`free_motion_error` of ``task``'s twin at its own PyBullet step (MuJoCo's timestep / substeps).

    :param physics: relative scales applied to both engines' model.
    """
    spec = get_task(task)
    model = mujoco_model(task)
    if physics:
        scale_physics(model, physics)
    model.opt.timestep /= substeps or spec.twin.substeps
    bullet = twin_engine(task, model, substeps=1, hold=1, engine_parameters=engine_parameters)
    try:
        return free_motion_error(model, bullet, spec.regimes.lift_dof)
    finally:
        bullet.close()


def limit_response_error(
    task: str,
    substeps: int | None = None,
    engine_parameters: Mapping[str, float] | None = None,
    rotor_limits: bool | None = None,
    **_: Any,
) -> float:
    """Worst relative error of the twin's push-back from a joint limit in the step after it is crossed.

    Each limited joint in turn is put 0.01 past either end of MuJoCo's range, at rest, in the air,
    without gravity, springs or self-contact; one PyBullet step later its velocity must be
    0.01 / 0.02 s = 0.5 back into the range (limit ERP = h / MuJoCo's time constant). Sequential
    impulse falls short where a heavy armature sits behind a light link: its iterations pass the
    impulse between the link and its rotor a fraction at a time.

    :return: max over limits of |qvel - target| / |target| (0 for a task without limits).
    """
    spec = get_task(task)
    model = mujoco_model(task)
    model.opt.timestep /= substeps or spec.twin.substeps
    bullet = twin_engine(task, model, 1, 1, engine_parameters, rotor_limits)
    bullet.stiffness[:] = 0.0
    cid = bullet.client
    pybullet.setGravity(0, 0, 0, physicsClientId=cid)
    links = list(bullet.body_links().values())
    for a in links:
        for b in links:
            pybullet.setCollisionFilterPair(bullet.robot, bullet.robot, a, b, 0, physicsClientId=cid)
    ((qpos, _qvel, _ctrl),) = free_states(model, spec.regimes.lift_dof, 1, seed=2)
    worst = 0.0
    for j in np.flatnonzero(model.jnt_limited):
        for end, sign in ((1, 1.0), (0, -1.0)):
            q = qpos.copy()
            q[model.jnt_qposadr[j]] = model.jnt_range[j, end] + sign * 0.01
            bullet.set_state(q, np.zeros(model.nv))
            bullet.step(np.zeros(model.nu), 1)
            worst = max(worst, abs(bullet.qvel[model.jnt_dofadr[j]] + sign * 0.5) / 0.5)
    bullet.close()
    return worst


def start_states(task: str, n: int, seed: int = 0) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """``n`` start states per regime (``"contact"``, ``"air"``) from MuJoCo's random-action episodes
    (only ``"air"`` for a task whose robot never touches the floor: the episodes' own states)."""
    env = _mujoco(task)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    contact: list[tuple[np.ndarray, np.ndarray]] = []
    regimes = get_task(task).regimes
    floor = regimes.contact
    t = 0
    while len(contact) < n:
        _, _, terminated, _, _ = env.step(_actions(envs.action_box(env), 1, rng)[0])
        t += 1
        if terminated or t % 50 == 0:  # fresh episodes keep the states near the task's own
            env.reset(seed=int(rng.integers(2**31)))
        elif t % 7 == 0 and (env.data.ncon > 0 or not floor):
            contact.append(_state(env))
    if not floor:
        return {"air": contact}
    # Lifted so that a free fall over the longest horizon stays 1 m above the floor.
    lift = 1.0 + 0.5 * 9.81 * (max(HORIZONS) * env.dt) ** 2
    air = [(qpos + lift * (np.arange(len(qpos)) == regimes.lift_dof), qvel) for qpos, qvel in contact]
    return {"air": air, "contact": contact}


Rollouts = list[dict[int, tuple[np.ndarray, np.ndarray]]]


def rollouts(
    task: str,
    states: list[tuple[np.ndarray, np.ndarray]],
    engine: str = "pybullet",
    seed: int = 0,
    horizons: tuple[int, ...] = HORIZONS,
    integrator: int | None = None,
    **twin: Any,
) -> Rollouts:
    """From each of ``states``, the (qpos, qvel) after each horizon under random actions drawn from ``seed``
    (the same actions for the same ``seed``, whatever the engine).

    :param integrator: MuJoCo's integrator (``mjtIntegrator``) instead of the task's own.
    :param twin: keyword arguments of the twin (``substeps``, ``hold``, ``engine_parameters``, ``physics``).
    """
    env = _mujoco(task, integrator) if engine == "mujoco" else _twin(task, **twin)
    rng = np.random.default_rng(seed)
    out = []
    for qpos, qvel in states:
        actions = _actions(envs.action_box(env), max(horizons), rng)
        env.set_state(qpos, qvel)
        reached = {}
        for t, action in enumerate(actions, start=1):
            env.step(action)
            if t in horizons:
                reached[t] = _state(env)
        out.append(reached)
    env.close()
    return out


def compare(a: Rollouts, b: Rollouts) -> dict[str, dict[str, float]]:
    """Median over start states of max |a - b| of qpos and qvel at each horizon:
    ``{"1": {"qpos": ..., "qvel": ...}, "20": {...}}``."""
    out = {}
    for h in a[0]:
        errors = [
            (np.max(np.abs(x[h][0] - y[h][0])), np.max(np.abs(x[h][1] - y[h][1]))) for x, y in zip(a, b, strict=True)
        ]
        out[str(h)] = {
            "qpos": float(np.median([e[0] for e in errors])),
            "qvel": float(np.median([e[1] for e in errors])),
        }
    return out


def divergence(
    task: str, states: list[tuple[np.ndarray, np.ndarray]], seed: int = 0, **twin: Any
) -> dict[str, dict[str, float]]:
    """:func:`compare` of the twin's :func:`rollouts` with MuJoCo's from the same states and actions."""
    return compare(rollouts(task, states, "mujoco", seed), rollouts(task, states, "pybullet", seed, **twin))


def fall_times(task: str, engine: str, seeds: int, **twin: Any) -> list[int] | None:
    """Zero-action episode lengths for reset seeds 0..seeds-1; None for a task that never ends."""
    if not get_task(task).terminates:
        return None
    env = envs.make_env(task, engine, **twin)
    lengths = []
    zero = np.zeros(envs.action_box(env).shape, np.float32)
    for seed in range(seeds):
        env.reset(seed=seed)
        length = 1000
        for t in range(1, 1001):
            _, _, terminated, truncated, _ = env.step(zero)
            if terminated or truncated:
                length = t
                break
        lengths.append(length)
    env.close()
    return lengths


def peak_velocities(task: str, engine: str, steps: int, seed: int = 0, **twin: Any) -> dict[str, Any]:
    """Max and 99th-percentile |qvel| per joint under ``steps`` random actions (rad/s or m/s)."""
    env = envs.make_env(task, engine, **twin)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    speeds = []
    for action in _actions(envs.action_box(env), steps, rng):
        _, _, terminated, truncated, _ = env.step(action)
        speeds.append(np.abs(_joints(task, _state(envs.base_env(env))[1])))
        if terminated or truncated:
            env.reset()
    env.close()
    speeds_arr = np.array(speeds)
    peak, p99 = speeds_arr.max(axis=0), np.percentile(speeds_arr, 99, axis=0)
    return {
        "max": float(peak.max()),
        "p99": float(p99.max()),
        "per_joint_max": peak.round(2).tolist(),
        "per_joint_p99": p99.round(2).tolist(),
    }


def seed_interval(values: list[float], level: float = 0.95) -> dict[str, Any]:
    """The values, their mean and its ``level`` t interval over them (None with fewer than 2)."""
    from scipy import stats

    v = np.asarray(values, dtype=float)
    mean = float(v.mean())
    if len(v) < 2:
        return {"values": v.tolist(), "mean": mean, "low": None, "high": None}
    half = float(stats.t.ppf((1 + level) / 2, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v)))
    return {"values": v.tolist(), "mean": mean, "low": mean - half, "high": mean + half}


def ppo_returns(task: str, source: str, steps: int, episodes: int, seed: int) -> dict[str, float]:
    """Mean return, in each engine, of PPO trained ``steps`` steps in ``source`` with ``seed``."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    torch.set_num_threads(1)
    model = PPO(
        "MlpPolicy",
        envs.make_env(task, source),
        seed=seed,
        verbose=0,
        n_steps=min(2048, steps),
        batch_size=min(64, steps),
    )
    model.learn(total_timesteps=steps)
    returns = {}
    for target in ENGINES:
        env = Monitor(envs.make_env(task, target))
        env.reset(seed=seed + 10_000)
        mean, _ = evaluate_policy(model, env, n_eval_episodes=episodes, deterministic=True)
        returns[target] = float(mean)  # type: ignore[arg-type]  # a float without return_episode_rewards
        env.close()
    return returns


def ppo_transfer(task: str, steps: int, episodes: int, seeds: int, seed: int = 0) -> dict[str, Any]:
    """PPO trained ``steps`` steps in each engine with seeds ``seed .. seed + seeds - 1``, evaluated in both.

    :return: ``{trained_in: {evaluated_in: seed_interval, "gap": seed_interval}}``; the gap is the
        return where trained minus the return in the other engine, seed by seed.
    """
    runs = {
        (source, k): ppo_returns(task, source, steps, episodes, seed + k) for source in ENGINES for k in range(seeds)
    }
    return transfer_table(runs, seeds)


def transfer_table(runs: Mapping[tuple[str, int], Mapping[str, float]], seeds: int) -> dict[str, Any]:
    """:func:`ppo_transfer`'s table from each (trained in, seed offset)'s returns in each engine."""
    out: dict[str, Any] = {}
    for source in ENGINES:
        returns = [runs[(source, k)] for k in range(seeds)]
        other = next(e for e in ENGINES if e != source)
        out[source] = {target: seed_interval([r[target] for r in returns]) for target in ENGINES}
        out[source]["gap"] = seed_interval([r[source] - r[other] for r in returns])
    return out


def task_datasheet(task: str, budget: Budget, seed: int = 0, ppo: bool = True, **twin: Any) -> dict[str, Any]:
    """Every measurement of the module docstring for one task."""
    start = time.perf_counter()
    states = start_states(task, budget.start_states, seed)
    mj = {regime: rollouts(task, s, "mujoco", seed) for regime, s in states.items()}
    sheet: dict[str, Any] = {
        "free_motion_error": twin_free_motion_error(task, **twin),
        "divergence": {
            regime: compare(mj[regime], rollouts(task, s, "pybullet", seed, **twin)) for regime, s in states.items()
        },
        # The scale of a mere change of discretization: MuJoCo with its other integrator against itself.
        "mujoco_other_integrator": {
            regime: compare(mj[regime], rollouts(task, s, "mujoco", seed, integrator=other_integrator(task)))
            for regime, s in states.items()
        },
        "fall_time": {e: fall_times(task, e, budget.fall_seeds, **(twin if e == "pybullet" else {})) for e in ENGINES},
        "peak_velocity": {
            e: peak_velocities(task, e, budget.peak_steps, seed, **(twin if e == "pybullet" else {})) for e in ENGINES
        },
    }
    if ppo:
        sheet["transfer"] = ppo_transfer(task, budget.ppo_steps, budget.episodes, budget.transfer_seeds, seed)
    sheet["seconds"] = round(time.perf_counter() - start, 1)
    return sheet


def datasheet(
    tasks: list[str], budget: Budget, seed: int = 0, command: str = "shaprl twins", workers: int = 1
) -> dict[str, Any]:
    """The datasheet of ``tasks`` as a JSON-ready dict.

    :param workers: processes measuring at once. Each task's physics and each PPO training run
        (task x engine x seed) is a job of its own, seeded by itself, so the sheet is the one a
        single process measures; a task's ``seconds`` are then its jobs' seconds added up.
    """
    from shaprl_ray.common import library_versions

    start = time.perf_counter()
    if workers <= 1:
        measured = {task: task_datasheet(task, budget, seed) for task in tasks}
    else:
        measured = _in_parallel(tasks, budget, seed, workers)
    sheet = {
        "twin_version": TWIN_VERSION,
        "budget": budget.__dict__,
        "seed": seed,
        "command": command,
        "versions": library_versions(),
        "tasks": measured,
    }
    sheet["seconds"] = round(time.perf_counter() - start, 1)
    return sheet


def _timed(function: Any, *args: Any, **kwargs: Any) -> tuple[Any, float]:
    start = time.perf_counter()
    return function(*args, **kwargs), time.perf_counter() - start


def _in_parallel(tasks: list[str], budget: Budget, seed: int, workers: int) -> dict[str, Any]:
    """Every task's datasheet, its jobs spread over ``workers`` fresh processes."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # Fresh interpreters, not forks: a forked PyBullet or torch state is not the one a lone run has.
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        physics = {task: pool.submit(_timed, task_datasheet, task, budget, seed, ppo=False) for task in tasks}
        trainings = {
            (task, source, k): pool.submit(
                _timed, ppo_returns, task, source, budget.ppo_steps, budget.episodes, seed + k
            )
            for task in tasks
            for source in ENGINES
            for k in range(budget.transfer_seeds)
        }
        out: dict[str, Any] = {}
        for task in tasks:
            sheet, _ = physics[task].result()
            runs = {(s, k): trainings[(task, s, k)].result() for s in ENGINES for k in range(budget.transfer_seeds)}
            sheet["transfer"] = transfer_table(
                {key: returns for key, (returns, _) in runs.items()}, budget.transfer_seeds
            )
            sheet["seconds"] = round(sheet["seconds"] + sum(seconds for _, seconds in runs.values()), 1)
            out[task] = sheet
    return out
