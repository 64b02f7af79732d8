"""A testbed's sides as environments: any gymnasium id or entry point, with kwargs and perturbed physics.

A :class:`~shaprl_ray.vocab.Side` names a registered id (``"Hopper-v5"``), gymnasium's
``"module:Id"`` (the module registers the id when imported) or an entry point ``"module:Class"``,
which :func:`resolve` registers under that very name. :func:`make_side` makes it with its kwargs
and, for a ``perturbed`` side, wraps it in :class:`PerturbedPhysics`, which applies the scales to
the MuJoCo model at every reset. :func:`check_testbed` makes both sides of every task before a
study trains and refuses, in one line, an id that cannot be made, spaces that differ, or a scale
the model has nothing to apply to::

    from shaprl_ray.vocab import Side
    env = make_side(Side("Hopper-v5", perturbed={"friction": 0.5, "mass": 1.2}))
"""

from __future__ import annotations

import difflib
import importlib
from collections.abc import Iterable
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from shaprl_ray.envs.physics import NominalPhysics, absent_parameters, check_physics, scale_physics
from shaprl_ray.errors import StudyError
from shaprl_ray.vocab import PERTURBATIONS, Side, Testbed


def resolve(env_id: str) -> gym.envs.registration.EnvSpec:
    """The registered spec of ``env_id``, registering an entry point ``"module:Class"`` first.

    Raises :class:`StudyError` naming the closest registered ids for an id that is neither
    registered nor importable.
    """
    if env_id in gym.registry:
        return gym.registry[env_id]
    if ":" in env_id:
        module_name, name = env_id.split(":", 1)
        try:
            module = importlib.import_module(module_name)
        except ImportError as exc:
            raise StudyError(f"{env_id}: cannot import {module_name!r} ({exc})") from None
        if name in gym.registry:  # gymnasium's "module:Id": importing the module registered the id
            return gym.registry[name]
        target = getattr(module, name, None)
        if isinstance(target, type) and issubclass(target, gym.Env):
            gym.register(id=env_id, entry_point=env_id)  # gymnasium loads "module:Class" itself
            return gym.registry[env_id]
        raise StudyError(f"{env_id}: {module_name} has no gymnasium.Env class or registered id {name!r}")
    close = difflib.get_close_matches(env_id, list(gym.registry), n=3, cutoff=0.6)
    hint = f"; close names: {', '.join(close)}" if close else ""
    raise StudyError(f"{env_id}: not a registered gymnasium id nor a 'module:Class' entry point{hint}")


class PerturbedPhysics(gym.Wrapper):
    """A MuJoCo environment whose model is scaled by ``scales`` (:func:`scale_physics`) at every reset,
    from the model's own values, so the scales never compound.

    :param scales: relative scales of :data:`~shaprl_ray.vocab.PERTURBATIONS`, e.g. ``{"mass": 1.2}``
    """

    def __init__(self, env: gym.Env, scales: dict[str, float]) -> None:
        super().__init__(env)
        model = getattr(env.unwrapped, "model", None)
        if not isinstance(model, mujoco.MjModel):
            raise StudyError(
                f"{env.spec.id if env.spec else env}: perturbed needs a MuJoCo environment (it has no mjModel)"
            )
        absent = absent_parameters(model, scales)
        if absent:
            raise StudyError(
                f"{env.spec.id if env.spec else env}: its MuJoCo model has no {', '.join(absent)} to scale"
            )
        self.scales, self.nominal = dict(scales), NominalPhysics(model)

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        model = self.env.unwrapped.model  # type: ignore[attr-defined]
        self.nominal.restore(model)
        scale_physics(model, self.scales)
        return self.env.reset(**kwargs)


def make_side(side: Side, **kwargs: Any) -> gym.Env:
    """The environment of ``side``: its id made with its kwargs (and ``kwargs``), perturbed where it says."""
    env = gym.make(resolve(side.id), **{**side.kwargs, **kwargs})
    if side.perturbed:
        env = PerturbedPhysics(env, dict(side.perturbed))
    return env


def check_testbed(testbed: Testbed, tasks: Iterable[str]) -> None:
    """Make both sides of each of ``tasks`` and raise :class:`StudyError` with one line unless their
    observation and action spaces match (type, shape, dtype and bounds)."""
    for task in tasks:
        made = {}
        for name, side in testbed.tasks[task].items():
            try:
                check_physics(side.perturbed, PERTURBATIONS)
                made[name] = make_side(side)
            except StudyError as exc:
                raise StudyError(f"testbed.{task}.{name}: {exc}") from None
            except Exception as exc:  # the environment's own constructor refused its kwargs
                raise StudyError(f"testbed.{task}.{name}: {side.describe()} cannot be made: {exc}") from None
        (a_name, a), (b_name, b) = made.items()
        try:
            for what in ("observation_space", "action_space"):
                difference = space_difference(getattr(a, what), getattr(b, what))
                if difference:
                    raise StudyError(
                        f"testbed.{task}: the {what}s differ: {difference} "
                        f"({a_name} {testbed.tasks[task][a_name].id}, {b_name} {testbed.tasks[task][b_name].id})"
                    )
        finally:
            a.close()
            b.close()


def space_difference(a: spaces.Space, b: spaces.Space) -> str | None:
    """How two spaces differ (type, shape, dtype, bounds, size), in words; None if they match."""
    if type(a) is not type(b):
        return f"{type(a).__name__} against {type(b).__name__}"
    if a.shape != b.shape:
        return f"shape {a.shape} against {b.shape}"
    if a.dtype != b.dtype:
        return f"dtype {a.dtype} against {b.dtype}"
    if isinstance(a, spaces.Box) and isinstance(b, spaces.Box):
        for bound in ("low", "high"):
            x, y = getattr(a, bound), getattr(b, bound)
            if not np.array_equal(x, y):
                i = int(np.flatnonzero(~np.isclose(x, y, equal_nan=True) | (np.isinf(x) != np.isinf(y)))[0])
                return f"{bound} bound {x.flat[i]:g} against {y.flat[i]:g} at index {i}"
    elif a != b:
        return f"{a} against {b}"
    return None
