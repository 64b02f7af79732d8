"""How the paper's PyBullet environments differ from gymnasium's v5 MuJoCo tasks, as data.

:data:`DIFFERENCES` holds one row per (task, property) with the value in
``shaprl/<Task>PyBulletGym-v0`` (pybullet-gym's ``<Task>MuJoCoEnv-v0``) and in gymnasium's
``<Task>-v5``; :func:`differences_markdown` renders it for the README and the docs, and the
package docstring carries that rendering (a test keeps them equal). The tests read the numbers of
the rows marked in ``tests/test_pybullet_gym.py`` back from both engines.
"""

from __future__ import annotations

from typing import NamedTuple

from shaprl_ray.errors import check_name

ALL = "all"
TASK_ORDER = (ALL, "InvertedPendulum", "HalfCheetah", "Hopper", "Walker2d")


class Difference(NamedTuple):
    """One row: ``task`` (or ``"all"``), the ``property``, its pybullet-gym and its gymnasium v5 value."""

    task: str
    property: str
    pybullet_gym: str
    gymnasium_v5: str


DIFFERENCES: tuple[Difference, ...] = (
    Difference(ALL, "gravity", "9.8 m/s²", "9.81 m/s²"),
    Difference(
        ALL,
        "contact solver",
        "Bullet's sequential impulses, 5 iterations, contact ERP 0.9 (impacts "
        "rebound through the penetration recovery)",
        "MuJoCo's soft contacts, Newton solver, 100 iterations",
    ),
    Difference(
        ALL,
        "order of colliding pairs",
        "sorted (`deterministicOverlappingPairs=1`); the original leaves PyBullet's default, which "
        "orders them by memory address, so its runs differ from process to process",
        "deterministic",
    ),
    Difference(
        ALL,
        "episode start",
        "depends on the episode before: PyBullet's contact points of its last step "
        "survive `restoreState` and shape the first step",
        "the seed and the reset noise alone",
    ),
    Difference(ALL, "observation dtype", "float32", "float64"),
    Difference(
        ALL,
        "actions outside the space",
        "clipped to [-1, 1] for the torque; the control cost takes the unclipped action",
        "clipped to ctrlrange by MuJoCo; the control cost takes the unclipped action",
    ),
    Difference(
        ALL,
        "body inertias",
        "PyBullet's own estimate from the collision shapes (Hopper torso: 0.113 kg m² about the pitch axis)",
        "MuJoCo's from the geoms (Hopper torso: 0.069 kg m²)",
    ),
    Difference(
        ALL,
        "joint damping, armature, springs",
        "none (`loadMJCF` ignores them)",
        "from the MJCF (e.g. Hopper: damping 1, armature 1)",
    ),
    Difference("InvertedPendulum", "control period", "0.0165 s (one PyBullet step)", "0.04 s (0.02 s x 2, RK4)"),
    Difference("InvertedPendulum", "action space", "Box(-1, 1, (1,))", "Box(-3, 3, (1,))"),
    Difference("InvertedPendulum", "actuator", "100 N per unit action (at most 100 N)", "gear 100 (at most 300 N)"),
    Difference(
        "InvertedPendulum",
        "reward",
        "1 on every step, the terminal one included",
        "1 while not terminated, 0 on the terminal step",
    ),
    Difference(
        "InvertedPendulum",
        "starting state",
        "hinge U(-0.1, 0.1) rad, slider 0, velocities 0",
        "U(-0.01, 0.01) on qpos and qvel",
    ),
    Difference(
        "HalfCheetah", "control period", "0.0165 s (4 PyBullet substeps of 4.125 ms)", "0.05 s (0.01 s x 5, Euler)"
    ),
    Difference(
        "HalfCheetah",
        "actuators (N m per unit action)",
        "bthigh 120, bshin 90, bfoot 60, fthigh 140, fshin 60, ffoot 30",
        "gears 120, 90, 60, 120, 60, 30",
    ),
    Difference(
        "HalfCheetah",
        "mass",
        '38.2 kg: each foot 10 kg (`<inertial mass="10"/>`), `settotalmass` ignored',
        "14 kg (`settotalmass`)",
    ),
    Difference(
        "HalfCheetah",
        "centres of mass",
        "at each body's origin, up to 0.16 m from MuJoCo's",
        "at the centroid of the body's geoms",
    ),
    Difference(
        "HalfCheetah",
        "joint ranges",
        "fthigh [-1.5, 0.8], fshin [-1.2, 1.1], ffoot [-3.1, -0.3] (ffoot starts outside its range)",
        "fthigh [-1, 0.7], fshin [-1.2, 0.87], ffoot [-0.5, 0.5]",
    ),
    Difference(
        "HalfCheetah",
        "friction",
        "0.8 on links and floor, multiplied by Bullet: 0.64 per contact; the "
        "floor also has rolling and spinning friction 0.1",
        "0.4 (the pair's maximum), sliding only",
    ),
    Difference("HalfCheetah", "restitution", "floor 0.5, links 0; Bullet multiplies, so 0 per contact", "none"),
    Difference(
        "HalfCheetah",
        "starting state",
        "U(-0.1, 0.1) on every joint (root x, z and pitch included), velocities 0",
        "U(-0.1, 0.1) on qpos, N(0, 0.1²) on qvel",
    ),
    Difference("Hopper", "control period", "0.0165 s (4 PyBullet substeps of 4.125 ms)", "0.008 s (0.002 s x 4, RK4)"),
    Difference(
        "Hopper", "actuators (N m per unit action)", "75 on each joint (power 0.75 x 100)", "gear 200 on each joint"
    ),
    Difference(
        "Hopper",
        "friction",
        "0.8 on links and floor, multiplied by Bullet: 0.64 per contact",
        "the pair's maximum: foot 2.0, other geoms 1.0",
    ),
    Difference("Hopper", "restitution", "floor 0.5, links 0; Bullet multiplies, so 0 per contact", "none"),
    Difference(
        "Hopper",
        "observation[0] (root z)",
        "z of the pitch joint, which the file puts 1.25 m below the "
        "torso centre: z_torso - 1.25 cos(pitch), 0 at the start",
        "z of the torso centre, 1.25 at the start",
    ),
    Difference(
        "Hopper",
        "root x, z velocities in the observation",
        "of the pitch joint, 1.25 m below the torso centre",
        "of the torso centre",
    ),
    Difference(
        "Hopper",
        "termination",
        "obs[0] > -0.3, abs(pitch) < 0.2, abs(obs[2:]) < 100 (with the clipped velocities)",
        "z > 0.7, abs(pitch) < 0.2, abs(qpos[2:], qvel) < 100 (unclipped)",
    ),
    Difference("Hopper", "survival reward", "1 on every step, the terminal one included", "1 while healthy"),
    Difference(
        "Hopper",
        "starting state",
        "U(-0.1, 0.1) on every joint (root x, z and pitch included), velocities 0",
        "U(-0.005, 0.005) on qpos and qvel",
    ),
    Difference(
        "Walker2d", "control period", "0.0165 s (4 PyBullet substeps of 4.125 ms)", "0.008 s (0.002 s x 4, RK4)"
    ),
    Difference(
        "Walker2d",
        "actuators (N m per unit action)",
        "40 on hips and knees, 12 on the feet (power 0.4 x 100 and x 30)",
        "gear 100 on each joint",
    ),
    Difference(
        "Walker2d",
        "friction",
        "0.8 on links and floor, multiplied by Bullet: 0.64 per contact",
        "the pair's maximum: feet 1.9, other geoms 0.9",
    ),
    Difference("Walker2d", "restitution", "floor 0.5, links 0; Bullet multiplies, so 0 per contact", "none"),
    Difference(
        "Walker2d",
        "observation[0] (root z)",
        "z of the pitch joint, which the file puts 1.25 m below "
        "the torso centre: z_torso - 1.25 cos(pitch), 0 at the start",
        "z of the torso centre, 1.25 at the start",
    ),
    Difference(
        "Walker2d",
        "root x, z velocities in the observation",
        "of the pitch joint, 1.25 m below the torso centre",
        "of the torso centre",
    ),
    Difference(
        "Walker2d",
        "termination",
        "-0.2 < obs[0] < 1.0, -1 < pitch < 1, abs(obs[2:]) < 100",
        "0.8 < z < 2.0, -1 < pitch < 1",
    ),
    Difference("Walker2d", "survival reward", "1 on every step, the terminal one included", "1 while healthy"),
    Difference(
        "Walker2d",
        "starting state",
        "U(-0.1, 0.1) on every joint (root x, z and pitch included), velocities 0",
        "U(-0.005, 0.005) on qpos and qvel",
    ),
)


def differences(task: str | None = None) -> list[Difference]:
    """The rows of ``task`` (those of every task included), or all rows when ``task`` is None."""
    if task is not None:
        check_name("task", task, TASK_ORDER[1:])
    return [row for row in DIFFERENCES if task is None or row.task in (ALL, task)]


def differences_markdown(task: str | None = None) -> str:
    """:func:`differences` as a Markdown table (task, property, pybullet-gym value, gymnasium v5 value)."""
    lines = ["| task | property | pybullet-gym `*MuJoCoEnv-v0` | gymnasium `*-v5` |", "|---|---|---|---|"]
    lines += [f"| {row.task} | {row.property} | {row.pybullet_gym} | {row.gymnasium_v5} |" for row in differences(task)]
    return "\n".join(lines) + "\n"
