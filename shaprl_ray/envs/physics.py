"""Named physics parameters of a task, as relative scales of MuJoCo's compiled model.

Both engines take their physics from ``mujoco.MjModel`` (the twin is built from it), so one
function perturbs either: ``{"mass": 1.05}`` makes every body 5% heavier (inertias scale with
mass), ``friction`` scales every geom's sliding friction, ``gear`` every actuator's gear. A MuJoCo
environment may also scale ``damping`` (every joint's), ``gravity`` and ``timestep``
(:data:`~shaprl_ray.vocab.PERTURBATIONS`; the twin reads the first three only). A scale of 1
leaves the model unchanged.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import mujoco

from shaprl_ray.errors import StudyError, check_name
from shaprl_ray.vocab import PERTURBATIONS

#: The parameters both engines scale: S(theta)'s partial derivatives.
PHYSICS_PARAMETERS = ("mass", "friction", "gear")


def check_physics(scales: Mapping[str, float], names: Iterable[str] = PHYSICS_PARAMETERS) -> None:
    """Raise unless every scale names one of ``names`` and is positive."""
    for name, scale in scales.items():
        check_name("physics parameter", name, tuple(names))
        if not scale > 0:
            raise ValueError(f"physics scale {name}={scale} must be positive")


def absent_parameters(model: mujoco.MjModel, names: Iterable[str]) -> list[str]:
    """Those of ``names`` that ``model`` has nothing to scale for: no actuator (``gear``), no
    joint damping (``damping``), no gravity, no geom friction."""
    empty = {
        "gear": model.nu == 0 or not model.actuator_gear[:, 0].any(),
        "damping": not model.dof_damping.any(),
        "gravity": not model.opt.gravity.any(),
        "friction": not model.geom_friction[:, 0].any(),
        "mass": not model.body_mass.any(),
        "timestep": False,
    }
    return [name for name in names if empty[name]]


def scale_physics(model: mujoco.MjModel, scales: Mapping[str, float]) -> None:
    """Scale ``model``'s physics in place by the relative ``scales`` (see the module docstring)."""
    check_physics(scales, PERTURBATIONS)
    if "mass" in scales:
        model.body_mass[:] *= scales["mass"]
        model.body_inertia[:] *= scales["mass"]
    if "friction" in scales:
        model.geom_friction[:, 0] *= scales["friction"]
    if "gear" in scales:
        model.actuator_gear[:, 0] *= scales["gear"]
    if "damping" in scales:
        model.dof_damping[:] *= scales["damping"]
    if "gravity" in scales:
        model.opt.gravity[:] *= scales["gravity"]
    if "timestep" in scales:
        model.opt.timestep *= scales["timestep"]
    data = mujoco.MjData(model)
    mujoco.mj_setConst(model, data)  # derived quantities (subtree masses) follow the new masses


class NominalPhysics:
    """A copy of the fields of ``model`` that :func:`scale_physics` changes, to restore before each
    new scaling (so scales never compound over resets)."""

    FIELDS = ("body_mass", "body_inertia", "geom_friction", "actuator_gear", "dof_damping")

    def __init__(self, model: mujoco.MjModel) -> None:
        self.arrays = {name: getattr(model, name).copy() for name in self.FIELDS}
        self.gravity, self.timestep = model.opt.gravity.copy(), float(model.opt.timestep)

    def restore(self, model: mujoco.MjModel) -> None:
        for name, values in self.arrays.items():
            getattr(model, name)[:] = values
        model.opt.gravity[:] = self.gravity
        model.opt.timestep = self.timestep


__all__ = ["PHYSICS_PARAMETERS", "StudyError", "absent_parameters", "check_physics", "scale_physics"]
