"""Every task, declared once: one module per task in this package holds all the project knows about it.

A declaration (``shaprl_ray/tasks/<task>.py``, a :class:`~shaprl_ray.tasks.spec.TaskSpec` called
``TASK``) holds the task's definition (observation, reward, termination, reset, as functions of
MuJoCo's state), its gymnasium ids per testbed, its twin's settings, the paper's PyBullet
environment and how it differs from v5, its random-policy return and its datasheet regimes.
Everything else reads the declarations: the vocabulary's task names and ids
(:mod:`shaprl_ray.vocab`), the environments' registration (:mod:`shaprl_ray.envs`), the
analysis's random returns, the datasheet, the docs. Adding a task is adding its module (with the
next free ``code``) and its tests.

Nothing here imports an engine: the analysis reads the declarations without loading MuJoCo or
PyBullet. The engines' parts (models, the twin, the paper's ports) are in :mod:`shaprl_ray.envs`.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Mapping
from types import MappingProxyType

from shaprl_ray.errors import check_name
from shaprl_ray.tasks.spec import Difference, PyBulletGym, Regimes, State, TaskSpec, Twin, never


def _declarations() -> tuple[TaskSpec, ...]:
    """The ``TASK`` of every module of this package, in the order of their codes."""
    found = []
    for module in pkgutil.iter_modules(__path__):
        declared = getattr(importlib.import_module(f"{__name__}.{module.name}"), "TASK", None)
        if isinstance(declared, TaskSpec):
            found.append(declared)
    found.sort(key=lambda spec: spec.code)
    codes = [spec.code for spec in found]
    if codes != list(range(len(found))):
        raise RuntimeError(f"task codes must be 0..{len(found) - 1}, each once; the declarations have {codes}")
    return tuple(found)


#: Task name -> its declaration, in the order of the task codes.
SPECS: Mapping[str, TaskSpec] = MappingProxyType({spec.name: spec for spec in _declarations()})


def get_task(name: str) -> TaskSpec:
    """The declaration of task ``name``; an :class:`~shaprl_ray.errors.UnknownNameError` otherwise."""
    return SPECS[check_name("task", name, SPECS)]


__all__ = ["SPECS", "Difference", "PyBulletGym", "Regimes", "State", "TaskSpec", "Twin", "get_task", "never"]
