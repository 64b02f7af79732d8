"""The four twin tasks, in MuJoCo (gymnasium's own v5 environments) and PyBullet (our twins).

Importing this package registers the PyBullet twins with gymnasium::

    import gymnasium as gym
    import shaprl_ray.envs
    env = gym.make("shaprl/HopperPyBullet-v5")

Use :func:`make_env` to go from the study's names (task, engine) to environments; the names
themselves, the gymnasium ids (:func:`~shaprl_ray.vocab.env_id`) and a direction's engines
(:func:`~shaprl_ray.vocab.engines_of`) are the vocabulary's.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import gymnasium as gym
import mujoco

from shaprl_ray.envs.physics import PHYSICS_PARAMETERS, scale_physics
from shaprl_ray.envs.task import TASKS, get_task
from shaprl_ray.vocab import DIRECTIONS, ENGINES, engines_of, env_id

MAX_EPISODE_STEPS = 1000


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

__all__ = ["DIRECTIONS", "ENGINES", "PHYSICS_PARAMETERS", "TASKS", "engines_of", "env_id", "get_task", "make_env"]
