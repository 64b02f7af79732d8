"""MuJoCo's compiled model, rebuilt as PyBullet multibodies: the twin's robot, floor and rotors.

Why not ``pybullet.loadMJCF``? It loads gymnasium's files, but what it builds is a different robot:
it places every link's centre of mass at the body origin instead of at the geoms (the Hopper thigh's
COM sits 0.225 m too high, every HalfCheetah link is off), applies the root body's position twice
(the Hopper's torso sits at z = 2.5 m with its pitch hinge 1.25 m below it), computes its own
inertias, and ignores ``settotalmass`` (a 21 kg cheetah instead of 14 kg), the actuators, damping,
armature, springs and the integrator settings. So MuJoCo's own compiler reads the very MJCF file
gymnasium ships, and :func:`build` translates the *compiled* model (``mujoco.MjModel``) body by body:

==================  ===========================================================================
MuJoCo              PyBullet twin
==================  ===========================================================================
bodies, joints      one link per joint (extra joints of a body become massless links at the
                    joint's anchor), fixed links for joint-less bodies; link frames keep the
                    body's orientation, so joint axes and anchors are MuJoCo's.
qpos, qvel          joint value = qpos - qpos0 (MuJoCo measures a joint from its ``ref``; the
                    Hopper's and Walker2d's ``rootz`` start at 1.25), same order, same units
                    (m, rad, m/s, rad/s).
mass, inertia       ``body_mass``, ``body_inertia`` on the principal axes ``body_ipos/iquat``.
geoms               capsules, spheres, boxes, cylinders and planes with MuJoCo's sizes and poses;
                    collision pairs filtered by contype/conaffinity and MuJoCo's parent-child
                    exclusion.
friction            per link, the max of its geoms' and the floor's sliding friction (MuJoCo's
                    pair rule is max; PyBullet multiplies, so the floor gets friction 1).
motors, damping     PyBullet's default velocity motors and its link and joint damping switched
                    off: the twin applies MuJoCo's actuator, damping and spring torques itself
                    (:class:`~shaprl_ray.envs.bullet.BulletModel`).
armature            a *rotor* per dof with armature A, in a fixed-base multibody of its own:
                    inertia A about its axis (mass A for a slide), no collision shape, tied to
                    its dof by a gear constraint (``JOINT_GEAR``, ratio -1, no position
                    correction) so that it turns with the joint (set to its angle at a reset,
                    then tied by velocity). Its kinetic energy
                    is MuJoCo's armature term 1/2 A qdot^2, and Bullet's constraint solver sees
                    the joint-space inertia M + A in the same solve as the contacts and joint
                    limits: exact under constraints too, not only in free motion.
joint limits        PyBullet's hard joint limits at MuJoCo's ``range``, on the heavier side of a
                    geared joint: on the joint, or with ``rotor_limits`` on its rotor. Sequential
                    impulse passes an impulse across a gear a fraction (the inertia ratio) per
                    sweep, so a limit on the light side barely reaches the heavy one: on the link
                    of Reacher's elbow (4e-5 kg m² against an armature of 1) a limit pushes back
                    2.5% of what it must within a step (20 x 8 sweeps), on its rotor all of it;
                    Hopper's (armature 1) is exact in 2 sweeps on its rotors, 26% short on its
                    links; Walker2d's rotors (0.01) are the light side.
==================  ===========================================================================

:class:`~shaprl_ray.envs.bullet.BulletModel` simulates what :func:`build` makes.
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass

import mujoco
import numpy as np


@contextlib.contextmanager
def quiet_c_output():
    """Silence what C code prints: PyBullet announces its build time (stderr) on import, argv
    (stdout) on every connection and "switched solver" on a solver change, which would fill every
    trial's log and break progress bars."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        for fd, copy in zip((1, 2), saved, strict=True):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


with quiet_c_output():
    import pybullet

# MuJoCo joint types (mjtJoint) and geom types (mjtGeom) used by the tasks.
_MJ_SLIDE, _MJ_HINGE = 2, 3
_MJ_PLANE, _MJ_SPHERE, _MJ_CAPSULE, _MJ_CYLINDER, _MJ_BOX = 0, 2, 3, 5, 6
_MAX_JOINT_VELOCITY = 1e6  # rad/s or m/s: in effect no clamp, as in MuJoCo
_GEAR_MAX_FORCE = 1e10  # N m: a gear never gives way


def _xyzw(quat_wxyz: np.ndarray) -> list[float]:
    w, x, y, z = quat_wxyz
    return [float(x), float(y), float(z), float(w)]


def _rotate(quat_wxyz: np.ndarray, vec: np.ndarray) -> np.ndarray:
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, np.asarray(vec, dtype=float), np.asarray(quat_wxyz, dtype=float))
    return out


@dataclass
class _Link:
    parent: int  # PyBullet parent link index, -1 = base
    position: np.ndarray  # joint frame origin in the parent link frame
    orientation: np.ndarray  # wxyz, joint frame in the parent link frame
    joint_type: int
    axis: np.ndarray
    body: int  # MuJoCo body this link belongs to
    carries_body: bool  # the last link of a body holds its mass, inertia and geoms
    anchor: np.ndarray  # the link frame origin, in the MuJoCo body frame


@dataclass(frozen=True)
class Multibodies:
    """The PyBullet bodies of one compiled model in one PyBullet world, and where MuJoCo's parts went."""

    floor: int
    """The world body's geoms (the floor), a fixed base."""
    robot: int
    """Every other body, a fixed-base multibody."""
    rotors: int
    """The rotors of the dofs with armature, a fixed-base multibody of their own (-1: none)."""
    rotor_dofs: tuple[int, ...]
    """The dof of each rotor, in the rotors' link order."""
    dof_links: tuple[int, ...]
    """The robot link of each MuJoCo joint, in MuJoCo's joint order."""
    body_links: dict[str, int]
    """The robot link carrying each MuJoCo body (its mass, inertia and geoms), by body name."""
    floor_filter: tuple[int, int]
    """A (robot link, enabled) collision filter with the floor: setting it again drops cached contacts."""


def build(model: mujoco.MjModel, client: int, rotor_limits: bool = False) -> Multibodies:
    """Rebuild ``model`` in the PyBullet world ``client`` (see the module docstring).

    :param rotor_limits: whether the limit of a joint with armature sits on its rotor instead of on
        the joint (see "joint limits" in the module docstring).
    """
    return _Builder(model, client, rotor_limits).build()


class _Builder:
    def __init__(self, model: mujoco.MjModel, client: int, rotor_limits: bool) -> None:
        self.model, self.client, self.rotor_limits = model, client, rotor_limits
        self.qpos0 = model.qpos0.copy()
        self.rotor_dofs = [d for d in range(model.nv) if model.dof_armature[d] > 0]

    def build(self) -> Multibodies:
        self._links = self._plan_links()
        self.floor, self.robot = self._build()
        self.rotors = self._build_rotors()
        self._configure()
        return Multibodies(
            floor=self.floor,
            robot=self.robot,
            rotors=self.rotors,
            rotor_dofs=tuple(self.rotor_dofs),
            dof_links=tuple(self._joint_link[j] for j in range(self.model.njnt)),
            body_links={self.model.body(link.body).name: i for i, link in enumerate(self._links) if link.carries_body},
            floor_filter=self._floor_filter,
        )

    def _plan_links(self) -> list[_Link]:
        m = self.model
        links: list[_Link] = []
        self._body_link: dict[int, int] = {0: -1}  # MuJoCo body -> PyBullet link carrying it
        self._body_anchor: dict[int, np.ndarray] = {0: np.zeros(3)}
        self._joint_link: dict[int, int] = {}
        for b in range(1, m.nbody):
            parent_body = int(m.body_parentid[b])
            parent_link = self._body_link[parent_body]
            # The body frame in the parent link's frame (link frames keep their body's orientation).
            body_pos = m.body_pos[b] - self._body_anchor[parent_body]
            body_quat = m.body_quat[b].copy()
            joints = list(range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]))
            prev_anchor: np.ndarray | None = None
            for k, j in enumerate(joints):
                anchor = m.jnt_pos[j].copy()
                if k == 0:
                    position = body_pos + _rotate(body_quat, anchor)
                    orientation = body_quat
                else:
                    position, orientation = anchor - prev_anchor, np.array([1.0, 0, 0, 0])
                links.append(
                    _Link(
                        parent_link,
                        position,
                        orientation,
                        _joint_type(m, j),
                        m.jnt_axis[j].copy(),
                        b,
                        k == len(joints) - 1,
                        anchor,
                    )
                )
                parent_link = len(links) - 1
                self._joint_link[j] = parent_link
                prev_anchor = anchor
            if not joints:
                links.append(
                    _Link(parent_link, body_pos, body_quat, pybullet.JOINT_FIXED, np.zeros(3), b, True, np.zeros(3))
                )
                parent_link = len(links) - 1
                prev_anchor = np.zeros(3)
            self._body_link[b] = parent_link
            assert prev_anchor is not None  # set by the body's last joint, or to its origin above
            self._body_anchor[b] = prev_anchor
        return links

    def _collision_shape(self, body: int, anchor: np.ndarray) -> int:
        m, cid = self.model, self.client
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == body and (m.geom_contype[g] or m.geom_conaffinity[g])]
        if not geoms:
            return -1
        kwargs: dict[str, list] = {
            "shapeTypes": [],
            "radii": [],
            "halfExtents": [],
            "lengths": [],
            "planeNormals": [],
            "collisionFramePositions": [],
            "collisionFrameOrientations": [],
        }
        for g in geoms:
            size, gtype = m.geom_size[g], int(m.geom_type[g])
            shape = {
                _MJ_PLANE: pybullet.GEOM_PLANE,
                _MJ_SPHERE: pybullet.GEOM_SPHERE,
                _MJ_CAPSULE: pybullet.GEOM_CAPSULE,
                _MJ_CYLINDER: pybullet.GEOM_CYLINDER,
                _MJ_BOX: pybullet.GEOM_BOX,
            }.get(gtype)
            if shape is None:
                raise NotImplementedError(f"geom type {gtype} of {m.geom(g).name!r}")
            kwargs["shapeTypes"].append(shape)
            kwargs["radii"].append(float(size[0]))
            kwargs["halfExtents"].append([float(s) for s in size] if gtype == _MJ_BOX else [0.0, 0.0, 0.0])
            kwargs["lengths"].append(2.0 * float(size[1]) if gtype in (_MJ_CAPSULE, _MJ_CYLINDER) else 0.0)
            kwargs["planeNormals"].append([0.0, 0.0, 1.0])
            kwargs["collisionFramePositions"].append((m.geom_pos[g] - anchor).tolist())
            kwargs["collisionFrameOrientations"].append(_xyzw(m.geom_quat[g]))
        return pybullet.createCollisionShapeArray(**kwargs, physicsClientId=cid)

    def _build(self) -> tuple[int, int]:
        m, cid = self.model, self.client
        floor = pybullet.createMultiBody(
            baseMass=0, baseCollisionShapeIndex=self._collision_shape(0, np.zeros(3)), physicsClientId=cid
        )
        masses, shapes, inertial_pos, inertial_orn = [], [], [], []
        for link in self._links:
            if link.carries_body:
                masses.append(float(m.body_mass[link.body]))
                shapes.append(self._collision_shape(link.body, link.anchor))
                inertial_pos.append((m.body_ipos[link.body] - link.anchor).tolist())
                inertial_orn.append(_xyzw(m.body_iquat[link.body]))
            else:
                masses.append(0.0)
                shapes.append(-1)
                inertial_pos.append([0.0, 0.0, 0.0])
                inertial_orn.append([0.0, 0.0, 0.0, 1.0])
        robot = pybullet.createMultiBody(
            baseMass=0,
            linkMasses=masses,
            linkCollisionShapeIndices=shapes,
            linkVisualShapeIndices=[-1] * len(self._links),
            linkPositions=[link.position.tolist() for link in self._links],
            linkOrientations=[_xyzw(link.orientation) for link in self._links],
            linkInertialFramePositions=inertial_pos,
            linkInertialFrameOrientations=inertial_orn,
            linkParentIndices=[link.parent + 1 for link in self._links],  # PyBullet counts the base as 0 here
            linkJointTypes=[link.joint_type for link in self._links],
            linkJointAxis=[link.axis.tolist() for link in self._links],
            flags=pybullet.URDF_USE_SELF_COLLISION if self._self_collisions() else 0,
            physicsClientId=cid,
        )
        return floor, robot

    def _build_rotors(self) -> int:
        """The rotors: one link per dof with armature, on a fixed base of their own (-1: none).

        A rotor carries its dof's armature A as inertia about its axis (as mass for a slide), has
        no collision shape and keeps its centre of mass on its axis, so gravity does no work on it
        (a slide rotor moves horizontally). Apart from the robot, the robot's mass matrix stays
        MuJoCo's M - A and each gear ties two different bodies.
        """
        m, n = self.model, len(self.rotor_dofs)
        if not n:
            return -1
        hinge = [_joint_type(m, int(m.dof_jntid[d])) == pybullet.JOINT_REVOLUTE for d in self.rotor_dofs]
        return pybullet.createMultiBody(
            baseMass=0,
            linkMasses=[float(m.dof_armature[d]) for d in self.rotor_dofs],
            linkCollisionShapeIndices=[-1] * n,
            linkVisualShapeIndices=[-1] * n,
            linkPositions=[[0.0, 0.0, 0.0]] * n,
            linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * n,
            linkInertialFramePositions=[[0.0, 0.0, 0.0]] * n,
            linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * n,
            linkParentIndices=[0] * n,
            linkJointTypes=[pybullet.JOINT_REVOLUTE if h else pybullet.JOINT_PRISMATIC for h in hinge],
            linkJointAxis=[[0.0, 1.0, 0.0] if h else [1.0, 0.0, 0.0] for h in hinge],
            physicsClientId=self.client,
        )

    def _collides(self, b1: int, b2: int) -> bool:
        """MuJoCo's contact filter between two bodies: contype/conaffinity, no parent-child pairs."""
        m = self.model
        if b1 != 0 and b2 != 0 and (m.body_parentid[b1] == b2 or m.body_parentid[b2] == b1):
            return False
        g1 = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b1]
        g2 = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b2]
        return any(
            (m.geom_contype[a] & m.geom_conaffinity[b]) or (m.geom_contype[b] & m.geom_conaffinity[a])
            for a in g1
            for b in g2
        )

    def _self_collisions(self) -> bool:
        bodies = range(1, self.model.nbody)
        return any(self._collides(a, b) for a in bodies for b in bodies if a < b)

    def _configure(self) -> None:
        m, cid = self.model, self.client
        floor_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == 0 and m.geom_type[g] == _MJ_PLANE]
        floor_friction = float(m.geom_friction[floor_geoms[0], 0]) if floor_geoms else 1.0
        pybullet.changeDynamics(self.floor, -1, lateralFriction=1.0, restitution=0.0, physicsClientId=cid)
        for i, link in enumerate(self._links):
            kwargs: dict = {"jointDamping": 0.0}
            if link.carries_body:
                geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == link.body]
                kwargs["lateralFriction"] = max([floor_friction] + [float(m.geom_friction[g, 0]) for g in geoms])
                kwargs["restitution"] = 0.0
                # MuJoCo's principal inertia; PyBullet would otherwise derive one from the shapes.
                kwargs["localInertiaDiagonal"] = m.body_inertia[link.body].tolist()
            pybullet.changeDynamics(self.robot, i, **kwargs, physicsClientId=cid)
        rotor_of = {int(m.dof_jntid[d]): i for i, d in enumerate(self.rotor_dofs)}
        for j in range(m.njnt):
            if m.jnt_limited[j]:
                lo, hi = m.jnt_range[j] - self.qpos0[m.jnt_qposadr[j]]
                on_rotor = self.rotor_limits and j in rotor_of
                pybullet.changeDynamics(
                    self.rotors if on_rotor else self.robot,
                    rotor_of[j] if on_rotor else self._joint_link[j],
                    jointLowerLimit=float(lo),
                    jointUpperLimit=float(hi),
                    physicsClientId=cid,
                )
        for i, d in enumerate(self.rotor_dofs):
            pybullet.changeDynamics(
                self.rotors,
                i,
                localInertiaDiagonal=[float(m.dof_armature[d])] * 3,
                jointDamping=0.0,
                physicsClientId=cid,
            )
            gear = pybullet.createConstraint(
                self.robot,
                self._joint_link[int(m.dof_jntid[d])],
                self.rotors,
                i,
                pybullet.JOINT_GEAR,
                [0, 1, 0],
                [0, 0, 0],
                [0, 0, 0],
                physicsClientId=cid,
            )
            # ratio -1: qdot_joint - qdot_rotor = 0; no position correction (erp 0): only the
            # velocities are tied, as MuJoCo's armature adds nothing but inertia.
            pybullet.changeConstraint(gear, gearRatio=-1, erp=0.0, maxForce=_GEAR_MAX_FORCE, physicsClientId=cid)
        for body in (self.robot, self.rotors)[: 2 if self.rotors >= 0 else 1]:
            # A multibody's damping and velocity clamp are set on its base (link -1).
            pybullet.changeDynamics(
                body,
                -1,
                linearDamping=0.0,
                angularDamping=0.0,
                maxJointVelocity=_MAX_JOINT_VELOCITY,
                physicsClientId=cid,
            )
            n = pybullet.getNumJoints(body, physicsClientId=cid)
            pybullet.setJointMotorControlArray(
                body, list(range(n)), pybullet.VELOCITY_CONTROL, forces=[0.0] * n, physicsClientId=cid
            )
        self._filter_collisions()

    def _filter_collisions(self) -> None:
        """Enable exactly the link pairs that MuJoCo's contact filter lets collide."""
        cid = self.client
        body_links = {link.body: i for i, link in enumerate(self._links) if link.carries_body}
        for b1, l1 in body_links.items():
            self._floor_filter = (l1, int(self._collides(0, b1)))
            pybullet.setCollisionFilterPair(self.floor, self.robot, -1, l1, self._floor_filter[1], physicsClientId=cid)
            for b2, l2 in body_links.items():
                if b1 < b2:
                    pybullet.setCollisionFilterPair(
                        self.robot, self.robot, l1, l2, int(self._collides(b1, b2)), physicsClientId=cid
                    )


def _joint_type(model: mujoco.MjModel, joint: int) -> int:
    joint_type = {_MJ_SLIDE: pybullet.JOINT_PRISMATIC, _MJ_HINGE: pybullet.JOINT_REVOLUTE}.get(
        int(model.jnt_type[joint])
    )
    if joint_type is None:
        raise NotImplementedError(f"joint type {model.jnt_type[joint]} of {model.joint(joint).name!r}")
    return joint_type
