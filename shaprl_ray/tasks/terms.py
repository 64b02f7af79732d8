"""Definition pieces several tasks share, in gymnasium v5's arithmetic (so the results match to the bit)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from shaprl_ray.tasks.spec import State


def control_cost(action: np.ndarray, weight: float) -> float:
    """Quadratic action penalty ``weight * sum(action^2)`` (float32 for float32 actions, as gymnasium's)."""
    return weight * np.sum(np.square(action))


def full_state_observation(state: State) -> np.ndarray:
    """[qpos, qvel]."""
    return np.concatenate([state.qpos, state.qvel]).ravel()


def locomotion_observation(state: State) -> np.ndarray:
    """qpos without the root x (the reward integrates it), then qvel."""
    return np.concatenate([state.qpos[1:], state.qvel]).ravel()


def clipped_locomotion_observation(state: State) -> np.ndarray:
    """qpos without the root x, then qvel clipped to [-10, 10]."""
    return np.concatenate([state.qpos[1:], np.clip(state.qvel, -10.0, 10.0)]).ravel()


def no_reset_info(state: State, init_qpos: np.ndarray) -> dict[str, Any]:
    """The ``reset()`` info of a task that reports nothing there."""
    return {}


def uniform_noise(
    rng: np.random.Generator, qpos0: np.ndarray, qvel0: np.ndarray, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Gymnasium's reset noise for most tasks: U(-scale, scale) on qpos, then on qvel."""
    qpos = qpos0 + rng.uniform(low=-scale, high=scale, size=qpos0.shape[0])
    qvel = qvel0 + rng.uniform(low=-scale, high=scale, size=qvel0.shape[0])
    return qpos, qvel


def forward_reward(
    before: State,
    after: State,
    action: np.ndarray,
    dt: float,
    init_qpos: np.ndarray,
    *,
    ctrl_cost_weight: float,
    unhealthy: Callable[[State], bool] | None = None,
) -> tuple[float, dict[str, Any]]:
    """A planar runner's reward: forward velocity of the root, less the control cost, plus 1 while
    not ``unhealthy`` (None: a runner that cannot fall, no survival term), and gymnasium v5's step
    ``info`` with its terms. Declarations bind the keywords (``functools.partial``).

    :param init_qpos: the model's ``qpos0`` (``z_distance_from_origin`` is measured from it).
    """
    x_velocity = (after.qpos[0] - before.qpos[0]) / dt
    info: dict[str, Any] = {"x_position": after.qpos[0]}
    if unhealthy is not None:
        info["z_distance_from_origin"] = after.qpos[1] - init_qpos[1]
    info["x_velocity"] = x_velocity
    info["reward_forward"] = 1.0 * x_velocity
    info["reward_ctrl"] = -control_cost(action, ctrl_cost_weight)
    if unhealthy is None:
        return info["reward_forward"] + info["reward_ctrl"], info
    info["reward_survive"] = (not unhealthy(after)) * 1.0
    return info["reward_forward"] + info["reward_survive"] + info["reward_ctrl"], info


def forward_reset_info(state: State, init_qpos: np.ndarray, *, falls: bool) -> dict[str, Any]:
    """Gymnasium v5's ``reset()`` info of a planar runner (with its height for one that ``falls``)."""
    info: dict[str, Any] = {"x_position": state.qpos[0]}
    if falls:
        info["z_distance_from_origin"] = state.qpos[1] - init_qpos[1]
    return info
