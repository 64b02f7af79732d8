"""The twin tasks: shared definitions proven against gymnasium, and the PyBullet twin against MuJoCo."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest

import shaprl_ray.envs as envs
from shaprl_ray.envs import datasheet
from shaprl_ray.envs.bullet import pybullet
from shaprl_ray.envs.task import mujoco_model, mujoco_state
from shaprl_ray.tasks import get_task
from shaprl_ray.vocab import ENGINES, TASKS, engines_of

TASK_NAMES = list(TASKS)


def _random_actions(space: gym.spaces.Box, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(np.float32)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_task_definitions_reproduce_gymnasium(task: str) -> None:
    """Fed MuJoCo's states, the shared functions give gymnasium's observations, rewards, terminations and info."""
    spec = get_task(task)
    env = gym.make(spec.mujoco_id)
    data, init_qpos = envs.base_env(env).data, envs.base_env(env).init_qpos
    obs, info = env.reset(seed=1)
    np.testing.assert_allclose(spec.observe(mujoco_state(spec, data)), obs, atol=1e-6)
    assert spec.reset_info(mujoco_state(spec, data), init_qpos) == info
    terminations = 0
    for i, action in enumerate(_random_actions(envs.action_box(env), 1000, seed=2)):
        before = mujoco_state(spec, data)
        obs, reward, terminated, truncated, info = env.step(action)
        after = mujoco_state(spec, data)
        np.testing.assert_allclose(spec.observe(after), obs, atol=1e-6)
        ours, our_info = spec.step_reward(before, after, action, envs.base_env(env).dt, init_qpos)
        assert ours == pytest.approx(reward, abs=1e-9)
        assert our_info == info  # same keys, same values (to the last bit: the same arithmetic)
        assert spec.is_terminated(after) == terminated
        terminations += terminated
        if terminated or truncated:
            obs, info = env.reset(seed=100 + i)
            assert spec.reset_info(mujoco_state(spec, data), init_qpos) == info
    assert (terminations > 0) == spec.terminates  # the termination rule was exercised, not only its negative


@pytest.mark.parametrize("task", TASK_NAMES)
def test_twin_info_has_gymnasium_keys_and_its_own_values(task: str) -> None:
    """The twin's step and reset info carry gymnasium's keys, computed from the twin's own state."""
    mj, pb = envs.make_env(task, "mujoco"), envs.make_env(task, "pybullet")
    (_, mj_reset), (_, pb_reset) = mj.reset(seed=0), pb.reset(seed=0)
    assert pb_reset.keys() == mj_reset.keys()
    np.testing.assert_allclose(list(pb_reset.values()), list(mj_reset.values()), atol=1e-12)  # same start state
    action = _random_actions(envs.action_box(mj), 1, seed=0)[0]
    x_before = envs.base_env(pb).state()[0][0]
    _, pb_reward, _, _, pb_info = pb.step(action)
    _, _, _, _, mj_info = mj.step(action)
    assert list(pb_info) == list(mj_info)
    if "x_velocity" in pb_info:
        x_after = envs.base_env(pb).state()[0][0]
        assert pb_info["x_position"] == x_after
        assert pb_info["x_velocity"] == pytest.approx((x_after - x_before) / envs.base_env(pb).dt)
        assert pb_info["reward_ctrl"] == mj_info["reward_ctrl"]  # a function of the action alone
    assert pb_reward == pytest.approx(sum(v for k, v in pb_info.items() if k.startswith("reward_")))


@pytest.mark.parametrize("task", TASK_NAMES)
def test_spaces_and_control_period_match(task: str) -> None:
    mj = envs.make_env(task, "mujoco")
    pb = envs.make_env(task, "pybullet")
    assert pb.observation_space == mj.observation_space
    assert pb.action_space == envs.action_box(mj)
    assert envs.base_env(pb).dt == pytest.approx(envs.base_env(mj).dt)
    assert pb.spec is not None and mj.spec is not None
    assert pb.spec.max_episode_steps == mj.spec.max_episode_steps


@pytest.mark.parametrize("task", TASK_NAMES)
def test_same_seed_same_initial_state(task: str) -> None:
    """Reset noise is drawn exactly as gymnasium draws it."""
    mj = envs.make_env(task, "mujoco")
    pb = envs.make_env(task, "pybullet")
    for seed in range(3):
        np.testing.assert_allclose(pb.reset(seed=seed)[0], mj.reset(seed=seed)[0], atol=1e-9)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_same_state_same_observation_bodies_and_inertia(task: str) -> None:
    """At one (qpos, qvel): the same observation, body COM positions, and mass matrix.

    The robot's PyBullet mass matrix is MuJoCo's M minus the armature; the rotors' is exactly the
    armature of their dofs, so M + A is what the gear constraints make the joints feel.
    """
    spec = get_task(task)
    model = mujoco_model(task)
    data = mujoco.MjData(model)
    pb = envs.base_env(envs.make_env(task, "pybullet"))
    bullet, cid = pb.bullet, pb.bullet.client
    rng = np.random.default_rng(0)
    for _ in range(3):
        qpos = model.qpos0 + rng.uniform(-0.3, 0.3, model.nq)
        qvel = rng.uniform(-1.0, 1.0, model.nv)
        data.qpos[:], data.qvel[:] = qpos, qvel
        mujoco.mj_forward(model, data)
        pb.set_state(qpos, qvel)
        np.testing.assert_allclose(pb._observation(), spec.observe(mujoco_state(spec, data)), atol=1e-9)
        com = bullet.body_positions()
        for b in range(1, model.nbody):
            np.testing.assert_allclose(com[model.body(b).name], data.xipos[b], atol=1e-9)
        mass_mj = np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, mass_mj)
        mass_pb = np.array(
            pybullet.calculateMassMatrix(bullet.robot, (qpos - model.qpos0).tolist(), physicsClientId=cid)
        )
        np.testing.assert_allclose(mass_pb, mass_mj - np.diag(model.dof_armature), atol=1e-9)
    rotors = bullet.rotor_dofs
    assert rotors == [d for d in range(model.nv) if model.dof_armature[d] > 0]
    if rotors:
        rotor_mass = np.array(pybullet.calculateMassMatrix(bullet.rotors, [0.0] * len(rotors), physicsClientId=cid))
        np.testing.assert_allclose(rotor_mass, np.diag(model.dof_armature[rotors]), atol=1e-12)
    masses = [pybullet.getDynamicsInfo(bullet.robot, i, physicsClientId=cid)[0] for i in bullet.body_links().values()]
    assert sum(masses) == pytest.approx(model.body_mass.sum())


def _episode(env: gym.Env, actions: np.ndarray | None, seed: int) -> tuple[int, list[np.ndarray]]:
    env.reset(seed=seed)
    states = []
    zero = np.zeros(envs.action_box(env).shape, np.float32)
    for t in range(1000):
        _, _, terminated, truncated, _ = env.step(zero if actions is None else actions[t % len(actions)])
        states.append(_qpos(env))
        if terminated or truncated:
            return t + 1, states
    return 1000, states


def _qpos(env: gym.Env) -> np.ndarray:
    inner = envs.base_env(env)
    return inner.state()[0] if hasattr(inner, "state") else inner.data.qpos.copy()


def test_zero_action_pendulum_falls_at_the_same_time() -> None:
    lengths = {
        engine: [_episode(envs.make_env("InvertedPendulum", engine), None, s)[0] for s in range(5)]
        for engine in ENGINES
    }
    for mj, pb in zip(lengths["mujoco"], lengths["pybullet"], strict=True):
        assert abs(mj - pb) <= max(2, 0.1 * mj), lengths


@pytest.mark.parametrize("task", ["Hopper", "Walker2d"])
def test_walkers_stand_fall_and_terminate_alike(task: str) -> None:
    """Same standing height, zero-action fall times within 30% (measured over these 5 seeds: 0.82x
    for Hopper, 0.84x for Walker2d), and random-action episodes that end."""
    zero = {e: [_episode(envs.make_env(task, e), None, s) for s in range(5)] for e in ENGINES}
    # Standing on the floor (not dropped from the wrong height): root z after 20 steps within 2 cm.
    for (_, mj_states), (_, pb_states) in zip(zero["mujoco"], zero["pybullet"], strict=True):
        assert abs(mj_states[20][1] - pb_states[20][1]) < 0.02
    mean_mj = np.mean([n for n, _ in zero["mujoco"]])
    mean_pb = np.mean([n for n, _ in zero["pybullet"]])
    assert 0.7 < mean_pb / mean_mj < 1.3, (mean_mj, mean_pb)
    actions = _random_actions(envs.action_box(envs.make_env(task, "mujoco")), 1000, seed=3)
    for engine in ENGINES:
        lengths = [_episode(envs.make_env(task, engine), actions, s)[0] for s in range(3)]
        assert max(lengths) < 1000, (engine, lengths)


def test_halfcheetah_rests_on_the_floor_at_about_the_same_height() -> None:
    """After 200 zero-action steps the twin's feet rest on the floor (Bullet's hard contacts: under
    1 mm deep) and its torso within 5 cm of MuJoCo's. Two feet with friction make the rest pose
    statically indeterminate: the landing leaves it (MuJoCo's soft contacts: 3.2 cm lower), so
    the bound only catches gross errors such as a robot dropped from the wrong height."""
    envs_ = {e: envs.make_env("HalfCheetah", e) for e in ENGINES}
    heights = [_episode(envs_[e], None, 0)[1][199][1] for e in ENGINES]
    assert abs(heights[0] - heights[1]) < 0.05, heights
    bullet = envs.base_env(envs_["pybullet"]).bullet
    depths = [c[8] for c in pybullet.getContactPoints(bullet.floor, bullet.robot, physicsClientId=bullet.client)]
    assert depths and min(depths) > -1e-3, depths


@pytest.mark.parametrize("task", ["Hopper", "Walker2d", "HalfCheetah"])
def test_fixed_actions_move_the_torso_the_same_way(task: str) -> None:
    """Under one fixed action sequence, the root moves in the same direction in both engines at first."""
    space = envs.action_box(envs.make_env(task, "mujoco"))
    actions = np.tile(space.high * 0.8, (8, 1)).astype(np.float32)
    moves = {}
    for engine in ENGINES:
        env = envs.make_env(task, engine)
        env.reset(seed=0)
        start = _qpos(env)
        for action in actions:
            env.step(action)
        moves[engine] = _qpos(env)[:3] - start[:3]  # rootx, rootz, pitch
    significant = np.abs(moves["mujoco"]) > 1e-3
    assert significant.any()
    np.testing.assert_array_equal(np.sign(moves["mujoco"][significant]), np.sign(moves["pybullet"][significant]))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_reacher_elbow_stops_at_its_limit_as_in_mujoco(sign: float) -> None:
    """Full torque folds Reacher's elbow into an end of its range (3 rad): both engines overshoot a
    little (MuJoCo's soft limit 0.21-0.27 rad, the twin's hard one 0.02-0.1) and come to rest at it
    (MuJoCo 4 mrad past it). The elbow's link is 25,000 times lighter than its armature: with its
    limit on the link instead of the rotor the twin's elbow sails through (2.5% of the push-back a step)."""
    rests, overshoots = {}, {}
    for engine in ENGINES:
        env = envs.make_env("Reacher", engine)
        env.reset(seed=0)
        elbow = []
        for _ in range(40):
            env.step(np.array([0.0, sign], np.float32))
            elbow.append(_qpos(env)[1])
        rests[engine], overshoots[engine] = elbow[-1] - 3.0 * sign, max(sign * np.array(elbow)) - 3.0
    assert abs(rests["mujoco"]) < 0.01 and abs(rests["pybullet"]) < 0.01, rests
    assert 0.0 < overshoots["pybullet"] <= overshoots["mujoco"] < 0.3, overshoots


def test_reacher_twin_steps_as_close_to_mujoco_as_mujocos_own_euler() -> None:
    """From MuJoCo's own states under the same random actions, the twin's first step is closer to
    MuJoCo's RK4 than MuJoCo's Euler is (its 2 substeps), and 20 steps later it has not run away."""
    states = datasheet.start_states("Reacher", 5)["air"]
    twin = datasheet.divergence("Reacher", states)
    euler = datasheet.compare(
        datasheet.rollouts("Reacher", states, "mujoco"),
        datasheet.rollouts("Reacher", states, "mujoco", integrator=datasheet.other_integrator("Reacher")),
    )
    assert twin["1"]["qpos"] < euler["1"]["qpos"] and twin["1"]["qvel"] < euler["1"]["qvel"], (twin, euler)
    assert twin["20"]["qpos"] < 3 * euler["20"]["qpos"] < 0.5, (twin, euler)


def test_floor_contacts_happen_in_both_engines() -> None:
    mj = envs.make_env("Hopper", "mujoco")
    pb = envs.make_env("Hopper", "pybullet")
    for env in (mj, pb):
        env.reset(seed=0)
        for _ in range(20):
            env.step(np.zeros(3, np.float32))
    bullet = envs.base_env(pb).bullet
    assert envs.base_env(mj).data.ncon > 0
    assert len(pybullet.getContactPoints(bullet.floor, bullet.robot, physicsClientId=bullet.client)) > 0


def test_unknown_names_list_the_valid_ones() -> None:
    with pytest.raises(ValueError, match="InvertedPendulum, HalfCheetah, Hopper, Walker2d"):
        envs.env_id("Ant", "mujoco")
    with pytest.raises(ValueError, match="mujoco, pybullet"):
        envs.env_id("Hopper", "bullet")
    with pytest.raises(ValueError, match="mj2pb, pb2mj"):
        engines_of("mj2mj")


def test_registered_ids() -> None:
    for task in TASK_NAMES:
        assert f"shaprl/{task}PyBullet-v5" in gym.registry
        assert envs.env_id(task, "pybullet") == f"shaprl/{task}PyBullet-v5"
    assert engines_of("pb2mj") == ("pybullet", "mujoco")
