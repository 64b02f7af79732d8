"""The twin tasks: shared definitions proven against gymnasium, and the PyBullet twin against MuJoCo."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import shaprl_ray.envs as envs
from shaprl_ray.envs.bullet import BulletModel
from shaprl_ray.envs.task import TASKS, get_task

TASK_NAMES = list(TASKS)


def _random_actions(space: gym.spaces.Box, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(np.float32)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_task_definitions_reproduce_gymnasium(task: str) -> None:
    """Fed MuJoCo's states, the shared functions give gymnasium's observations, rewards, terminations."""
    spec = get_task(task)
    env = gym.make(spec.mujoco_id)
    data = env.unwrapped.data
    obs, _ = env.reset(seed=1)
    np.testing.assert_allclose(spec.observe(data.qpos, data.qvel), obs, atol=1e-6)
    terminations = 0
    for i, action in enumerate(_random_actions(env.action_space, 1000, seed=2)):
        qpos_before = data.qpos.copy()
        obs, reward, terminated, truncated, _ = env.step(action)
        np.testing.assert_allclose(spec.observe(data.qpos, data.qvel), obs, atol=1e-6)
        assert spec.reward(qpos_before, data.qpos, data.qvel, action, env.unwrapped.dt) == pytest.approx(
            reward, abs=1e-6
        )
        assert spec.is_terminated(data.qpos, data.qvel) == terminated
        terminations += terminated
        if terminated or truncated:
            obs, _ = env.reset(seed=100 + i)
    if task != "HalfCheetah":
        assert terminations > 0  # the termination rule was exercised, not only its negative


@pytest.mark.parametrize("task", TASK_NAMES)
def test_spaces_and_control_period_match(task: str) -> None:
    mj = envs.make_env(task, "mujoco")
    pb = envs.make_env(task, "pybullet")
    assert pb.observation_space == mj.observation_space
    assert pb.action_space == mj.action_space
    assert pb.unwrapped.dt == pytest.approx(mj.unwrapped.dt)
    assert pb.spec.max_episode_steps == mj.spec.max_episode_steps == 1000


@pytest.mark.parametrize("task", TASK_NAMES)
def test_same_seed_same_initial_state(task: str) -> None:
    """Reset noise is drawn exactly as gymnasium draws it."""
    mj = envs.make_env(task, "mujoco")
    pb = envs.make_env(task, "pybullet")
    for seed in range(3):
        np.testing.assert_allclose(pb.reset(seed=seed)[0], mj.reset(seed=seed)[0], atol=1e-9)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_same_state_same_observation_bodies_and_inertia(task: str) -> None:
    """At one (qpos, qvel): the same observation, body COM positions, and mass matrix (minus armature)."""
    spec = get_task(task)
    model = mujoco.MjModel.from_xml_path(str(spec.xml_path))
    data = mujoco.MjData(model)
    bullet = BulletModel(model)
    pb = envs.make_env(task, "pybullet").unwrapped
    rng = np.random.default_rng(0)
    for _ in range(3):
        qpos = model.qpos0 + rng.uniform(-0.3, 0.3, model.nq)
        qvel = rng.uniform(-1.0, 1.0, model.nv)
        data.qpos[:], data.qvel[:] = qpos, qvel
        mujoco.mj_forward(model, data)
        pb.set_state(qpos, qvel)
        np.testing.assert_allclose(pb._observation(), spec.observe(data.qpos, data.qvel), atol=1e-9)
        bullet.set_state(qpos, qvel)
        com = bullet.body_positions()
        for b in range(1, model.nbody):
            np.testing.assert_allclose(com[model.body(b).name], data.xipos[b], atol=1e-9)
        mass_mj = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, mass_mj)
        mass_pb = np.array(bullet.client.calculateMassMatrix(bullet.robot, (qpos - model.qpos0).tolist()))
        np.testing.assert_allclose(mass_pb, mass_mj - np.diag(model.dof_armature), atol=1e-9)
    assert sum(bullet.client.getDynamicsInfo(bullet.robot, i)[0] for i in range(len(bullet._links))) == pytest.approx(
        model.body_mass.sum()
    )


def _episode(env: gym.Env, actions: np.ndarray | None, seed: int) -> tuple[int, list[np.ndarray]]:
    env.reset(seed=seed)
    states = []
    zero = np.zeros(env.action_space.shape, np.float32)
    for t in range(1000):
        _, _, terminated, truncated, _ = env.step(zero if actions is None else actions[t % len(actions)])
        states.append(_qpos(env))
        if terminated or truncated:
            return t + 1, states
    return 1000, states


def _qpos(env: gym.Env) -> np.ndarray:
    inner = env.unwrapped
    return inner.state()[0] if hasattr(inner, "state") else inner.data.qpos.copy()


def test_zero_action_pendulum_falls_at_the_same_time() -> None:
    lengths = {
        engine: [_episode(envs.make_env("InvertedPendulum", engine), None, s)[0] for s in range(5)]
        for engine in envs.ENGINES
    }
    for mj, pb in zip(lengths["mujoco"], lengths["pybullet"], strict=False):
        assert abs(mj - pb) <= max(2, 0.1 * mj), lengths


@pytest.mark.parametrize("task", ["Hopper", "Walker2d"])
def test_walkers_stand_fall_and_terminate_alike(task: str) -> None:
    """Same standing height, similar zero-action fall times, and random-action episodes that end."""
    zero = {e: [_episode(envs.make_env(task, e), None, s) for s in range(5)] for e in envs.ENGINES}
    # Standing on the floor (not dropped from the wrong height): root z after 20 steps within 2 cm.
    for (_, mj_states), (_, pb_states) in zip(zero["mujoco"], zero["pybullet"], strict=False):
        assert abs(mj_states[20][1] - pb_states[20][1]) < 0.02
    mean_mj = np.mean([n for n, _ in zero["mujoco"]])
    mean_pb = np.mean([n for n, _ in zero["pybullet"]])
    assert 0.5 < mean_pb / mean_mj < 2.0, (mean_mj, mean_pb)
    actions = _random_actions(envs.make_env(task, "mujoco").action_space, 1000, seed=3)
    for engine in envs.ENGINES:
        lengths = [_episode(envs.make_env(task, engine), actions, s)[0] for s in range(3)]
        assert max(lengths) < 1000, (engine, lengths)


def test_halfcheetah_rests_at_the_same_height() -> None:
    heights = [_episode(envs.make_env("HalfCheetah", e), None, 0)[1][199][1] for e in envs.ENGINES]
    assert abs(heights[0] - heights[1]) < 0.03, heights


@pytest.mark.parametrize("task", ["Hopper", "Walker2d", "HalfCheetah"])
def test_fixed_actions_move_the_torso_the_same_way(task: str) -> None:
    """Under one fixed action sequence, the root moves in the same direction in both engines at first."""
    space = envs.make_env(task, "mujoco").action_space
    actions = np.tile(space.high * 0.8, (8, 1)).astype(np.float32)
    moves = {}
    for engine in envs.ENGINES:
        env = envs.make_env(task, engine)
        env.reset(seed=0)
        start = _qpos(env)
        for action in actions:
            env.step(action)
        moves[engine] = _qpos(env)[:3] - start[:3]  # rootx, rootz, pitch
    significant = np.abs(moves["mujoco"]) > 1e-3
    assert significant.any()
    np.testing.assert_array_equal(np.sign(moves["mujoco"][significant]), np.sign(moves["pybullet"][significant]))


def test_floor_contacts_happen_in_both_engines() -> None:
    mj = envs.make_env("Hopper", "mujoco")
    pb = envs.make_env("Hopper", "pybullet")
    for env in (mj, pb):
        env.reset(seed=0)
        for _ in range(20):
            env.step(np.zeros(3, np.float32))
    engine = pb.unwrapped.engine
    assert mj.unwrapped.data.ncon > 0
    assert len(engine.client.getContactPoints(engine.floor, engine.robot)) > 0


def test_unknown_names_list_the_valid_ones() -> None:
    with pytest.raises(ValueError, match="InvertedPendulum, HalfCheetah, Hopper, Walker2d"):
        envs.env_id("Ant", "mujoco")
    with pytest.raises(ValueError, match="mujoco, pybullet"):
        envs.env_id("Hopper", "bullet")
    with pytest.raises(ValueError, match="mj2pb, pb2mj"):
        envs.engines_of("mj2mj")


def test_registered_ids() -> None:
    for task in TASK_NAMES:
        assert f"shaprl/{task}PyBullet-v5" in gym.registry
        assert envs.env_id(task, "pybullet") == f"shaprl/{task}PyBullet-v5"
    assert envs.engines_of("pb2mj") == ("pybullet", "mujoco")
