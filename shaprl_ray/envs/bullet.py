"""The PyBullet engine of a twin: MuJoCo's compiled model, rebuilt as a PyBullet multibody.

Why not ``pybullet.loadMJCF``? It loads gymnasium's files, but what it builds is a different robot:
it places every link's centre of mass at the body origin instead of at the geoms (the Hopper thigh's
COM sits 0.225 m too high, every HalfCheetah link is off), applies the root body's position twice
(the Hopper's torso sits at z = 2.5 m with its pitch hinge 1.25 m below it), computes its own
inertias, and ignores ``settotalmass`` (a 21 kg cheetah instead of 14 kg), the actuators, damping,
armature, springs and the integrator settings. So we let MuJoCo's own compiler read the very MJCF
file gymnasium ships, and translate the *compiled* model (``mujoco.MjModel``) body by body:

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
actuators           torque = gear x clip(ctrl, ctrlrange) at every substep; PyBullet's default
                    velocity motors and link damping are switched off.
damping, springs    -damping x qvel - stiffness x (qpos - qpos_spring), at every substep.
armature            a torque -A (M + A)^-1 (tau - c + f) at every substep, from PyBullet's own
                    mass matrix M, bias forces c and the contact forces f of the substep
                    before: the joint-space inertia becomes M + A, as in MuJoCo (exact in free
                    motion, one substep late in contact).
joint limits        PyBullet's hard joint limits at MuJoCo's ``range``.
timestep            ``opt.timestep / substeps`` per PyBullet step, so an environment step spans
                    exactly MuJoCo's dt = timestep x frame_skip.
==================  ===========================================================================

What remains different (the engines' difference, which the study measures):
- Contacts: MuJoCo's soft, convex-optimised contacts (solref/solimp, margin) against Bullet's
  sequential-impulse solver with its own ERP and penetration recovery; MuJoCo's elliptic versus
  Bullet's pyramid-ish friction cone; torsional/rolling friction (condim 3: none in either).
- Integrators: MuJoCo's RK4 (InvertedPendulum, Hopper, Walker2d) or Euler with implicit damping
  (HalfCheetah) against Bullet's semi-implicit Euler on finer substeps.
- Joint limits: MuJoCo's soft limit constraints against Bullet's hard limits.
- Armature during contact (see above) and the explicit (not implicit) damping and spring torques.
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass

import mujoco
import numpy as np


@contextlib.contextmanager
def _quiet_c_output():
    """Silence what C code prints: PyBullet announces its build time (stderr) on import and argv
    (stdout) on every connection, which would fill every trial's log and break progress bars."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        for fd, copy in zip((1, 2), saved, strict=False):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


with _quiet_c_output():
    import pybullet
    from pybullet_utils import bullet_client

# MuJoCo joint types (mjtJoint) and geom types (mjtGeom) used by the four tasks.
_MJ_SLIDE, _MJ_HINGE = 2, 3
_MJ_PLANE, _MJ_SPHERE, _MJ_CAPSULE, _MJ_CYLINDER, _MJ_BOX = 0, 2, 3, 5, 6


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


class BulletModel:
    """A PyBullet simulation of a compiled MuJoCo model, in MuJoCo's state coordinates.

    :param model: MuJoCo's compiled model (``mujoco.MjModel.from_xml_path``).
    :param substeps: PyBullet steps per MuJoCo timestep.
    :param solver_iterations: Bullet's constraint-solver iterations per step. Its default, 50,
        costs twice the time of 20; under random actions 20 moves the trajectories less than a
        tenth as far from 50's as both are from MuJoCo's.
    """

    def __init__(self, model: mujoco.MjModel, substeps: int = 1, solver_iterations: int = 20) -> None:
        self.model = model
        self.substeps = substeps
        self.dt = float(model.opt.timestep) / substeps
        with _quiet_c_output():
            self.client = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        self.client.setGravity(*model.opt.gravity)
        self.client.setPhysicsEngineParameter(
            fixedTimeStep=self.dt, numSubSteps=0, numSolverIterations=solver_iterations, deterministicOverlappingPairs=1
        )
        self.qpos0 = model.qpos0.copy()
        self.qpos_spring = model.qpos_spring.copy()
        self.damping = model.dof_damping.copy()
        self.stiffness = np.array([model.jnt_stiffness[model.dof_jntid[d]] for d in range(model.nv)])
        self._armature = np.diag(model.dof_armature) if model.dof_armature.any() else None
        self._previous: tuple | None = None  # last substep's (qvel, M, c, applied torque)
        self._zeros = [0.0] * model.nv
        self.gear = model.actuator_gear[:, 0].copy()
        self.ctrlrange = model.actuator_ctrlrange.copy()
        self.actuated_dof = np.array([model.jnt_dofadr[j] for j in model.actuator_trnid[:, 0]])
        self._links = self._plan_links()
        self.floor, self.robot = self._build()
        self._dof_links = [self._joint_link[j] for j in range(model.njnt)]
        self._configure()

    # --- construction ---------------------------------------------------------------------------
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
            prev_anchor = None
            for k, j in enumerate(joints):
                anchor = m.jnt_pos[j].copy()
                if k == 0:
                    position = body_pos + _rotate(body_quat, anchor)
                    orientation = body_quat
                else:
                    position, orientation = anchor - prev_anchor, np.array([1.0, 0, 0, 0])
                joint_type = {_MJ_SLIDE: pybullet.JOINT_PRISMATIC, _MJ_HINGE: pybullet.JOINT_REVOLUTE}.get(
                    int(m.jnt_type[j])
                )
                if joint_type is None:
                    raise NotImplementedError(f"joint type {m.jnt_type[j]} of {m.joint(j).name!r}")
                links.append(
                    _Link(
                        parent_link,
                        position,
                        orientation,
                        joint_type,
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
            self._body_anchor[b] = prev_anchor
        return links

    def _collision_shape(self, body: int, anchor: np.ndarray) -> int:
        m, c = self.model, self.client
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
        return c.createCollisionShapeArray(**kwargs)

    def _build(self) -> tuple[int, int]:
        m, c = self.model, self.client
        floor = c.createMultiBody(baseMass=0, baseCollisionShapeIndex=self._collision_shape(0, np.zeros(3)))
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
        robot = c.createMultiBody(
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
        )
        return floor, robot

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
        m, c = self.model, self.client
        floor_geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == 0 and m.geom_type[g] == _MJ_PLANE]
        floor_friction = float(m.geom_friction[floor_geoms[0], 0]) if floor_geoms else 1.0
        c.changeDynamics(self.floor, -1, lateralFriction=1.0, restitution=0.0)
        for i, link in enumerate(self._links):
            kwargs: dict = {"linearDamping": 0.0, "angularDamping": 0.0, "jointDamping": 0.0}
            if link.carries_body:
                geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == link.body]
                kwargs["lateralFriction"] = max([floor_friction] + [float(m.geom_friction[g, 0]) for g in geoms])
                kwargs["restitution"] = 0.0
                # Massless links get no inertia; PyBullet would otherwise derive one from the shapes.
                kwargs["localInertiaDiagonal"] = m.body_inertia[link.body].tolist()
            c.changeDynamics(self.robot, i, **kwargs)
        for j in range(m.njnt):
            if m.jnt_limited[j]:
                lo, hi = m.jnt_range[j] - self.qpos0[m.jnt_qposadr[j]]
                c.changeDynamics(self.robot, self._joint_link[j], jointLowerLimit=float(lo), jointUpperLimit=float(hi))
        n = c.getNumJoints(self.robot)
        c.setJointMotorControlArray(self.robot, list(range(n)), pybullet.VELOCITY_CONTROL, forces=[0.0] * n)
        self._filter_collisions()

    def _filter_collisions(self) -> None:
        """Enable exactly the link pairs that MuJoCo's contact filter lets collide."""
        c = self.client
        body_links = {link.body: i for i, link in enumerate(self._links) if link.carries_body}
        for b1, l1 in body_links.items():
            c.setCollisionFilterPair(self.floor, self.robot, -1, l1, int(self._collides(0, b1)))
            for b2, l2 in body_links.items():
                if b1 < b2:
                    c.setCollisionFilterPair(self.robot, self.robot, l1, l2, int(self._collides(b1, b2)))

    # --- state ----------------------------------------------------------------------------------
    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Put the robot at MuJoCo's generalized position ``qpos`` and velocity ``qvel``."""
        q = np.asarray(qpos, dtype=float) - self.qpos0
        for j, link in enumerate(self._dof_links):
            self.client.resetJointState(self.robot, link, float(q[j]), float(qvel[j]))
        self._previous = None  # a jump in state is no contact force

    def get_state(self) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo's (qpos, qvel) of the current PyBullet state."""
        states = self.client.getJointStates(self.robot, self._dof_links)
        q = np.array([s[0] for s in states])
        qd = np.array([s[1] for s in states])
        return q + self.qpos0, qd

    def step(self, ctrl: np.ndarray, n_steps: int) -> None:
        """Advance ``n_steps`` MuJoCo timesteps holding the actuator controls ``ctrl``."""
        ctrl = np.clip(np.asarray(ctrl, dtype=float), self.ctrlrange[:, 0], self.ctrlrange[:, 1])
        motor = np.zeros(self.model.nv)
        motor[self.actuated_dof] = self.gear * ctrl
        for _ in range(n_steps * self.substeps):
            qpos, qvel = self.get_state()
            tau = motor - self.damping * qvel - self.stiffness * (qpos - self.qpos_spring)
            if self._armature is not None:
                tau = tau + self._armature_torque(qpos - self.qpos0, qvel, tau)
            self.client.setJointMotorControlArray(
                self.robot, self._dof_links, pybullet.TORQUE_CONTROL, forces=tau.tolist()
            )
            self.client.stepSimulation()

    def _armature_torque(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """The torque -A (M + A)^-1 (tau - c + f) that gives the joints MuJoCo's inertia M + A.

        PyBullet has no rotor inertia (armature). With its own mass matrix M and bias forces c, this
        torque makes the joint accelerations those of inertia M + A. The contact forces f of this
        substep are not known before the solver runs, so f is the generalized force the previous
        substep's motion implies (M qdd + c - applied torque): exact in free motion, one substep
        (at most 2 ms) late in contact.
        """
        mass = np.array(self.client.calculateMassMatrix(self.robot, q.tolist()))
        bias = np.array(self.client.calculateInverseDynamics(self.robot, q.tolist(), qd.tolist(), self._zeros))
        external = np.zeros_like(tau)
        if self._previous is not None:
            qd_prev, mass_prev, bias_prev, applied_prev = self._previous
            external = mass_prev @ ((qd - qd_prev) / self.dt) + bias_prev - applied_prev
        torque = -self._armature @ np.linalg.solve(mass + self._armature, tau - bias + external)
        self._previous = (qd, mass, bias, tau + torque)
        return torque

    def body_positions(self) -> dict[str, np.ndarray]:
        """World position of each MuJoCo body's centre of mass (MuJoCo's ``xipos``), by body name."""
        out = {}
        for i, link in enumerate(self._links):
            if link.carries_body:
                out[self.model.body(link.body).name] = np.array(self.client.getLinkState(self.robot, i)[0])
        return out

    def close(self) -> None:
        if self.client is not None:
            self.client.disconnect()
            self.client = None
