"""PyBullet twins of gymnasium's v5 MuJoCo tasks, registered as ``shaprl/<Task>PyBullet-v5``.

=====================  =========================================================================
Property               Twin of ``<Task>-v5`` (see :mod:`shaprl_ray.envs.task` for each task)
=====================  =========================================================================
Observation            the v5 task's vector from (qpos, qvel) in MuJoCo's joint order; the same
                       Box (shape, dtype float64, bounds -inf..inf) as the MuJoCo task.
Action                 the MuJoCo task's Box (ctrlrange, float32); ctrl clipped to ctrlrange
                       times the motor gear, applied as joint torque.
Reward, termination    the task's functions of (qpos, qvel, action), shared with the MuJoCo side.
Info                   gymnasium v5's keys for ``step`` and ``reset`` (reward terms, x velocity).
Control period         dt = opt.timestep x frame_skip of the v5 task.
Reset                  qpos0 and zero velocity plus the v5 task's reset noise, drawn from the
                       env's ``np_random`` exactly as gymnasium draws it (same seed, same start);
                       nothing of the previous episode survives a reset.
Time limit             1000 steps (``TimeLimit`` from the registration).
Physics                :class:`shaprl_ray.envs.bullet.BulletModel` built from MuJoCo's compiled
                       model of the same MJCF file; its docstring lists what differs.
Parameters             ``task``; ``substeps`` (PyBullet steps per MuJoCo timestep); ``hold``
                       (PyBullet steps per ``stepSimulation`` call, over which damping and
                       springs are held); ``engine_parameters`` (overrides of
                       Bullet's settings); ``physics`` (relative scales, see
                       :mod:`shaprl_ray.envs.physics`).
Version                :data:`TWIN_VERSION`; record it with every result (the environment ids do
                       not change with it).
=====================  =========================================================================

Substeps and hold are a fidelity/speed knob, measured against MuJoCo in
``benchmarks/bench_twin_solvers.py`` (``benchmarks/results/twins_solvers.md``). The defaults
(:data:`DEFAULTS`):

================  ========  ====  =====  ======================================================
Task              substeps  hold  inner  why
================  ========  ====  =====  ======================================================
InvertedPendulum  2         4     1      MuJoCo's RK4 at 0.02 s needs finer first-order steps:
                                         after 20 steps 1 substep is 0.076 rad from MuJoCo, 2
                                         are 0.008, 4 are 0.006 at 1.3x the time; damping only
                                         (1 N s/m on a 10 kg cart): held over the env step; no
                                         armature, so no gears to iterate.
HalfCheetah       1         1     7      MuJoCo's own Euler step of 0.01 s; 2 or 4 substeps come
                                         at most 20% closer to MuJoCo after 20 steps, are further
                                         after one, and take 2-3x the time; springs of 60-240
                                         N m/rad are re-evaluated every step.
Hopper            1         4     5      Bullet's 2 ms step equals MuJoCo's; 2 or 4 substeps
                                         are no closer; damping only: one ``stepSimulation`` per
                                         env step.
Walker2d          1         4     1      as Hopper (2 or 4 substeps: 5% closer at 1.7-3x
                                         the time); its armature (0.01) is light against its links,
                                         so one sweep over the gears converges.
================  ========  ====  =====  ======================================================

"inner" is ``numNonContactInnerIterations``, the sequential-impulse sweeps over the gears and joint
limits per iteration: the fewest that bring the push-back from a joint limit, in the step after it
is crossed, within 2% of the converged solve (``datasheet.limit_response_error``: 1.2% for
HalfCheetah and Hopper, whose armature outweighs their light links; 40% and 26% with 2 sweeps).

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

from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from shaprl_ray.envs.bullet import BulletModel
from shaprl_ray.envs.physics import scale_physics
from shaprl_ray.envs.task import get_task

TWIN_VERSION = "2"

# Per task: PyBullet steps per MuJoCo timestep, PyBullet steps per stepSimulation call, and
# overrides of Bullet's settings (shaprl_ray.envs.bullet.engine_parameters); see the docstring.
DEFAULTS: dict[str, dict[str, Any]] = {
    "InvertedPendulum": {"substeps": 2, "hold": 4, "engine_parameters": {"numNonContactInnerIterations": 1}},
    "HalfCheetah": {"substeps": 1, "hold": 1, "engine_parameters": {"numNonContactInnerIterations": 7}},
    "Hopper": {"substeps": 1, "hold": 4, "engine_parameters": {"numNonContactInnerIterations": 5}},
    "Walker2d": {"substeps": 1, "hold": 4, "engine_parameters": {"numNonContactInnerIterations": 1}},
}


class PyBulletTwinEnv(gym.Env):
    """The PyBullet twin of a v5 MuJoCo task.

    :param task: task name (``InvertedPendulum``, ``HalfCheetah``, ``Hopper``, ``Walker2d``).
    :param substeps: PyBullet steps per MuJoCo timestep (default: :data:`DEFAULTS`).
    :param hold: PyBullet steps per ``stepSimulation`` call (default: :data:`DEFAULTS`).
    :param engine_parameters: overrides of Bullet's settings (:func:`~shaprl_ray.envs.bullet.engine_parameters`
        and the task's :data:`DEFAULTS`), e.g. ``{"numSolverIterations": 50}``.
    :param physics: relative scales of named physics parameters, e.g. ``{"mass": 1.05}``.
    """

    metadata = {"render_modes": []}  # noqa: RUF012  # gymnasium's Env declares it an instance attribute

    def __init__(
        self,
        task: str,
        substeps: int | None = None,
        hold: int | None = None,
        engine_parameters: dict[str, float] | None = None,
        physics: dict[str, float] | None = None,
    ) -> None:
        self.spec_task = get_task(task)
        self.model = mujoco.MjModel.from_xml_path(str(self.spec_task.xml_path))
        if physics:
            scale_physics(self.model, physics)
        default = DEFAULTS[task]
        self.bullet = BulletModel(
            self.model,
            substeps or default["substeps"],
            hold or default["hold"],
            default["engine_parameters"] | dict(engine_parameters or {}),
        )
        self.frame_skip = self.spec_task.frame_skip
        self.dt = float(self.model.opt.timestep) * self.frame_skip
        self.init_qpos = self.model.qpos0.copy()
        self.init_qvel = np.zeros(self.model.nv)
        obs_size = self.spec_task.observe(self.init_qpos, self.init_qvel).shape[0]
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(obs_size,), dtype=np.float64)
        low, high = self.model.actuator_ctrlrange.T.astype(np.float32)
        self.action_space = spaces.Box(low=low, high=high, dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        qpos, qvel = self.spec_task.reset_noise(
            self.np_random, self.init_qpos, self.init_qvel, self.spec_task.reset_noise_scale
        )
        self.set_state(qpos, qvel)
        return self._observation(), self.spec_task.reset_info(self.bullet.qpos, self.init_qpos)

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Set MuJoCo's generalized state (like ``MujocoEnv.set_state``)."""
        self.bullet.set_state(qpos, qvel)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The current (qpos, qvel) in MuJoCo's coordinates."""
        return self.bullet.get_state()

    def step(self, action: np.ndarray):
        qpos_before = self.bullet.qpos
        self.bullet.step(action, self.frame_skip)
        qpos, qvel = self.bullet.qpos, self.bullet.qvel
        task = self.spec_task
        reward, info = task.step_reward(qpos_before, qpos, qvel, action, self.dt, self.init_qpos)
        terminated = task.is_terminated(qpos, qvel)
        return self._observation(), reward, terminated, False, info

    def _observation(self) -> np.ndarray:
        return self.spec_task.observe(self.bullet.qpos, self.bullet.qvel)

    def close(self) -> None:
        self.bullet.close()
