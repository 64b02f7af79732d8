"""Named physics parameters of a task, as relative scales of MuJoCo's compiled model.

Both engines take their physics from ``mujoco.MjModel`` (the twin is built from it), so one
function perturbs either: ``{"mass": 1.05}`` makes every body 5% heavier (inertias scale with
mass), ``friction`` scales every geom's sliding friction, ``gear`` every actuator's gear.
A scale of 1 leaves the model unchanged.
"""

from __future__ import annotations

from collections.abc import Mapping

import mujoco

from shaprl_ray.errors import check_name

PHYSICS_PARAMETERS = ("mass", "friction", "gear")


def check_physics(scales: Mapping[str, float]) -> None:
    for name, scale in scales.items():
        check_name("physics parameter", name, PHYSICS_PARAMETERS)
        if not scale > 0:
            raise ValueError(f"physics scale {name}={scale} must be positive")


def scale_physics(model: mujoco.MjModel, scales: Mapping[str, float]) -> None:
    """Scale ``model``'s physics in place by the relative ``scales`` (see the module docstring)."""
    check_physics(scales)
    if "mass" in scales:
        model.body_mass[:] *= scales["mass"]
        model.body_inertia[:] *= scales["mass"]
    if "friction" in scales:
        model.geom_friction[:, 0] *= scales["friction"]
    if "gear" in scales:
        model.actuator_gear[:, 0] *= scales["gear"]
    data = mujoco.MjData(model)
    mujoco.mj_setConst(model, data)  # derived quantities (subtree masses) follow the new masses
