"""The paper's PyBullet environments (pybullet-gym's *MuJoCoEnv-v0, ported): proven against the original.

``tests/reference/pybullet_gym_v0.json.gz`` holds trajectories recorded from pybullet-gym's own
code (``tests/reference/make_pybullet_gym_reference.py``, gym 0.22); the port must reproduce them
to the bit. The other tests read the quirks back from the engine and check the difference table.
"""

from __future__ import annotations

import gzip
import hashlib
import json
import re
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import shaprl_ray.envs.pybullet_gym as pybullet_gym
from shaprl_ray.envs.pybullet_gym import env as pg_env
from shaprl_ray.envs.pybullet_gym.differences import ALL, DIFFERENCES, differences
from shaprl_ray.vocab import env_id, tasks_in

PORTED = list(tasks_in("pybullet-gym"))  # the tasks with a port: the paper's four
WALKERS = ["HalfCheetah", "Hopper", "Walker2d"]
REFERENCE = Path(__file__).with_name("reference") / "pybullet_gym_v0.json.gz"
# Observation, action sizes of gymnasium's v5 tasks: a policy must move between the engines.
V5_SHAPES = {"InvertedPendulum": (4, 1), "HalfCheetah": (17, 6), "Hopper": (11, 3), "Walker2d": (17, 6)}


def port_id(task: str) -> str:
    return env_id(task, "pybullet", "pybullet-gym")


def make(task: str) -> Any:
    """The unwrapped environment (its task's class: the tests read its engine and attributes)."""
    return gym.make(port_id(task)).unwrapped


def _random_actions(n: int, size: int, seed: int, bound: float = 1.0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-bound, bound, (n, size)).astype(np.float32)


def test_assets_are_pybullet_gyms_files() -> None:
    """Every asset has the git blob hash of the upstream file that UPSTREAM.md names."""
    upstream = (pg_env.ASSETS / "UPSTREAM.md").read_text()
    rows = re.findall(r"^\| `([^`]+)` \| `[^`]+` \| `([0-9a-f]{40})` \|$", upstream, flags=re.M)
    assert {name for name, _ in rows} == {p.name for p in pg_env.ASSETS.iterdir()} - {"UPSTREAM.md", "LICENSE.md"}
    for name, blob in rows:
        data = (pg_env.ASSETS / name).read_bytes()
        assert hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest() == blob, name
    assert pybullet_gym.PYBULLET_GYM_COMMIT in upstream
    assert "MIT License" in (pg_env.ASSETS / "LICENSE.md").read_text()


def test_import_is_quiet_and_needs_neither_the_twin_nor_old_gym() -> None:
    code = (
        "import sys, gymnasium as gym, shaprl_ray.envs.pybullet_gym\n"
        "env = gym.make('shaprl/HopperPyBulletGym-v0'); env.reset(seed=0); env.step(env.action_space.sample())\n"
        "env.close()\n"
        "print(sorted(m for m in ('shaprl_ray.envs.twin', 'gym', 'pybulletgym') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout == "[]\n"  # no PyBullet banner, no argv line, none of those modules
    assert "pybullet build time" not in out.stderr and "argv" not in out.stderr


@pytest.mark.parametrize("task", PORTED)
def test_spaces_dtypes_and_registration(task: str) -> None:
    env = gym.make(port_id(task))
    obs_size, act_size = V5_SHAPES[task]
    assert env.spec is not None and env.spec.max_episode_steps == 1000
    assert env.observation_space == gym.spaces.Box(-np.inf, np.inf, (obs_size,), np.float32)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (act_size,), np.float32)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (obs_size,) and info == {}
    obs, reward, _, truncated, info = env.step(env.action_space.sample())
    assert obs.dtype == np.float32 and isinstance(reward, float) and not truncated
    assert info["reward_survive" if task == "InvertedPendulum" else "reward_forward"] is not None
    env.close()


@pytest.mark.parametrize("task", PORTED)
def test_gymnasium_check_env_passes(task: str) -> None:
    env = make(task)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    # v5's spaces are unbounded too; anything else gymnasium warns about is a defect.
    assert [str(w.message) for w in caught if "infinity" not in str(w.message)] == []


@pytest.mark.parametrize("task", PORTED)
def test_same_seed_same_first_steps(task: str) -> None:
    a, b = make(task), make(task)
    actions = _random_actions(30, a.action_space.shape[0], seed=5)
    for seed in (0, 1):
        np.testing.assert_array_equal(a.reset(seed=seed)[0], b.reset(seed=seed)[0])
        for action in actions:
            out_a, out_b = a.step(action), b.step(action)
            np.testing.assert_array_equal(out_a[0], out_b[0])
            assert out_a[1:4] == out_b[1:4]
            if out_a[2]:
                break
    assert not np.array_equal(a.reset(seed=0)[0], a.reset(seed=1)[0])


@pytest.mark.parametrize("task", PORTED)
def test_replays_the_original_to_the_bit(task: str) -> None:
    """Actions recorded from pybullet-gym's own environment give its observations, rewards, ends."""
    ref = json.loads(gzip.decompress(REFERENCE.read_bytes()))
    assert ref["pybullet_gym_commit"] == pybullet_gym.PYBULLET_GYM_COMMIT
    recorded = ref["tasks"][task]
    assert recorded["env_id"] == pybullet_gym.original_id(task)
    env = make(task)
    steps = terminations = 0
    for k, episode in enumerate(recorded["episodes"]):
        obs, _ = env.reset(seed=recorded["seed"] if k == 0 else None)
        np.testing.assert_array_equal(obs, np.float32(episode["reset_obs"]))
        for step in episode["steps"]:
            obs, reward, terminated, _, info = env.step(np.float32(step["action"]))
            np.testing.assert_array_equal(obs, np.float32(step["obs"]))
            assert reward == pytest.approx(step["reward"], abs=1e-12)
            terms = (
                [info["reward_survive"]]
                if task == "InvertedPendulum"
                else [
                    info["reward_forward"],
                    *([info["reward_survive"]] if "reward_survive" in info else []),
                    info["reward_ctrl"],
                ]
            )
            np.testing.assert_allclose(terms, step["terms"], rtol=0, atol=1e-12)
            assert terminated == step["done"]
            steps, terminations = steps + 1, terminations + terminated
    assert steps >= 60 and len(recorded["episodes"]) >= 3
    assert terminations == (0 if task == "HalfCheetah" else len(recorded["episodes"]))


@pytest.mark.parametrize("task", PORTED)
def test_world_settings_as_set_in_the_engine(task: str) -> None:
    env = make(task)
    env.reset(seed=0)
    p = env._p
    params = p.getPhysicsEngineParameters()
    assert params["fixedTimeStep"] == pytest.approx(0.0165) and env.dt == pytest.approx(0.0165)
    assert params["numSubSteps"] == (1 if task == "InvertedPendulum" else 4)
    assert params["numSolverIterations"] == 5
    assert params["gravityAccelerationZ"] == pytest.approx(-9.8)
    for link in range(p.getNumJoints(env.robot)):
        mass, friction, *_, restitution, rolling, spinning = p.getDynamicsInfo(env.robot, link)[:8]
        if mass > 0:  # the links that carry a body
            assert friction == pytest.approx(1.0 if task == "InvertedPendulum" else 0.8)
            assert (restitution, rolling, spinning) == (0.0, 0.0, 0.0)
    if task == "InvertedPendulum":
        assert env.floor is None
    else:
        _, friction, *_, restitution, rolling, spinning = p.getDynamicsInfo(env.floor, -1)[:8]
        assert (friction, restitution) == (pytest.approx(0.8), pytest.approx(0.5))
        assert (rolling, spinning) == ((pytest.approx(0.1),) * 2 if task == "HalfCheetah" else (0.0, 0.0))


def test_floor_restitution_is_void_against_the_robots() -> None:
    """Floor restitution 0.5, robot links 0: Bullet multiplies them, so the 0.5 changes nothing.

    Balls dropped from 1 m in the Hopper's world: one with the links' restitution (0) rebounds the
    same with the floor's 0.5 as with 0 (only through the contact ERP of 0.9); one with restitution
    1 rebounds higher, so restitution does act when both bodies have some.
    """
    env = make("Hopper")
    env.reset(seed=0)
    p = env._p
    env.set_state(np.array([5.0, 0.0, 0.0, 0.0, 0.0, 0.0]), np.zeros(6))  # the robot out of the way

    def rebound(ball_restitution: float, floor_restitution: float) -> float:
        p.changeDynamics(env.floor, -1, restitution=floor_restitution)
        shape = p.createCollisionShape(pg_env.pybullet.GEOM_SPHERE, radius=0.1)
        ball = p.createMultiBody(baseMass=1.0, baseCollisionShapeIndex=shape, basePosition=[-5.0, 0.0, 1.0])
        p.changeDynamics(ball, -1, restitution=ball_restitution)
        up = []
        for _ in range(40):
            p.stepSimulation()
            up.append(p.getBaseVelocity(ball)[0][2])
        p.removeBody(ball)
        return max(up)  # the upward speed after the impact, m/s

    assert rebound(0.0, 0.5) == rebound(0.0, 0.0) > 0.5
    assert rebound(1.0, 0.5) > rebound(0.0, 0.5) + 1.0
    assert p.getDynamicsInfo(env.floor, -1)[5] == 0.5  # left as the environment sets it


@pytest.mark.parametrize("task", PORTED)
def test_actuator_torques_in_the_engine(task: str) -> None:
    """Torques inferred from the motion (M dqd / dt, robot in the air) are power x power_coef x action."""
    env = make(task)
    env.reset(seed=0)
    p, joints = env._p, env._state_joints()
    limits = [p.getJointInfo(env.robot, j)[8:10] for j in joints]
    q0 = np.array([(lo + hi) / 2 if lo < hi else 0.0 for lo, hi in limits])  # clear of every joint limit
    if task != "InvertedPendulum":
        q0[1] = 2.0  # root z: in the air
    mass_matrix = np.array(p.calculateMassMatrix(env.robot, q0.tolist()))
    motors = [joints.index(j) for j in env.motors] if task != "InvertedPendulum" else [0]
    expected = env.torque_limits if task != "InvertedPendulum" else np.array([100.0])
    n, eps = env.action_space.shape[0], 0.01  # small: the response is linear, gravity cancels

    def velocity_after(action: np.ndarray) -> np.ndarray:
        env.set_state(q0, np.zeros_like(q0))
        env.step(action)
        return np.array([s[1] for s in p.getJointStates(env.robot, joints)])

    still = velocity_after(np.zeros(n, dtype=np.float32))
    for k in range(n):
        action = np.zeros(n, dtype=np.float32)
        action[k] = eps
        torque = mass_matrix @ (velocity_after(action) - still) / env.dt / eps
        assert torque[motors[k]] == pytest.approx(expected[k], rel=0.03)
        assert np.abs(np.delete(torque, motors[k])).max() < 0.05 * expected[k]
    want: dict[str, list[float]] = {
        "InvertedPendulum": [100.0],
        "HalfCheetah": [120.0, 90.0, 60.0, 140.0, 60.0, 30.0],
        "Hopper": [75.0, 75.0, 75.0],
        "Walker2d": [40.0, 40.0, 12.0, 40.0, 40.0, 12.0],
    }
    np.testing.assert_allclose(expected, want[task])


@pytest.mark.parametrize("task", PORTED)
def test_actions_clip_for_the_torque_not_for_the_cost(task: str) -> None:
    outs = []
    for bound in (1.0, 1.5):
        env = make(task)  # a fresh one each: an episode's first step depends on the one before
        n = env.action_space.shape[0]
        env.reset(seed=3)
        outs.append(env.step(np.full(n, bound, dtype=np.float32)))
    np.testing.assert_array_equal(outs[0][0], outs[1][0])  # same torques, same motion
    if task != "InvertedPendulum":
        weight = 0.1 if task == "HalfCheetah" else 1e-3
        assert outs[0][4]["reward_ctrl"] == pytest.approx(-weight * n)
        assert outs[1][4]["reward_ctrl"] == pytest.approx(-weight * n * 2.25)
    with pytest.raises(ValueError, match="not finite"):
        env.step(np.full(n, np.nan, dtype=np.float32))


@pytest.mark.parametrize("task", ["Hopper", "Walker2d"])
def test_root_z_is_the_pitch_joint_below_the_torso(task: str) -> None:
    """obs[0] = z_torso - 1.25 cos(pitch): the pitch joint sits 1.25 m below the torso centre."""
    env = make(task)
    env.reset(seed=0)
    n = len(env.state_joints)
    for z, pitch in ((0.0, 0.0), (0.3, 0.15), (-0.2, -0.6)):
        qpos = np.zeros(n)
        qpos[1], qpos[2] = z, pitch
        env.set_state(qpos, np.zeros(n))
        obs = env._observe()
        torso = env._p.getLinkState(env.robot, env.torso)[0]
        assert obs[0] == pytest.approx(torso[2] - 1.25 * np.cos(pitch), abs=1e-6)
        assert obs[1] == pytest.approx(pitch, abs=1e-6)
        assert torso[0] == pytest.approx(1.25 * np.sin(pitch), abs=1e-6)


def _obs(task: str, z: float, pitch: float, rest: float = 0.0) -> np.ndarray:
    obs = np.full(V5_SHAPES[task][0], rest, dtype=np.float32)
    obs[0], obs[1] = z, pitch
    return obs


def test_termination_rules_at_hand_made_states() -> None:
    hopper, walker = pg_env.HopperPyBulletGymEnv.is_terminated, pg_env.Walker2dPyBulletGymEnv.is_terminated
    pendulum = pg_env.InvertedPendulumPyBulletGymEnv.is_terminated
    # Hopper: relative height > -0.3, |pitch| < 0.2, |obs[2:]| < 100, finite.
    assert not hopper(_obs("Hopper", -0.29, 0.19))
    assert (
        hopper(_obs("Hopper", -0.31, 0.0)) and hopper(_obs("Hopper", 0.0, 0.21)) and hopper(_obs("Hopper", 0.0, -0.21))
    )
    assert hopper(_obs("Hopper", 0.0, 0.0, rest=100.0)) and hopper(_obs("Hopper", np.nan, 0.0))
    # Upright, that is a torso centre above 0.95 m (gymnasium's Hopper: above 0.7 m).
    assert not hopper(_obs("Hopper", 0.96 - 1.25, 0.0)) and hopper(_obs("Hopper", 0.94 - 1.25, 0.0))
    # Walker2d: -0.2 < relative height < 1.0, -1 < pitch < 1.
    assert not walker(_obs("Walker2d", 0.99, 0.99)) and not walker(_obs("Walker2d", -0.19, -0.99))
    assert walker(_obs("Walker2d", 1.01, 0.0)) and walker(_obs("Walker2d", -0.21, 0.0))
    assert walker(_obs("Walker2d", 0.0, 1.01)) and walker(_obs("Walker2d", 0.0, -1.01))
    assert not pg_env.HalfCheetahPyBulletGymEnv.is_terminated(_obs("HalfCheetah", -5.0, 3.0, rest=1e6))
    assert not pendulum(np.array([0.0, 0.2, 0.0, 0.0])) and pendulum(np.array([0.0, -0.21, 0.0, 0.0]))
    assert pendulum(np.array([np.inf, 0.0, 0.0, 0.0]))


def test_hopper_never_ends_by_velocity() -> None:
    """The |obs[2:]| < 100 check sees the velocities clipped to 10 (gymnasium checks them unclipped)."""
    env = make("Hopper")
    env.reset(seed=0)
    env.set_state(np.array([0.0, 0.5, 0.0, -0.5, -0.5, 0.0]), np.array([0.0, 0.0, 0.0, 300.0, 0.0, 0.0]))
    obs = env._observe()
    assert obs[8] == 10.0 and not env.is_terminated(obs)


@pytest.mark.parametrize("task", ["Hopper", "Walker2d"])
def test_walker_rewards_at_hand_made_states(task: str) -> None:
    """reward = torso x velocity + 1 (also on the terminal step) - 1e-3 |a|^2."""
    env = make(task)
    env.reset(seed=0)
    n = len(env.state_joints)
    qvel = np.zeros(n)
    qvel[0] = 1.5  # moving forward
    for pitch, terminal in ((0.0, False), (0.5 if task == "Hopper" else 1.2, True)):
        qpos = np.zeros(n)
        qpos[1], qpos[2] = 0.05, pitch
        env.set_state(qpos, qvel)
        x_before = env._p.getLinkState(env.robot, env.torso)[0][0]
        action = np.linspace(-1.5, 1.5, env.action_space.shape[0]).astype(np.float32)
        _, reward, terminated, _, info = env.step(action)
        x_after = env._p.getLinkState(env.robot, env.torso)[0][0]
        assert terminated == terminal
        assert info["reward_forward"] == pytest.approx((x_after - x_before) / 0.0165, abs=1e-9)
        assert info["reward_forward"] > 0.5 or terminal  # moving forward at 1.5 m/s
        assert info["reward_ctrl"] == pytest.approx(-1e-3 * float(np.sum(action.astype(np.float64) ** 2)), rel=1e-6)
        assert info["reward_survive"] == 1.0
        assert reward == pytest.approx(info["reward_forward"] + 1.0 + info["reward_ctrl"], abs=1e-12)


def test_pendulum_pays_the_terminal_step_and_halfcheetah_has_no_survival_reward() -> None:
    env = make("InvertedPendulum")
    env.reset(seed=0)
    env.set_state(np.array([0.0, 0.3]), np.zeros(2))
    _, reward, terminated, _, _ = env.step(np.zeros(1, dtype=np.float32))
    assert terminated and reward == 1.0
    cheetah = make("HalfCheetah")
    cheetah.reset(seed=0)
    _, reward, _, _, info = cheetah.step(np.zeros(6, dtype=np.float32))
    assert "reward_survive" not in info and reward == pytest.approx(info["reward_forward"], abs=1e-12)


def test_contact_cache_survives_reset_as_in_the_original() -> None:
    """restoreState keeps PyBullet's contact points: an episode's first step depends on the one before.

    pybullet-gym behaves so too (the recorded episodes follow one another and match to the bit);
    two environments with the same history agree, as test_same_seed_same_first_steps shows.
    """
    env, action = make("Walker2d"), np.ones(6, dtype=np.float32)
    env.reset(seed=3)
    assert env._p.getContactPoints() == ()
    first = env.step(action)[0]
    env.reset(seed=3)
    assert len(env._p.getContactPoints()) > 0  # the last step's, still cached
    second = env.step(action)[0]
    assert not np.array_equal(first, second)
    fresh = make("Walker2d")
    fresh.reset(seed=3)
    np.testing.assert_array_equal(fresh.step(action)[0], first)


@pytest.mark.parametrize("task", PORTED)
def test_starting_state_noise(task: str) -> None:
    """U(-0.1, 0.1) on the observed joints (root x, z and pitch included), zero velocity."""
    env = make(task)
    rows = []
    for seed in range(40):
        env.reset(seed=seed)
        joints = env._state_joints()
        states = env._p.getJointStates(env.robot, joints)
        assert all(s[1] == 0.0 for s in states)
        rows.append([s[0] for s in states])
    positions = np.array(rows)
    if task == "InvertedPendulum":
        assert np.all(positions[:, 0] == 0.0)  # the slider starts at 0
        positions = positions[:, 1:]
    assert np.abs(positions).max() <= 0.1 and np.abs(positions).max() > 0.09


@pytest.mark.parametrize("task", PORTED)
def test_zero_action_episode_lengths(task: str) -> None:
    """Measured by benchmarks/bench_pybullet_gym_episodes.py: the walkers fall within tens of steps."""
    env = gym.make(port_id(task))
    bounds = {"InvertedPendulum": (10, 100), "HalfCheetah": (1000, 1000), "Hopper": (3, 100), "Walker2d": (5, 100)}
    for seed in range(3):
        env.reset(seed=seed)
        length, done = 0, False
        while not done:
            _, _, terminated, truncated, _ = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
            length, done = length + 1, terminated or truncated
        assert bounds[task][0] <= length <= bounds[task][1]
        assert truncated == (task == "HalfCheetah")


@pytest.mark.slow
@pytest.mark.parametrize("direction", ["pb2mj", "mj2pb"])
def test_ppo_trains_and_evaluates_across_engines(direction: str) -> None:
    """A few hundred PPO steps in one engine's pendulum, evaluated through SB3 there and in the other.

    MuJoCo's pendulum takes actions in [-3, 3] and float64 observations, the paper's PyBullet one
    [-1, 1] and float32: a policy crosses either way, as in the paper's script.
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    pybullet = Monitor(gym.make(port_id("InvertedPendulum")))
    mujoco = Monitor(gym.make("InvertedPendulum-v5"))
    source, target = (pybullet, mujoco) if direction == "pb2mj" else (mujoco, pybullet)
    model = PPO("MlpPolicy", source, n_steps=128, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(total_timesteps=256)
    assert model.num_timesteps == 256
    for env in (source, target):
        result: Any = evaluate_policy(model, env, n_eval_episodes=2, deterministic=True, return_episode_rewards=True)
        returns, lengths = result  # two lists with return_episode_rewards
        assert len(returns) == 2 and all(np.isfinite(returns)) and all(length >= 1 for length in lengths)
        if env is pybullet:  # 1 per step, the terminal one included
            assert returns == pytest.approx([float(length) for length in lengths])


def test_env_ids_and_unknown_task() -> None:
    assert PORTED == ["InvertedPendulum", "HalfCheetah", "Hopper", "Walker2d"]  # the paper's, in its order
    assert port_id("Walker2d") == "shaprl/Walker2dPyBulletGym-v0"
    assert pybullet_gym.original_id("Walker2d") == "Walker2DMuJoCoEnv-v0"
    with pytest.raises(ValueError, match="valid: InvertedPendulum, HalfCheetah, Hopper, Walker2d"):
        pybullet_gym.original_id("Ant")
    pybullet_gym.register()  # idempotent
    assert all(port_id(t) in gym.registry for t in PORTED)


def test_difference_table_is_well_formed() -> None:
    keys = [(row.task, row.property) for row in DIFFERENCES]
    assert len(keys) == len(set(keys)) and {row.task for row in DIFFERENCES} == {ALL, *PORTED}
    assert all(row.pybullet_gym and row.gymnasium_v5 and "|" not in "".join(row) for row in DIFFERENCES)
    assert pybullet_gym.differences_markdown("Hopper").count("\n") == 2 + len(differences("Hopper"))
    with pytest.raises(ValueError, match="unknown task"):
        differences("Ant")


def _row(task: str, prop: str):
    (row,) = [r for r in DIFFERENCES if r.task == task and r.property == prop]
    return row


@pytest.mark.parametrize("task", PORTED)
def test_difference_table_numbers_match_both_engines(task: str) -> None:
    """The control period, actuator, dtype and gravity rows, read from pybullet-gym's port and from v5."""
    v5: Any = gym.make(f"{task}-v5").unwrapped
    port = make(task)
    period = _row(task, "control period")
    assert f"{port.dt:g} s" in period.pybullet_gym and f"{v5.dt:g} s" in period.gymnasium_v5
    assert f"{v5.model.opt.timestep:g} s x {v5.frame_skip}" in period.gymnasium_v5
    assert (
        f"{-port._p.getPhysicsEngineParameters()['gravityAccelerationZ']:g} m/s²" == _row("all", "gravity").pybullet_gym
    )
    assert f"{-v5.model.opt.gravity[2]:g} m/s²" == _row("all", "gravity").gymnasium_v5
    assert (port.observation_space.dtype.name, v5.observation_space.dtype.name) == tuple(
        getattr(_row("all", "observation dtype"), f) for f in ("pybullet_gym", "gymnasium_v5")
    )
    gears = v5.model.actuator_gear[:, 0]
    if task == "InvertedPendulum":
        assert (
            f"gear {gears[0]:g} (at most {gears[0] * v5.action_space.high[0]:g} N)"
            == _row(task, "actuator").gymnasium_v5
        )
        space = v5.action_space
        assert _row(task, "action space").gymnasium_v5 == f"Box({space.low[0]:g}, {space.high[0]:g}, {space.shape})"
        return
    actuators = _row(task, "actuators (N m per unit action)")
    assert all(f"{t:g}" in actuators.pybullet_gym for t in port.torque_limits)
    assert all(f"{g:g}" in actuators.gymnasium_v5 for g in gears)
    if task == "HalfCheetah":
        masses = [port._p.getDynamicsInfo(port.robot, j)[0] for j in range(port._p.getNumJoints(port.robot))]
        assert _row(task, "mass").pybullet_gym.startswith(f"{sum(masses):.1f} kg")
        assert _row(task, "mass").gymnasium_v5.startswith(f"{v5.model.body_mass.sum():g} kg")


def test_difference_table_model_rows_match_both_engines() -> None:
    """HalfCheetah's centres of mass at the body origins; the Hopper torso's inertia about pitch."""
    import mujoco

    v5: Any = gym.make("HalfCheetah-v5").unwrapped
    mujoco.mj_forward(v5.model, v5.data)
    port = make("HalfCheetah")
    port.set_state(np.zeros(9), np.zeros(9))  # the zero pose: torso at 0.7 m, as v5's qpos0
    offsets = []
    for b in range(1, v5.model.nbody):
        com = np.array(
            port._p.getLinkState(port.robot, port.links[v5.model.body(b).name], computeForwardKinematics=1)[0]
        )
        np.testing.assert_allclose(com, v5.data.xpos[b], atol=1e-6)  # pybullet-gym: at the body's origin
        offsets.append(np.linalg.norm(com - v5.data.xipos[b]))
    assert f"up to {max(offsets):.2f} m" in _row("HalfCheetah", "centres of mass").pybullet_gym
    hopper: Any = gym.make("Hopper-v5").unwrapped
    port = make("Hopper")
    torso_pb = port._p.getDynamicsInfo(port.robot, port.torso)[2][1]  # about y, the pitch axis
    torso_mj = hopper.model.body_inertia[hopper.model.body("torso").id][1]
    row = _row("all", "body inertias")
    assert f"{torso_pb:.3f} kg m²" in row.pybullet_gym and f"{torso_mj:.3f} kg m²" in row.gymnasium_v5
