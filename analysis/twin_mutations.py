"""The free-motion check against wrong physics: the twin's joint-acceleration error with each mutation.

    python analysis/twin_mutations.py        # -> analysis/results/twin_mutations.md

Per task: the relative error of the twin's joint accelerations against MuJoCo's ``qacc`` at random
states above the floor (:func:`shaprl_ray.envs.datasheet.free_motion_error`), for the twin as it
is and with one part of its physics broken: the gear halved, the joint damping removed, the springs
halved, the armature removed. ``tests/test_twin_physics.py`` fails at 1e-7; a mutation the check
could not see would leave the error there.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path

from shaprl_ray.common import markdown_table
from shaprl_ray.envs.bullet import BulletModel
from shaprl_ray.envs.datasheet import free_motion_error
from shaprl_ray.envs.task import mujoco_model
from shaprl_ray.envs.twin import TWIN_VERSION, twin_engine
from shaprl_ray.tasks import get_task
from shaprl_ray.vocab import TASKS

OUT = Path(__file__).resolve().parent / "results" / "twin_mutations.md"
MUTATIONS: dict[str, Callable[[BulletModel], object]] = {
    "halved gear": lambda b: b.gear.__imul__(0.5),
    "no damping": lambda b: b.damping.__imul__(0.0),
    "halved springs": lambda b: b.stiffness.__imul__(0.5),
}


def error(task: str, mutation: str | None) -> float | None:
    """The free-motion error of ``task``'s twin with ``mutation`` (None where the model lacks the part)."""
    spec = get_task(task)
    model = mujoco_model(task)
    model.opt.timestep /= spec.twin.substeps
    present = {
        "halved gear": True,
        "no damping": bool(model.dof_damping.any()),
        "halved springs": bool(model.jnt_stiffness.any()),
        "no armature": bool(model.dof_armature.any()),
    }
    if mutation is not None and not present[mutation]:
        return None
    twin_model = model
    if mutation == "no armature":
        twin_model = copy.copy(model)
        twin_model.dof_armature[:] = 0.0
    bullet = twin_engine(task, twin_model, substeps=1, hold=1)
    if mutation in MUTATIONS:
        MUTATIONS[mutation](bullet)
    return free_motion_error(model, bullet, spec.regimes.lift_dof)


def main() -> int:
    columns = [None, *MUTATIONS, "no armature"]
    lines = [
        f"Twin version {TWIN_VERSION}. Relative error of the twin's joint accelerations against MuJoCo's `qacc` "
        "(random states above the floor; the test fails above 1e-7); —: the model has no such part. "
        "Regenerate: `python analysis/twin_mutations.py`.",
        "",
    ]
    rows = [[task, *("—" if e is None else f"{e:.1e}" for e in (error(task, c) for c in columns))] for task in TASKS]
    lines.append(markdown_table(["task", "as built", *(c for c in columns if c)], rows))
    OUT.write_text("\n".join(lines) + "\n")
    print(OUT.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
