"""PyBullet twins of gymnasium's v5 MuJoCo tasks, registered as ``shaprl/<Task>PyBullet-v5``.

=====================  =========================================================================
Property               Twin of ``<Task>-v5`` (see :mod:`shaprl_ray.envs.task` for each task)
=====================  =========================================================================
Observation            the v5 task's vector from (qpos, qvel) in MuJoCo's joint order; the same
                       Box (shape, dtype float64, bounds -inf..inf) as the MuJoCo task.
Action                 the MuJoCo task's Box (ctrlrange, float32); ctrl clipped to ctrlrange
                       times the motor gear, applied as joint torque.
Reward, termination    the task's functions of (qpos, qvel, action), shared with the MuJoCo side.
Control period         dt = opt.timestep x frame_skip of the v5 task.
Reset                  qpos0 and zero velocity plus the v5 task's reset noise, drawn from the
                       env's ``np_random`` exactly as gymnasium draws it (same seed, same start).
Time limit             1000 steps (``TimeLimit`` from the registration).
Physics                :class:`shaprl_ray.envs.bullet.BulletModel` built from MuJoCo's compiled
                       model of the same MJCF file; its docstring lists what differs.
Parameters             ``task``; ``substeps`` (PyBullet steps per MuJoCo timestep); ``physics``
                       (relative scales, see :mod:`shaprl_ray.envs.physics`).
=====================  =========================================================================
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from shaprl_ray.envs.bullet import BulletModel
from shaprl_ray.envs.physics import scale_physics
from shaprl_ray.envs.task import get_task

# PyBullet steps per MuJoCo timestep: MuJoCo's RK4 at 0.02 s (InvertedPendulum) and Euler at
# 0.01 s (HalfCheetah) need finer steps in Bullet's first-order integrator to stay comparable.
DEFAULT_SUBSTEPS = {"InvertedPendulum": 4, "HalfCheetah": 2, "Hopper": 1, "Walker2d": 1}


class PyBulletTwinEnv(gym.Env):
    """The PyBullet twin of a v5 MuJoCo task.

    :param task: task name (``InvertedPendulum``, ``HalfCheetah``, ``Hopper``, ``Walker2d``).
    :param substeps: PyBullet steps per MuJoCo timestep (default: :data:`DEFAULT_SUBSTEPS`).
    :param physics: relative scales of named physics parameters, e.g. ``{"mass": 1.05}``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, task: str, substeps: int | None = None, physics: dict[str, float] | None = None) -> None:
        self.spec_task = get_task(task)
        self.mj_model = mujoco.MjModel.from_xml_path(str(self.spec_task.xml_path))
        if physics:
            scale_physics(self.mj_model, physics)
        self.engine = BulletModel(self.mj_model, substeps or DEFAULT_SUBSTEPS[task])
        self.frame_skip = self.spec_task.frame_skip
        self.dt = float(self.mj_model.opt.timestep) * self.frame_skip
        self.init_qpos = self.mj_model.qpos0.copy()
        self.init_qvel = np.zeros(self.mj_model.nv)
        obs_size = self.spec_task.observe(self.init_qpos, self.init_qvel).shape[0]
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_size,), dtype=np.float64)
        low, high = self.mj_model.actuator_ctrlrange.T.astype(np.float32)
        self.action_space = spaces.Box(low=low, high=high, dtype=np.float32)
        self._qpos, self._qvel = self.init_qpos.copy(), self.init_qvel.copy()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        qpos, qvel = self.spec_task.reset_noise(
            self.np_random, self.init_qpos, self.init_qvel, self.spec_task.reset_noise_scale
        )
        self.set_state(qpos, qvel)
        return self._observation(), {}

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Set MuJoCo's generalized state (like ``MujocoEnv.set_state``)."""
        self.engine.set_state(qpos, qvel)
        self._qpos, self._qvel = self.engine.get_state()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The current (qpos, qvel) in MuJoCo's coordinates."""
        return self._qpos.copy(), self._qvel.copy()

    def step(self, action: np.ndarray):
        qpos_before = self._qpos
        self.engine.step(action, self.frame_skip)
        self._qpos, self._qvel = self.engine.get_state()
        task = self.spec_task
        reward = task.reward(qpos_before, self._qpos, self._qvel, action, self.dt)
        terminated = task.is_terminated(self._qpos, self._qvel)
        return self._observation(), reward, terminated, False, {"x_position": float(self._qpos[0])}

    def _observation(self) -> np.ndarray:
        return self.spec_task.observe(self._qpos, self._qvel)

    def close(self) -> None:
        self.engine.close()
