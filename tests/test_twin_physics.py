"""The twin's physics against MuJoCo's: checks that fail when the physics is wrong.

The free-motion check compares joint accelerations with MuJoCo's ``qacc`` to ~1e-8; the mutation
test proves it catches a halved gear, missing damping, halved springs and missing armature.
"""

from __future__ import annotations

import copy
import gc

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import shaprl_ray.envs as envs
from shaprl_ray.envs import datasheet, twin
from shaprl_ray.envs.bullet import BulletModel, pybullet
from shaprl_ray.envs.physics import scale_physics
from shaprl_ray.envs.task import mujoco_model
from shaprl_ray.envs.twin import TWIN_VERSION, PyBulletTwinEnv, twin_engine
from shaprl_ray.tasks import get_task
from shaprl_ray.vocab import ENGINES, TASKS

TASK_NAMES = list(TASKS)
FREE_MOTION_TOLERANCE = 1e-7  # measured: 1e-8 (HalfCheetah) down to 1e-15


CONVERGED = {"numSolverIterations": 200, "numNonContactInnerIterations": 20}


def _twin_of(env: gym.Env) -> PyBulletTwinEnv:
    inner = envs.base_env(env)
    assert isinstance(inner, PyBulletTwinEnv)
    return inner


def _twin(task: str) -> PyBulletTwinEnv:
    return _twin_of(envs.make_env(task, "pybullet"))


def _bullet_at_its_step(
    task: str, armature: bool = True, parameters: dict | None = None
) -> tuple[mujoco.MjModel, BulletModel]:
    """MuJoCo's model at one PyBullet step of the twin and a BulletModel of it (optionally without armature)."""
    model = mujoco_model(task)
    model.opt.timestep /= get_task(task).twin.substeps
    twin_model = model
    if not armature:
        twin_model = copy.copy(model)
        twin_model.dof_armature[:] = 0.0
    return model, twin_engine(task, twin_model, substeps=1, hold=1, engine_parameters=parameters)


def _lift(task: str) -> int | None:
    return get_task(task).regimes.lift_dof


@pytest.mark.parametrize("task", TASK_NAMES)
def test_free_motion_matches_mujoco_qacc(task: str) -> None:
    """In the air, the twin's joint accelerations are MuJoCo's, also with scaled physics."""
    assert datasheet.twin_free_motion_error(task) < FREE_MOTION_TOLERANCE
    scaled = {"mass": 1.05, "gear": 0.9, "friction": 1.1}
    assert datasheet.twin_free_motion_error(task, physics=scaled) < FREE_MOTION_TOLERANCE
    # The check is not vacuous: a twin of the unscaled model fails against the scaled MuJoCo (by as
    # much as a mutation must; Reacher's armature, 25,000 times its links, dilutes 5% more mass to 6e-5).
    model, bullet = _bullet_at_its_step(task)
    scaled_model = copy.copy(model)
    scale_physics(scaled_model, {"mass": 1.05})
    assert datasheet.free_motion_error(scaled_model, bullet, _lift(task)) > 100 * FREE_MOTION_TOLERANCE


MUTATIONS = {
    "halved gear": lambda b: b.gear.__imul__(0.5),
    "no damping": lambda b: b.damping.__imul__(0.0),
    "halved springs": lambda b: b.stiffness.__imul__(0.5),
}


@pytest.mark.parametrize("task", TASK_NAMES)
def test_free_motion_check_catches_wrong_physics(task: str) -> None:
    """Each mutation of the twin's physics fails the free-motion check (where the task has the feature)."""
    model = mujoco_model(task)
    has = {"halved gear": True, "no damping": model.dof_damping.any(), "halved springs": model.jnt_stiffness.any()}
    for name, mutate in MUTATIONS.items():
        if not has[name]:
            continue
        model, bullet = _bullet_at_its_step(task)
        mutate(bullet)
        assert datasheet.free_motion_error(model, bullet, _lift(task)) > 100 * FREE_MOTION_TOLERANCE, name
    if model.dof_armature.any():
        model, bullet = _bullet_at_its_step(task, armature=False)
        assert datasheet.free_motion_error(model, bullet, _lift(task)) > 100 * FREE_MOTION_TOLERANCE, "no armature"


def _lowest_points_mujoco(model: mujoco.MjModel, data: mujoco.MjData) -> dict[str, float]:
    """Lowest z of each body's collision geoms, from MuJoCo's geom poses (capsules, spheres, boxes)."""
    low: dict[str, float] = {}
    for g in range(model.ngeom):
        b = model.geom_bodyid[g]
        if b == 0 or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        size, rot, z = model.geom_size[g], data.geom_xmat[g].reshape(3, 3), data.geom_xpos[g][2]
        kind = model.geom_type[g]
        if kind == mujoco.mjtGeom.mjGEOM_CAPSULE:
            bottom = z - abs(rot[2, 2]) * size[1] - size[0]
        elif kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            bottom = z - size[0]
        elif kind == mujoco.mjtGeom.mjGEOM_BOX:
            bottom = z - np.abs(rot[2]) @ size
        else:
            raise NotImplementedError(kind)
        name = model.body(b).name
        low[name] = min(low.get(name, np.inf), bottom)
    return low


@pytest.mark.parametrize("task", TASK_NAMES)
def test_lowest_point_of_every_body_matches_mujoco(task: str) -> None:
    """Collision geometry: at random poses, each body's lowest point is where MuJoCo has it (and a
    model whose geoms collide with nothing gets no collision shape)."""
    model = mujoco_model(task)
    data = mujoco.MjData(model)
    bullet = BulletModel(model)
    cid = bullet.client
    shapes = [
        pybullet.getCollisionShapeData(bullet.robot, link, physicsClientId=cid) for link in bullet.body_links().values()
    ]
    if not _lowest_points_mujoco(model, data):
        assert not any(shapes)
        return
    # A plane far below, queried with getClosestPoints: the distance to it is a body's lowest point.
    plane = pybullet.createMultiBody(
        baseCollisionShapeIndex=pybullet.createCollisionShape(pybullet.GEOM_PLANE, physicsClientId=cid),
        basePosition=[0, 0, -20],
        physicsClientId=cid,
    )
    for qpos, qvel, _ in datasheet.free_states(model, _lift(task), 5, seed=1):
        data.qpos[:] = qpos
        mujoco.mj_forward(model, data)
        bullet.set_state(qpos, qvel)
        expected = _lowest_points_mujoco(model, data)
        assert expected
        for name, link in bullet.body_links().items():
            if name not in expected:
                continue
            points = pybullet.getClosestPoints(bullet.robot, plane, 100.0, linkIndexA=link, physicsClientId=cid)
            assert min(p[8] for p in points) - 20.0 == pytest.approx(expected[name], abs=1e-9), name


@pytest.mark.parametrize("task", TASK_NAMES)
def test_friction_limits_and_settings_are_mujocos(task: str) -> None:
    """Link friction x floor friction is MuJoCo's pair maximum; joint limits are range - qpos0;
    Bullet runs the stated settings."""
    env = _twin(task)
    bullet, model, cid = env.bullet, env.model, env.bullet.client
    floor_mu = pybullet.getDynamicsInfo(bullet.floor, -1, physicsClientId=cid)[1]
    plane = [g for g in range(model.ngeom) if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE]
    for name, link in bullet.body_links().items():
        if not plane:
            break  # InvertedPendulum: no floor to touch
        geoms = [g for g in range(model.ngeom) if model.body(model.geom_bodyid[g]).name == name]
        mu = pybullet.getDynamicsInfo(bullet.robot, link, physicsClientId=cid)[1]
        pair = max(model.geom_friction[g, 0] for g in geoms + plane)  # MuJoCo's rule for a geom pair: max
        assert mu * floor_mu == pytest.approx(pair)
    reported = pybullet.getPhysicsEngineParameters(physicsClientId=cid)
    assert reported["numSolverIterations"] == bullet.parameters["numSolverIterations"] == 20
    assert reported["numNonContactInnerIterations"] == bullet.parameters["numNonContactInnerIterations"]
    assert reported["fixedTimeStep"] == pytest.approx(bullet.dt * bullet.hold)
    assert reported["numSubSteps"] == (bullet.hold if bullet.hold > 1 else 0)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_joint_limits_sit_at_mujocos_range_and_recover_with_its_time_constant(task: str) -> None:
    """A joint 0.01 past either end of MuJoCo's range is pushed back at 0.01 / 0.02 s = 0.5 per
    second within one step (limit ERP = h / solref time constant): to 0.1% when the solve has
    converged, within 2% with the task's default inner iterations (the criterion that set them)."""
    assert datasheet.limit_response_error(task, engine_parameters=CONVERGED) < 1e-3
    assert datasheet.limit_response_error(task) < 0.02
    # A limit moved by 0.01 rad would be caught:
    model = mujoco_model(task)
    if model.jnt_limited.any():
        assert datasheet.limit_response_error(task, engine_parameters={**CONVERGED, "erp": 0.05}) > 0.1


def test_a_limit_converges_on_the_heavier_side_of_its_gear() -> None:
    """Hopper's armature (1) outweighs its links: with its limits on the rotors two sweeps push back
    exactly, on the links they fall a quarter short. Walker2d's (0.01) is the lighter side: there the
    links must carry the limits."""
    two = {"numNonContactInnerIterations": 2}
    assert datasheet.limit_response_error("Hopper", engine_parameters=two, rotor_limits=True) < 1e-9
    assert datasheet.limit_response_error("Hopper", engine_parameters=two) > 0.1
    assert datasheet.limit_response_error("Walker2d", engine_parameters=two, rotor_limits=True) > 0.1
    assert datasheet.limit_response_error("Walker2d", engine_parameters=two) < 1e-9


def test_rotors_turn_with_their_joints() -> None:
    """A reset sets each rotor to its joint's angle, and the gears keep them together (a rotor that
    carries a limit must be where its joint is)."""
    model = mujoco_model("Hopper")
    bullet = twin_engine("Hopper", model, hold=1, rotor_limits=True)
    qpos, qvel, _ = datasheet.free_states(model, _lift("Hopper"), 1)[0]
    rng = np.random.default_rng(0)
    bullet.set_state(qpos, qvel)
    for t in range(201):
        rotors = pybullet.getJointStates(
            bullet.rotors, list(range(len(bullet.rotor_dofs))), physicsClientId=bullet.client
        )
        joints = (bullet.qpos - model.qpos0)[bullet.rotor_dofs]  # Hopper: one qpos per dof
        np.testing.assert_allclose([r[0] for r in rotors], joints, atol=0 if t == 0 else 1e-9)
        bullet.step(rng.uniform(-1, 1, model.nu), 1)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_no_joint_velocity_clamp(task: str) -> None:
    """150 m/s on the first dof (rootx, or the pendulum's cart) survives a short step: Bullet's
    default clamp of 100 is gone, as MuJoCo has none."""
    model = mujoco_model(task)
    model.opt.timestep = 1e-4
    bullet = BulletModel(model)
    qpos, qvel = model.qpos0.copy(), np.zeros(model.nv)
    qvel[0] = 150.0
    bullet.set_state(qpos, qvel)
    bullet.step(np.zeros(model.nu), 1)
    assert bullet.qvel[0] == pytest.approx(150.0, rel=1e-3)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_check_env_passes(task: str) -> None:
    """gymnasium's own checker, step determinism after a second reset(seed) included."""
    env = envs.make_env(task, "pybullet")
    check_env(envs.base_env(env), skip_render_check=True)


@pytest.mark.parametrize("task", ["HalfCheetah", "Hopper"])
def test_reset_forgets_everything(task: str) -> None:
    """After an episode with floor contacts, reset(seed) caches no contact point and replays a fresh
    env's episode to the last bit."""
    nu = mujoco_model(task).nu
    actions = np.random.default_rng(0).uniform(-1, 1, (200, nu)).astype(np.float32)
    fresh = envs.make_env(task, "pybullet")
    fresh.reset(seed=7)
    expected = [fresh.step(a)[0] for a in actions[:15]]
    used = envs.make_env(task, "pybullet")
    used.reset(seed=3)
    bullet = _twin_of(used).bullet
    for a in actions:  # until the robot touches the floor
        used.step(a)
        if pybullet.getContactPoints(bullet.floor, bullet.robot, physicsClientId=bullet.client):
            break
    assert pybullet.getContactPoints(bullet.floor, bullet.robot, physicsClientId=bullet.client)
    used.reset(seed=7)
    assert not pybullet.getContactPoints(bullet.floor, bullet.robot, physicsClientId=bullet.client)
    got = [used.step(a)[0] for a in actions[:15]]
    np.testing.assert_array_equal(np.array(got), np.array(expected))


def test_halfcheetah_peak_joint_speed_stays_near_mujocos() -> None:
    """Under random actions the cheetah's joints, slammed into their limits all the time, peak where
    MuJoCo's do (an armature that lags the constraints drives the front foot to 58 rad/s, MuJoCo's 17)."""
    peaks = {e: datasheet.peak_velocities("HalfCheetah", e, 1000) for e in ENGINES}
    mj, pb = peaks["mujoco"], peaks["pybullet"]
    assert pb["max"] < 1.3 * mj["max"], peaks
    np.testing.assert_allclose(pb["per_joint_p99"], mj["per_joint_p99"], rtol=0.25)


def test_twin_version_is_documented() -> None:
    assert "Version History" in twin.__doc__
    for version in range(1, int(TWIN_VERSION) + 1):
        assert f"* v{version}:" in twin.__doc__


def test_bad_settings_are_refused_in_one_line() -> None:
    with pytest.raises(ValueError, match="unknown engine parameter"):
        envs.make_env("Hopper", "pybullet", engine_parameters={"numIterations": 5})
    with pytest.raises(ValueError, match="not a multiple of hold"):
        env = envs.make_env("Hopper", "pybullet", hold=8)
        env.reset(seed=0)
        env.step(envs.action_box(env).sample())
    model = mujoco_model("Hopper")
    model.opt.timestep = 0.0013  # 7 x 0.0013 s does not split into 7 equal doubles
    with pytest.raises(ValueError, match="do not split exactly"):
        BulletModel(model, hold=7)


def test_a_dropped_twin_disconnects_its_world() -> None:
    env = envs.make_env("Hopper", "pybullet")
    client = _twin_of(env).bullet.client
    assert pybullet.getConnectionInfo(physicsClientId=client)["isConnected"]
    del env
    gc.collect()
    assert not pybullet.getConnectionInfo(physicsClientId=client)["isConnected"]


def test_twin_registered_with_time_limit() -> None:
    env = gym.make("shaprl/HalfCheetahPyBullet-v5")
    assert env.spec is not None and env.spec.max_episode_steps == 1000
    assert isinstance(envs.base_env(env), PyBulletTwinEnv)
