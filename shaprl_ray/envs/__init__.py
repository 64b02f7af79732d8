"""The four twin tasks, in MuJoCo (gymnasium's own v5 environments) and PyBullet (our twins).

Importing this package registers the PyBullet twins with gymnasium::

    import gymnasium as gym
    import shaprl_ray.envs
    env = gym.make("shaprl/HopperPyBullet-v5")

Use :func:`env_id` / :func:`make_env` to go from the study's names (task, engine) to environments,
and :func:`engines_of` to go from a transfer direction to its (source, target) engines. The twins'
physics has a version, :data:`TWIN_VERSION` (history in :mod:`shaprl_ray.envs.twin`): the ids stay
the same across versions, so every result records it.
"""

from __future__ import annotations

import warnings
from typing import Mapping

import gymnasium as gym
import mujoco

from shaprl_ray.envs.physics import PHYSICS_PARAMETERS, scale_physics
from shaprl_ray.envs.task import TASKS, get_task
from shaprl_ray.envs.twin import TWIN_VERSION

ENGINES = ("mujoco", "pybullet")
DIRECTIONS = {"mj2pb": ("mujoco", "pybullet"), "pb2mj": ("pybullet", "mujoco")}
MAX_EPISODE_STEPS = 1000


def _check(name: str, value: str, valid) -> None:
    if value not in valid:
        raise ValueError(f"unknown {name} {value!r}; valid {name}s: {', '.join(valid)}")


def env_id(task: str, engine: str) -> str:
    """Gymnasium id of ``task`` (e.g. ``"Hopper"``) in ``engine`` (``"mujoco"`` or ``"pybullet"``)."""
    spec = get_task(task)
    _check("engine", engine, ENGINES)
    return spec.mujoco_id if engine == "mujoco" else spec.pybullet_id


def engines_of(direction: str) -> tuple[str, str]:
    """(source engine, target engine) of a transfer direction (``"mj2pb"`` or ``"pb2mj"``)."""
    _check("direction", direction, tuple(DIRECTIONS))
    return DIRECTIONS[direction]


def make_env(task: str, engine: str, physics: Mapping[str, float] | None = None, **kwargs) -> gym.Env:
    """Make ``task`` in ``engine`` with the v5 defaults (1000-step time limit included).

    :param physics: relative scales of named physics parameters (:data:`PHYSICS_PARAMETERS`),
        e.g. ``{"friction": 0.95}``; None keeps the task's own physics.
    """
    if engine == "pybullet" or not physics:
        if physics:
            kwargs["physics"] = dict(physics)
        return gym.make(env_id(task, engine), **kwargs)
    env = gym.make(env_id(task, engine), **kwargs)
    scale_physics(env.unwrapped.model, physics)
    return env


def _mujoco_warning(message: str) -> None:
    # gymnasium's half_cheetah.xml uses the deprecated `settotalmass`; MuJoCo would print that on
    # every load and append it to MUJOCO_LOG.TXT in the working directory. Other warnings surface.
    if "settotalmass" not in message:
        warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


def _register() -> None:
    for spec in TASKS.values():
        if spec.pybullet_id not in gym.registry:
            gym.register(
                id=spec.pybullet_id,
                entry_point="shaprl_ray.envs.twin:PyBulletTwinEnv",
                max_episode_steps=MAX_EPISODE_STEPS,
                kwargs={"task": spec.name},
            )


mujoco.set_mju_user_warning(_mujoco_warning)
_register()

__all__ = ["DIRECTIONS", "ENGINES", "PHYSICS_PARAMETERS", "TASKS", "TWIN_VERSION", "engines_of", "env_id", "get_task",
           "make_env"]
