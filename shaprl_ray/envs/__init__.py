"""The tasks in MuJoCo (gymnasium's own v5 environments) and PyBullet, in two testbeds.

The PyBullet side is the project's twin of each v5 task (testbed ``twin``) or, for the paper's
tasks, the paper's own pybullet-gym environment (testbed ``pybullet-gym``,
:mod:`shaprl_ray.envs.pybullet_gym`). Each task is declared once, in :mod:`shaprl_ray.tasks`.
Importing this package registers both with gymnasium, so a Ray worker that imports it can make
any id a plan names::

    import gymnasium as gym
    import shaprl_ray.envs
    env = gym.make("shaprl/HopperPyBullet-v5")      # the twin
    env = gym.make("shaprl/HopperPyBulletGym-v0")   # the paper's

Use :func:`make_env` to go from the study's names (task, engine, testbed) to environments; the
names themselves, the gymnasium ids (:func:`~shaprl_ray.vocab.env_id`) and a direction's engines
(:func:`~shaprl_ray.vocab.engines_of`) are the vocabulary's. The twins' physics has a version,
:data:`shaprl_ray.envs.twin.TWIN_VERSION` (with its history): the ids stay the same across
versions, so every result records it.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import mujoco
from gymnasium import spaces

import shaprl_ray.envs.pybullet_gym  # noqa: F401  (registers the paper's environments)
from shaprl_ray.envs.physics import PHYSICS_PARAMETERS, check_physics, scale_physics
from shaprl_ray.envs.testbed import make_side
from shaprl_ray.errors import StudyError, check_name
from shaprl_ray.tasks import SPECS, get_task
from shaprl_ray.vocab import ENGINES, TASKS, builtin_testbed, env_id


def base_env(env: gym.Env) -> Any:
    """``env`` under gymnasium's wrappers: gymnasium's ``MujocoEnv`` or the PyBullet twin.

    Typed loosely on purpose: the two engines' model, data and state accessors differ, and the
    tests and the datasheet read each one's own.
    """
    return env.unwrapped


def action_box(env: gym.Env) -> spaces.Box:
    """The task's action space: a Box of joint torques in every task here."""
    space = env.action_space
    if not isinstance(space, spaces.Box):
        raise TypeError(f"{env}: expected a Box action space, got {space}")
    return space


def make_env(
    task: str, engine: str, physics: Mapping[str, float] | None = None, testbed: str = "twin", **kwargs
) -> gym.Env:
    """Make ``task`` in ``engine`` of the built-in ``testbed`` with its registered defaults (the v5
    task's time limit): its :func:`~shaprl_ray.vocab.builtin_testbed` side, made as any declared
    side is (:func:`~shaprl_ray.envs.testbed.make_side`).

    :param physics: relative scales of named physics parameters (:data:`PHYSICS_PARAMETERS`),
        e.g. ``{"friction": 0.95}``; None keeps the task's own physics. The paper's PyBullet
        environments have no such scales (:class:`~shaprl_ray.errors.StudyError`).
    :param testbed: ``"twin"`` or ``"pybullet-gym"`` (:data:`~shaprl_ray.vocab.TESTBEDS`); MuJoCo
        is the same ``<Task>-v5`` in both
    """
    get_task(task)
    side = builtin_testbed(testbed).side(task, check_name("engine", engine, ENGINES))
    if physics:
        check_physics(physics)  # both engines' parameters; a declared side may perturb more (envs/testbed.py)
    if engine == "pybullet" and testbed == "pybullet-gym" and physics:
        raise StudyError(f"{side.id} has no physics scales (only the twin has them); cannot apply {dict(physics)}")
    if engine == "pybullet" and physics:
        kwargs["physics"] = dict(physics)
    env = make_side(side, **kwargs)
    if engine == "mujoco" and physics:
        scale_physics(base_env(env).model, physics)
    return env


def _mujoco_warning(message: str) -> None:
    # gymnasium's half_cheetah.xml uses the deprecated `settotalmass`; MuJoCo would print that on
    # every load and append it to MUJOCO_LOG.TXT in the working directory. Other warnings surface.
    if "settotalmass" not in message:
        warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


def _register() -> None:
    for spec in SPECS.values():
        if spec.twin.id not in gym.registry:
            gym.register(
                id=spec.twin.id,
                entry_point="shaprl_ray.envs.twin:PyBulletTwinEnv",
                max_episode_steps=gym.spec(spec.mujoco_id).max_episode_steps,  # the v5 task's time limit
                kwargs={"task": spec.name},
            )


mujoco.set_mju_user_warning(_mujoco_warning)
_register()


__all__ = ["PHYSICS_PARAMETERS", "TASKS", "action_box", "base_env", "env_id", "get_task", "make_env", "make_side"]
