"""A point mass on a damped spring, under two integrators: a user's own pair of simulators in miniature.

The same dynamics, ``x'' = -k x - c x' + u``, stepped by explicit Euler or by classical RK4: a
policy trained under one integrator meets slightly different physics under the other. It is the
worked example of a declared testbed (docs/custom-testbeds.md), named by its entry point::

    [testbed]
    name = "point-mass-integrators"
    [testbed.PointMass]
    a = { id = "shaprl_ray.envs.point_mass:PointMassEnv", kwargs = { integrator = "euler" } }
    b = { id = "shaprl_ray.envs.point_mass:PointMassEnv", kwargs = { integrator = "rk4" } }

========================  =====================================================================
Observation               ``Box(-inf, inf, (4,), float64)``: position (2) and velocity (2)
Action                    ``Box(-1, 1, (2,), float32)``: force on each axis
Reward                    ``-|x|^2 - 0.01 |u|^2`` per step (bring the mass to rest at the origin)
Start                     position uniform in ``[-1, 1]^2``, at rest
Episode                   ``episode_steps`` steps (truncated), never terminated
========================  =====================================================================
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from shaprl_ray.errors import check_name

INTEGRATORS = ("euler", "rk4")


class PointMassEnv(gym.Env):
    """See the module docstring.

    :param integrator: ``"euler"`` (explicit Euler) or ``"rk4"`` (classical Runge-Kutta)
    :param dt: integration step, seconds
    :param stiffness: spring constant k, 1/s^2
    :param damping: damping coefficient c, 1/s
    :param episode_steps: steps per episode
    """

    metadata = {"render_modes": []}  # noqa: RUF012  # gymnasium's Env declares it an instance attribute

    def __init__(
        self,
        integrator: str = "euler",
        dt: float = 0.1,
        stiffness: float = 4.0,
        damping: float = 0.2,
        episode_steps: int = 50,
    ) -> None:
        self.integrator = check_name("integrator", integrator, INTEGRATORS)
        self.dt, self.k, self.c, self.episode_steps = dt, stiffness, damping, episode_steps
        self.observation_space = spaces.Box(-np.inf, np.inf, (4,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.state = np.zeros(4)
        self.steps = 0

    def _derivative(self, state: np.ndarray, force: np.ndarray) -> np.ndarray:
        x, v = state[:2], state[2:]
        return np.concatenate([v, -self.k * x - self.c * v + force])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.state = np.concatenate([self.np_random.uniform(-1.0, 1.0, 2), np.zeros(2)])
        self.steps = 0
        return self.state.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        u = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        s, h = self.state, self.dt
        if self.integrator == "euler":
            self.state = s + h * self._derivative(s, u)
        else:
            k1 = self._derivative(s, u)
            k2 = self._derivative(s + h / 2 * k1, u)
            k3 = self._derivative(s + h / 2 * k2, u)
            k4 = self._derivative(s + h * k3, u)
            self.state = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.steps += 1
        reward = -float(self.state[:2] @ self.state[:2]) - 0.01 * float(u @ u)
        return self.state.copy(), reward, False, self.steps >= self.episode_steps, {}
