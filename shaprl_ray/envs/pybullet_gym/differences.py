"""How the paper's PyBullet environments differ from gymnasium's v5 MuJoCo tasks, as data.

The table has one row per (task, property) with the value in ``shaprl/<Task>PyBulletGym-v0``
(pybullet-gym's ``<Task>MuJoCoEnv-v0``) and in gymnasium's ``<Task>-v5``: :data:`SHARED` holds the
rows every port shares (task ``"all"``), each task's declaration its own
(:attr:`shaprl_ray.tasks.spec.PyBulletGym.differences`). :func:`differences_markdown` renders it
for the docs; ``tests/test_pybullet_gym.py`` reads the numbers of its rows back from both engines.
"""

from __future__ import annotations

from typing import NamedTuple

from shaprl_ray.errors import check_name
from shaprl_ray.tasks import SPECS
from shaprl_ray.tasks.spec import Difference

ALL = "all"


class Row(NamedTuple):
    """One row of the table: ``task`` (or ``"all"``), the ``property``, its pybullet-gym and its v5 value."""

    task: str
    property: str
    pybullet_gym: str
    gymnasium_v5: str


#: The rows every port shares (task ``"all"``).
SHARED: tuple[Difference, ...] = (
    Difference("gravity", "9.8 m/s²", "9.81 m/s²"),
    Difference(
        "contact solver",
        "Bullet's sequential impulses, 5 iterations, contact ERP 0.9 (impacts "
        "rebound through the penetration recovery)",
        "MuJoCo's soft contacts, Newton solver, 100 iterations",
    ),
    Difference(
        "order of colliding pairs",
        "sorted (`deterministicOverlappingPairs=1`); the original leaves PyBullet's default, which "
        "orders them by memory address, so its runs differ from process to process",
        "deterministic",
    ),
    Difference(
        "episode start",
        "depends on the episode before: PyBullet's contact points of its last step "
        "survive `restoreState` and shape the first step",
        "the seed and the reset noise alone",
    ),
    Difference("observation dtype", "float32", "float64"),
    Difference(
        "actions outside the space",
        "clipped to [-1, 1] for the torque; the control cost takes the unclipped action",
        "clipped to ctrlrange by MuJoCo; the control cost takes the unclipped action",
    ),
    Difference(
        "body inertias",
        "PyBullet's own estimate from the collision shapes (Hopper torso: 0.113 kg m² about the pitch axis)",
        "MuJoCo's from the geoms (Hopper torso: 0.069 kg m²)",
    ),
    Difference(
        "joint damping, armature, springs",
        "none (`loadMJCF` ignores them)",
        "from the MJCF (e.g. Hopper: damping 1, armature 1)",
    ),
)


def _rows() -> tuple[Row, ...]:
    rows = [Row(ALL, *d) for d in SHARED]
    for name, spec in SPECS.items():
        if spec.pybullet_gym is not None:
            rows += [Row(name, *d) for d in spec.pybullet_gym.differences]
    return tuple(rows)


#: Every row: the shared ones, then each task's in the order of the tasks.
DIFFERENCES: tuple[Row, ...] = _rows()


def differences(task: str | None = None) -> list[Row]:
    """The rows of ``task`` (those of every task included), or all rows when ``task`` is None."""
    if task is not None:
        check_name("task", task, [name for name, spec in SPECS.items() if spec.pybullet_gym is not None])
    return [row for row in DIFFERENCES if task is None or row.task in (ALL, task)]


def differences_markdown(task: str | None = None) -> str:
    """:func:`differences` as a Markdown table (task, property, pybullet-gym value, gymnasium v5 value)."""
    lines = ["| task | property | pybullet-gym `*MuJoCoEnv-v0` | gymnasium `*-v5` |", "|---|---|---|---|"]
    lines += [f"| {row.task} | {row.property} | {row.pybullet_gym} | {row.gymnasium_v5} |" for row in differences(task)]
    return "\n".join(lines) + "\n"
