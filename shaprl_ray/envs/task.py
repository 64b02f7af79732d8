"""Each task's definition, written once, as functions of the generalized state.

Gymnasium's v5 MuJoCo environments define their observation, reward, termination and reset noise
in terms of MuJoCo's ``qpos`` and ``qvel``. This module restates those definitions as pure
functions of ``(qpos, qvel, action)`` so that the PyBullet twin, which produces the same
generalized state from another engine, computes exactly the same quantities. The test suite
proves that these functions reproduce gymnasium's own observations, rewards and terminations.

============================  ======================================================================
Task                          Definition (gymnasium v5 defaults)
============================  ======================================================================
InvertedPendulum              obs = [qpos, qvel] (4); reward = 1 while alive; terminated when
                              |qpos[1]| > 0.2 or the observation is not finite; dt = 0.02 x 2;
                              reset noise U(-0.01, 0.01) on qpos and qvel.
HalfCheetah                   obs = [qpos[1:], qvel] (17); reward = x velocity - 0.1 |a|^2; never
                              terminates; dt = 0.01 x 5; reset noise U(-0.1, 0.1) on qpos,
                              N(0, 0.1^2) on qvel.
Hopper                        obs = [qpos[1:], clip(qvel, -10, 10)] (11); reward = x velocity + 1
                              (healthy) - 1e-3 |a|^2; terminated when unhealthy: z <= 0.7, |angle|
                              >= 0.2 or any |state[2:]| >= 100; dt = 0.002 x 4; reset noise
                              U(-5e-3, 5e-3) on qpos and qvel.
Walker2d                      obs = [qpos[1:], clip(qvel, -10, 10)] (17); reward = x velocity + 1
                              (healthy) - 1e-3 |a|^2; terminated when z outside (0.8, 2.0) or
                              angle outside (-1, 1); dt = 0.002 x 4; reset noise U(-5e-3, 5e-3).
============================  ======================================================================

All tasks are truncated at 1000 steps by gymnasium's ``TimeLimit``.

``info`` carries gymnasium v5's keys, so a user can see which reward term differs between engines:

============================  ======================================================================
Task                          step info (reset info)
============================  ======================================================================
InvertedPendulum              reward_survive (none)
HalfCheetah                   x_position, x_velocity, reward_forward, reward_ctrl (x_position)
Hopper, Walker2d              x_position, z_distance_from_origin, x_velocity, reward_forward,
                              reward_ctrl, reward_survive (x_position, z_distance_from_origin)
============================  ======================================================================
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from shaprl_ray.errors import check_name
from shaprl_ray.vocab import env_id


# --- reward terms ------------------------------------------------------------------------------
def control_cost(action: np.ndarray, weight: float) -> float:
    """Quadratic action penalty ``weight * sum(action^2)``, in gymnasium's arithmetic (float32 for float32 actions)."""
    return weight * np.sum(np.square(action))


# --- observations --------------------------------------------------------------------------------
def full_state_observation(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    return np.concatenate([qpos, qvel]).ravel()


def locomotion_observation(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    """qpos without the root x (the reward integrates it), then qvel."""
    return np.concatenate([qpos[1:], qvel]).ravel()


def clipped_locomotion_observation(qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
    return np.concatenate([qpos[1:], np.clip(qvel, -10.0, 10.0)]).ravel()


# --- termination ---------------------------------------------------------------------------------
def pendulum_fell(qpos: np.ndarray, qvel: np.ndarray) -> bool:
    obs = full_state_observation(qpos, qvel)
    return bool(not np.isfinite(obs).all() or abs(obs[1]) > 0.2)


def never(qpos: np.ndarray, qvel: np.ndarray) -> bool:
    return False


def hopper_unhealthy(qpos: np.ndarray, qvel: np.ndarray) -> bool:
    z, angle = qpos[1], qpos[2]
    state = np.concatenate([qpos, qvel])[2:]
    healthy = bool(np.all((state > -100.0) & (state < 100.0))) and 0.7 < z < np.inf and -0.2 < angle < 0.2
    return not healthy


def walker_unhealthy(qpos: np.ndarray, qvel: np.ndarray) -> bool:
    z, angle = qpos[1], qpos[2]
    return not (0.8 < z < 2.0 and -1.0 < angle < 1.0)


# --- reset noise ---------------------------------------------------------------------------------
def uniform_noise(rng: np.random.Generator, qpos0: np.ndarray, qvel0: np.ndarray, scale: float):
    """Gymnasium's reset noise for most tasks: U(-scale, scale) on qpos, then on qvel."""
    qpos = qpos0 + rng.uniform(low=-scale, high=scale, size=qpos0.shape[0])
    qvel = qvel0 + rng.uniform(low=-scale, high=scale, size=qvel0.shape[0])
    return qpos, qvel


def cheetah_noise(rng: np.random.Generator, qpos0: np.ndarray, qvel0: np.ndarray, scale: float):
    """HalfCheetah's reset noise: U(-scale, scale) on qpos, N(0, scale^2) on qvel."""
    qpos = qpos0 + rng.uniform(low=-scale, high=scale, size=qpos0.shape[0])
    qvel = qvel0 + scale * rng.standard_normal(qvel0.shape[0])
    return qpos, qvel


@dataclass(frozen=True)
class TaskSpec:
    """One task's definition, independent of the physics engine."""

    name: str
    """The study's task name (one of :data:`~shaprl_ray.vocab.TASKS`)."""
    xml_file: str
    """The MJCF file gymnasium ships (in ``gymnasium/envs/mujoco/assets``)."""
    frame_skip: int
    """Physics steps per environment step."""
    observe: Callable[[np.ndarray, np.ndarray], np.ndarray]
    """(qpos, qvel) -> observation vector."""
    is_terminated: Callable[[np.ndarray, np.ndarray], bool]
    """(qpos, qvel) -> whether the episode ends."""
    forward_weight: float
    """Weight of the forward-velocity reward (0 for tasks without one)."""
    healthy_reward: float
    """Reward per step while not terminated (InvertedPendulum: 1)."""
    ctrl_cost_weight: float
    """Weight of the quadratic control cost."""
    reset_noise: Callable
    """(rng, qpos0, qvel0, scale) -> initial (qpos, qvel)."""
    reset_noise_scale: float
    """Scale of the reset noise."""

    @property
    def mujoco_id(self) -> str:
        """Gymnasium's own MuJoCo environment id."""
        return env_id(self.name, "mujoco")

    @property
    def pybullet_id(self) -> str:
        """The PyBullet twin's environment id."""
        return env_id(self.name, "pybullet")

    @property
    def xml_path(self) -> Path:
        import gymnasium.envs.mujoco as gym_mujoco

        return Path(gym_mujoco.__file__).parent / "assets" / self.xml_file

    def step_reward(
        self,
        qpos_before: np.ndarray,
        qpos_after: np.ndarray,
        qvel_after: np.ndarray,
        action,
        dt: float,
        init_qpos: np.ndarray,
    ) -> tuple[float, dict[str, Any]]:
        """Reward of one environment step and gymnasium v5's step ``info`` with its terms.

        :param init_qpos: the model's ``qpos0`` (``z_distance_from_origin`` is measured from it).
        """
        if not self.forward_weight:  # InvertedPendulum: 1 while the pole stands, as an int
            survive = int(not self.is_terminated(qpos_after, qvel_after))
            return survive, {"reward_survive": survive}
        x_velocity = (qpos_after[0] - qpos_before[0]) / dt
        info: dict[str, Any] = {"x_position": qpos_after[0]}
        if self.healthy_reward:
            info["z_distance_from_origin"] = qpos_after[1] - init_qpos[1]
        info["x_velocity"] = x_velocity
        info["reward_forward"] = self.forward_weight * x_velocity
        info["reward_ctrl"] = -control_cost(action, self.ctrl_cost_weight)
        reward = info["reward_forward"] + info["reward_ctrl"]
        if self.healthy_reward:
            info["reward_survive"] = (not self.is_terminated(qpos_after, qvel_after)) * self.healthy_reward
            reward = info["reward_forward"] + info["reward_survive"] + info["reward_ctrl"]
        return reward, info

    def reset_info(self, qpos: np.ndarray, init_qpos: np.ndarray) -> dict[str, Any]:
        """Gymnasium v5's ``info`` of ``reset()`` at ``qpos`` (``init_qpos``: the model's ``qpos0``)."""
        if not self.forward_weight:
            return {}
        info: dict[str, Any] = {"x_position": qpos[0]}
        if self.healthy_reward:
            info["z_distance_from_origin"] = qpos[1] - init_qpos[1]
        return info


TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec(
            "InvertedPendulum",
            "inverted_pendulum.xml",
            2,
            full_state_observation,
            pendulum_fell,
            0.0,
            1.0,
            0.0,
            uniform_noise,
            0.01,
        ),
        TaskSpec(
            "HalfCheetah",
            "half_cheetah.xml",
            5,
            locomotion_observation,
            never,
            1.0,
            0.0,
            0.1,
            cheetah_noise,
            0.1,
        ),
        TaskSpec(
            "Hopper",
            "hopper.xml",
            4,
            clipped_locomotion_observation,
            hopper_unhealthy,
            1.0,
            1.0,
            1e-3,
            uniform_noise,
            5e-3,
        ),
        TaskSpec(
            "Walker2d",
            "walker2d_v5.xml",
            4,
            clipped_locomotion_observation,
            walker_unhealthy,
            1.0,
            1.0,
            1e-3,
            uniform_noise,
            5e-3,
        ),
    )
}


def get_task(name: str) -> TaskSpec:
    """The :class:`TaskSpec` called ``name``; an :class:`~shaprl_ray.errors.UnknownNameError` otherwise."""
    return TASKS[check_name("task", name, TASKS)]
