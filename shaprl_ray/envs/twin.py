"""PyBullet twins of gymnasium's v5 MuJoCo tasks, registered as ``shaprl/<Task>PyBullet-v5``.

=====================  =========================================================================
Property               Twin of ``<Task>-v5`` (each task is declared in :mod:`shaprl_ray.tasks`)
=====================  =========================================================================
Observation            the v5 task's vector from (qpos, qvel) in MuJoCo's joint order (and the
                       positions of the bodies a task reads, by MuJoCo's kinematics of that
                       qpos); the same Box (shape, dtype float64, bounds -inf..inf) as MuJoCo's.
Action                 the MuJoCo task's Box (ctrlrange, float32); ctrl clipped to ctrlrange
                       times the motor gear, applied as joint torque.
Reward, termination    the task's functions of (qpos, qvel, action), shared with the MuJoCo side.
Info                   gymnasium v5's keys for ``step`` and ``reset`` (reward terms, x velocity).
Control period         dt = opt.timestep x frame_skip of the v5 task.
Reset                  qpos0 and zero velocity plus the v5 task's reset noise, drawn from the
                       env's ``np_random`` exactly as gymnasium draws it (same seed, same start);
                       nothing of the previous episode survives a reset.
Time limit             the v5 task's (``TimeLimit`` from the registration).
Physics                :class:`shaprl_ray.envs.bullet.BulletModel` built from MuJoCo's compiled
                       model of the same MJCF file; its docstring lists what differs.
Parameters             ``task``; ``substeps`` (PyBullet steps per MuJoCo timestep); ``hold``
                       (PyBullet steps per ``stepSimulation`` call, over which damping and
                       springs are held); ``engine_parameters`` (overrides of
                       Bullet's settings); ``rotor_limits`` (limits of geared joints on their
                       rotors, :mod:`shaprl_ray.envs.multibody`); ``physics`` (relative scales, see
                       :mod:`shaprl_ray.envs.physics`); ``render_mode``, ``width``,
                       ``height`` (see Rendering).
Rendering              ``render_mode="rgb_array"``: PyBullet's software TinyRenderer (no
                       display, no OpenGL) draws the collision shapes in MuJoCo's geom colours
                       from :func:`default_camera`, which follows the robot as gymnasium's
                       view of the task would; reading the state only, it changes no physics.
Version                :data:`TWIN_VERSION`; record it with every result (the environment ids do
                       not change with it).
=====================  =========================================================================

Substeps, hold and Bullet's inner iterations are a fidelity/speed knob, measured against MuJoCo in
``benchmarks/bench_twin_solvers.py`` (``benchmarks/results/twins_solvers.md``). Each task's
defaults, with the measurement that chose them, are in its declaration
(:attr:`shaprl_ray.tasks.spec.TaskSpec.twin`); ``docs/twins.md`` lists them on the task's card.

The inner iterations (``numNonContactInnerIterations``) are the sequential-impulse sweeps over the
gears and joint limits per iteration: the fewest that bring the push-back from a joint limit, in
the step after it is crossed, within 2% of the converged solve (``datasheet.limit_response_error``:
1.2% for HalfCheetah and Hopper, whose armature outweighs their light links; 40% and 26% with 2
sweeps).

Version History
---------------
* v2: armature as rotors (a fixed-base multibody of their own) tied to their dofs by gear
  constraints inside Bullet's sequential-impulse solve, so the joints feel M + A under contacts and
  joint limits too (v1's torque correction lagged the constraints and let the cheetah's front foot
  reach 58 rad/s against MuJoCo's 17); every contact and solver setting explicit (contact and limit
  ERP from MuJoCo's 0.02 s time constant, box friction, no joint-velocity clamp, inner iterations
  per task); damping and springs held over a ``stepSimulation`` call of ``hold`` steps, with new
  substeps (InvertedPendulum 2, HalfCheetah 1); a reset drops Bullet's cached contact points (v1
  kept them, so HalfCheetah's first step after a second ``reset(seed=s)`` differed and
  ``check_env`` failed); gymnasium v5's ``info``.
* v1: initial release: armature as a torque -A (M + A)^-1 (tau - c + f_prev) from the previous
  substep's contact forces, PyBullet's default contact settings with 20 SI iterations, damping and
  springs every substep.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import pybullet
from gymnasium import spaces

from shaprl_ray.envs.bullet import BulletModel
from shaprl_ray.envs.physics import check_physics, scale_physics
from shaprl_ray.envs.task import Kinematics, mujoco_model
from shaprl_ray.errors import check_name
from shaprl_ray.tasks import get_task
from shaprl_ray.tasks.spec import State

TWIN_VERSION = "2"


@dataclass(frozen=True)
class Camera:
    """A camera that follows a body, in the terms of MuJoCo's free camera (``mujoco.MjvCamera``)."""

    track_body: int
    """MuJoCo body id whose subtree's centre of mass the camera looks at, every frame."""
    distance: float
    """From the camera to that point, m."""
    azimuth: float
    """Degrees about the vertical; 90 looks along +y, so the robot runs to the right."""
    elevation: float
    """Degrees; negative looks down."""
    fovy: float
    """Vertical field of view, degrees."""

    def eye(self, target: np.ndarray) -> np.ndarray:
        """The camera's position when it looks at ``target`` (MuJoCo's ``lookat - distance x forward``)."""
        az, el = np.radians(self.azimuth), np.radians(self.elevation)
        forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        return np.asarray(target) - self.distance * forward


def twin_engine(
    task: str,
    model: mujoco.MjModel,
    substeps: int | None = None,
    hold: int | None = None,
    engine_parameters: Mapping[str, float] | None = None,
    rotor_limits: bool | None = None,
) -> BulletModel:
    """The PyBullet engine of ``task``'s twin on ``model``: the task's settings
    (:class:`~shaprl_ray.tasks.spec.Twin`), with those given here overriding them."""
    twin = get_task(task).twin
    return BulletModel(
        model,
        substeps or twin.substeps,
        hold or twin.hold,
        dict(twin.engine_parameters) | dict(engine_parameters or {}),
        twin.rotor_limits if rotor_limits is None else rotor_limits,
    )


def default_camera(task: str, model: mujoco.MjModel) -> Camera:
    """Gymnasium's view of ``task`` (its v5 ``DEFAULT_CAMERA_CONFIG``), made to follow the robot.

    Gymnasium's free camera stays where the episode started; here it follows the subtree of the
    config's ``trackbodyid`` (the root body where the config names none), at the config's distance
    and elevation (MuJoCo's ``visual/global`` defaults otherwise), so both engines are filmed alike.
    """
    entry_point = gym.spec(get_task(task).mujoco_id).entry_point
    assert isinstance(entry_point, str)  # gymnasium registers its MuJoCo tasks by "module:Class"
    config = importlib.import_module(entry_point.split(":")[0]).DEFAULT_CAMERA_CONFIG
    return Camera(
        track_body=int(config.get("trackbodyid", 1)),
        distance=float(config.get("distance", model.stat.extent)),
        azimuth=float(config.get("azimuth", model.vis.global_.azimuth)),
        elevation=float(config.get("elevation", model.vis.global_.elevation)),
        fovy=float(model.vis.global_.fovy),
    )


def subtree(model: mujoco.MjModel, body: int) -> list[int]:
    """``body`` and every body below it (MuJoCo's ``subtree_com`` averages over these)."""
    inside = [body]
    for b in range(body + 1, model.nbody):  # MuJoCo numbers a body after its parent
        if model.body_parentid[b] in inside and b != 0:
            inside.append(b)
    return inside


class PyBulletTwinEnv(gym.Env):
    """The PyBullet twin of a v5 MuJoCo task.

    :param task: task name (one of :data:`~shaprl_ray.vocab.TASKS`).
    :param substeps: PyBullet steps per MuJoCo timestep (default: the task's, :class:`~shaprl_ray.tasks.spec.Twin`).
    :param hold: PyBullet steps per ``stepSimulation`` call (default: the task's).
    :param engine_parameters: overrides of Bullet's settings (:func:`~shaprl_ray.envs.bullet.engine_parameters`
        and the task's), e.g. ``{"numSolverIterations": 50}``.
    :param rotor_limits: whether geared joints have their limits on their rotors (default: the task's).
    :param physics: relative scales of named physics parameters, e.g. ``{"mass": 1.05}``.
    :param render_mode: ``"rgb_array"`` to render frames, None (default) not to.
    :param width: width of a rendered frame, pixels.
    :param height: height of a rendered frame, pixels.
    """

    metadata = {"render_modes": ["rgb_array"]}  # noqa: RUF012  # gymnasium's Env declares it an instance attribute

    def __init__(
        self,
        task: str,
        substeps: int | None = None,
        hold: int | None = None,
        engine_parameters: dict[str, float] | None = None,
        rotor_limits: bool | None = None,
        physics: dict[str, float] | None = None,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
    ) -> None:
        if render_mode is not None:
            check_name("render mode", render_mode, self.metadata["render_modes"])
        self.spec_task = get_task(task)
        self.model = mujoco_model(task)
        if physics:
            check_physics(physics)  # the twin's engine reads masses, frictions and gears only
            scale_physics(self.model, physics)
        self.bullet = twin_engine(task, self.model, substeps, hold, engine_parameters, rotor_limits)
        self.kinematics = Kinematics(self.spec_task, self.model)
        self.frame_skip = self.spec_task.frame_skip
        self.dt = float(self.model.opt.timestep) * self.frame_skip
        self.init_qpos = self.model.qpos0.copy()
        self.init_qvel = np.zeros(self.model.nv)
        obs_size = self.spec_task.observe(self.kinematics.state(self.init_qpos, self.init_qvel)).shape[0]
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_size,), dtype=np.float64)
        low, high = self.model.actuator_ctrlrange.T.astype(np.float32)
        self.action_space = spaces.Box(low=low, high=high, dtype=np.float32)
        # Gymnasium's MuJoCo tasks declare their control rate as render_fps; it differs per task here.
        self.metadata = {**self.metadata, "render_fps": int(np.round(1.0 / self.dt))}
        self.render_mode, self.width, self.height = render_mode, width, height
        self.camera = default_camera(task, self.model)
        if render_mode is not None:
            self._colour_links()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        qpos, qvel = self.spec_task.reset_noise(
            self.np_random, self.init_qpos, self.init_qvel, self.spec_task.reset_noise_scale
        )
        self.set_state(qpos, qvel)
        return self._observation(), self.spec_task.reset_info(self._state(), self.init_qpos)

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Set MuJoCo's generalized state (like ``MujocoEnv.set_state``)."""
        self.bullet.set_state(qpos, qvel)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The current (qpos, qvel) in MuJoCo's coordinates."""
        return self.bullet.get_state()

    def step(self, action: np.ndarray):
        before = self._state()
        self.bullet.step(action, self.frame_skip)
        after, task = self._state(), self.spec_task
        reward, info = task.step_reward(before, after, action, self.dt, self.init_qpos)
        return task.observe(after), reward, task.is_terminated(after), False, info

    def _state(self) -> State:
        """The task's state now: the twin's (qpos, qvel) and the bodies the task reads."""
        return self.kinematics.state(self.bullet.qpos, self.bullet.qvel)

    def _observation(self) -> np.ndarray:
        return self.spec_task.observe(self._state())

    def render(self) -> np.ndarray | None:
        """The current frame, (height, width, 3) uint8, from :attr:`camera`; None without a render mode."""
        if self.render_mode is None:
            return None
        target = self._tracked_point()
        cid = self.bullet.client
        view = pybullet.computeViewMatrix(
            self.camera.eye(target).tolist(), target.tolist(), [0.0, 0.0, 1.0], physicsClientId=cid
        )
        projection = pybullet.computeProjectionMatrixFOV(
            self.camera.fovy, self.width / self.height, 0.01, 100.0, physicsClientId=cid
        )
        _, _, rgba, _, _ = pybullet.getCameraImage(
            self.width, self.height, view, projection, renderer=pybullet.ER_TINY_RENDERER, physicsClientId=cid
        )
        return np.reshape(np.asarray(rgba, dtype=np.uint8), (self.height, self.width, 4))[:, :, :3].copy()

    def _tracked_point(self) -> np.ndarray:
        """Centre of mass of the camera's body subtree (MuJoCo's ``subtree_com``), world frame."""
        positions = self.bullet.body_positions()
        bodies = [b for b in subtree(self.model, self.camera.track_body) if self.model.body(b).name in positions]
        masses = np.array([self.model.body_mass[b] for b in bodies])
        points = np.array([positions[self.model.body(b).name] for b in bodies])
        return np.asarray(masses @ points / masses.sum())

    def _colour_links(self) -> None:
        """Each link in its MuJoCo body's first geom colour (PyBullet draws every shape white)."""
        m = self.model
        for name, link in self.bullet.body_links().items():
            geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == m.body(name).id]
            if geoms:
                rgba = m.geom_rgba[geoms[0]].tolist()
                pybullet.changeVisualShape(self.bullet.robot, link, rgbaColor=rgba, physicsClientId=self.bullet.client)

    def close(self) -> None:
        self.bullet.close()
