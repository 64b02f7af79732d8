"""The PyBullet engine of a twin: a compiled MuJoCo model, simulated by Bullet in MuJoCo's coordinates.

:func:`~shaprl_ray.envs.multibody.build` rebuilds the model as PyBullet multibodies (its docstring
says how each part of MuJoCo's model is translated, and why not ``pybullet.loadMJCF``);
:class:`BulletModel` sets Bullet's world and steps it:

==================  ===========================================================================
MuJoCo              PyBullet twin
==================  ===========================================================================
actuators           torque = gear x clip(ctrl, ctrlrange) on each actuated joint.
damping, springs    -damping x qvel - stiffness x (qpos - qpos_spring), evaluated at the start
                    of every ``stepSimulation`` call and held for its ``hold`` PyBullet steps.
gravity             ``opt.gravity``.
timestep            ``opt.timestep / substeps`` per PyBullet step, so an environment step spans
                    exactly MuJoCo's dt = timestep x frame_skip.
==================  ===========================================================================

Bullet's solver and contact settings (:func:`engine_parameters`), all set explicitly; PyBullet's
world defaults in brackets. Measured in ``benchmarks/bench_twin_solvers.py``
(``benchmarks/results/twins_solvers.md``):

==================================  ==============  ================================================
setting                             value           why
==================================  ==============  ================================================
``constraintSolverType``            SI              [SI] sequential impulse. Dantzig's exact LCP
                                                    was measured and rejected: Bullet 3.2's MLCP
                                                    couples a constraint whose two sides are the
                                                    same multibody from one side only
                                                    (``computeConstraintMatrixOffDiagElement-
                                                    MultiBody``), and an upper joint limit keeps
                                                    its Jacobian on the other side, so with two
                                                    rows active it drives joints through their
                                                    upper limits (Hopper, 20 steps in the air:
                                                    0.054 rad from MuJoCo where SI is 0.008; peaks
                                                    of 12.5 rad/s against MuJoCo's 7.1).
``numSolverIterations``             20              [50] close to a converged solve (200 x 20)
                                                    after 20 steps, a small fraction of the gap to
                                                    MuJoCo; 10 is further, 50 no closer to MuJoCo.
``numNonContactInnerIterations``    1 (per task)    [1] sweeps over the non-contact rows (the
                                                    rotors' gears, the joint limits) per iteration;
                                                    each task sets its own (its ``twin``): the
                                                    fewest that bring a limit's push-back within 2%
                                                    of the converged solve (HalfCheetah 7, Hopper
                                                    5: a heavy armature behind a light link passes
                                                    an impulse a fraction per sweep).
``solverResidualThreshold``         0               [1e-7] always run the iterations: the default
                                                    stops on an absolute impulse residual, loose
                                                    for light links (5e-4 free-motion error).
``contactERP``, ``erp``             h / 0.02 s      [0.08, 0.2] penetration of a contact or a joint
                                                    limit decays with MuJoCo's constraint time
                                                    constant (``solref`` 0.02 s in all four models)
                                                    whatever the step h, instead of a fixed
                                                    fraction per step that made the stiffness
                                                    depend on the substep count. (Bullet's
                                                    default happens to end closer to MuJoCo after
                                                    20 steps in contact for Hopper and HalfCheetah
                                                    and further for Walker2d; it is no parameter
                                                    of MuJoCo's, so it stays out.)
``frictionERP``                     as contact ERP  [0.2] acts only with friction anchors, which are
                                                    off; stated so that nothing is implicit.
``enableConeFriction``              0 (box)         [1] MuJoCo's models use the pyramidal cone
                                                    (``opt.cone = 0``); for planar motion it, the
                                                    box and the cone all bound the in-plane friction
                                                    by mu x normal force (measured: no difference).
``warmStartingFactor``              0               [0.1] nothing carried from one step's solve to
                                                    the next (multibody contacts ignore it anyway
                                                    without articulated warm starting).
``useSplitImpulse``                 0               [1] Bullet 3.2's multibody contacts ignore split
                                                    impulse (that branch is commented out); off,
                                                    the setting says what happens.
``contactBreakingThreshold``        0.02 m          [0.02] contact points up to 2 cm apart are kept
                                                    as speculative contacts, so a fast foot stops at
                                                    the floor within one step.
``deterministicOverlappingPairs``   1               [0] contact order independent of history.
``restitution`` (per body)          0               [0] MuJoCo's contacts do not bounce.
``maxJointVelocity`` (per body)     1e6             [100] Bullet clamps every joint velocity; MuJoCo
                                                    has no clamp (Walker2d reaches 58 rad/s).
==================================  ==============  ================================================

A reset (:meth:`BulletModel.set_state`) drops Bullet's cached contact points, so nothing from
before the reset can change what follows it.

What remains different (the engines' difference, which the study measures):
- Contacts: MuJoCo's soft, convex-optimised contacts (solref/solimp, margin) against Bullet's hard
  contacts with Baumgarte penetration recovery (ERP); friction: MuJoCo's pyramidal cone against
  Bullet's box, equal for in-plane forces; torsional/rolling friction: none in either.
- Integrators: MuJoCo's RK4 (InvertedPendulum, Hopper, Walker2d) or Euler with implicit damping
  (HalfCheetah) against Bullet's semi-implicit Euler on ``substeps`` finer steps; damping and
  springs are explicit in the twin and held over a ``stepSimulation`` call.
- Joint limits: MuJoCo's soft limit constraints against Bullet's hard limits.
- The solver: Bullet's 20 sequential-impulse iterations against MuJoCo's converged Newton solve.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping

import mujoco
import numpy as np

from shaprl_ray.envs.multibody import build, pybullet, quiet_c_output
from shaprl_ray.errors import check_name

_CONSTRAINT_TIME_CONSTANT = 0.02  # s: MuJoCo's solref[0] in the tasks' models


def engine_parameters(dt: float) -> dict[str, float]:
    """The twin's ``setPhysicsEngineParameter`` settings for PyBullet steps of ``dt`` s (module docstring)."""
    erp = min(1.0, dt / _CONSTRAINT_TIME_CONSTANT)
    return {
        "constraintSolverType": pybullet.CONSTRAINT_SOLVER_LCP_SI,
        "numSolverIterations": 20,
        "numNonContactInnerIterations": 1,
        "solverResidualThreshold": 0.0,
        "erp": erp,
        "contactERP": erp,
        "frictionERP": erp,
        "enableConeFriction": 0,
        "warmStartingFactor": 0.0,
        "useSplitImpulse": 0,
        "contactBreakingThreshold": 0.02,
        "deterministicOverlappingPairs": 1,
    }


_TUNABLE = tuple(engine_parameters(1e-3))


class BulletModel:
    """A PyBullet simulation of a compiled MuJoCo model, in MuJoCo's state coordinates.

    :param model: MuJoCo's compiled model (``mujoco.MjModel.from_xml_path``).
    :param substeps: PyBullet steps per MuJoCo timestep.
    :param hold: PyBullet steps per ``stepSimulation`` call: the damping and spring torques are
        evaluated at the start of a call and held for it (1 = every PyBullet step). Must divide the
        PyBullet steps of every :meth:`step`.
    :param parameters: overrides of :func:`engine_parameters`, e.g. ``{"numSolverIterations": 50}``
        (the time step follows from ``substeps`` and ``hold``).
    :param rotor_limits: put the limit of a joint with armature on its rotor
        (:func:`~shaprl_ray.envs.multibody.build`).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        substeps: int = 1,
        hold: int = 1,
        parameters: Mapping[str, float] | None = None,
        rotor_limits: bool = False,
    ) -> None:
        if substeps < 1 or hold < 1:
            raise ValueError(f"substeps ({substeps}) and hold ({hold}) must be positive")
        for name in parameters or {}:
            check_name("engine parameter", name, _TUNABLE)
        self.model = model
        self.substeps = substeps
        self.hold = hold
        self.dt = float(model.opt.timestep) / substeps  # s per PyBullet step
        self.qpos0 = model.qpos0.copy()
        self.qpos_spring = model.qpos_spring.copy()
        self.damping = model.dof_damping.copy()
        self.stiffness = np.array([model.jnt_stiffness[model.dof_jntid[d]] for d in range(model.nv)])
        self.gear = model.actuator_gear[:, 0].copy()
        self.ctrlrange = model.actuator_ctrlrange.copy()
        self.actuated_dof = np.array([model.jnt_dofadr[j] for j in model.actuator_trnid[:, 0]])
        self.parameters = engine_parameters(self.dt) | dict(parameters or {})
        call_dt = _exact_call_time(self.dt, hold)
        with quiet_c_output():  # PyBullet prints on connecting and on a solver change
            self.client = pybullet.connect(pybullet.DIRECT)
            self.bodies = build(model, self.client, rotor_limits)
            pybullet.setGravity(*model.opt.gravity, physicsClientId=self.client)
            pybullet.setPhysicsEngineParameter(
                fixedTimeStep=call_dt,
                numSubSteps=hold if hold > 1 else 0,
                **self.parameters,
                physicsClientId=self.client,
            )
        self.floor, self.robot, self.rotors = self.bodies.floor, self.bodies.robot, self.bodies.rotors
        self.rotor_dofs = list(self.bodies.rotor_dofs)
        self._dof_links = list(self.bodies.dof_links)
        self._rotor_links = list(range(len(self.rotor_dofs)))
        self._rotor_qpos = [int(model.jnt_qposadr[model.dof_jntid[d]]) for d in self.rotor_dofs]
        self.qpos, self.qvel = self.qpos0.copy(), np.zeros(model.nv)

    # --- state ----------------------------------------------------------------------------------
    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Put the robot at MuJoCo's generalized position ``qpos`` and velocity ``qvel``.

        Bullet's cached contact points are dropped too, so the motion that follows depends on
        (qpos, qvel) alone, not on what happened before.
        """
        qpos, qvel = np.asarray(qpos, dtype=float), np.asarray(qvel, dtype=float)
        cid = self.client
        # Setting a collision filter (here: setting one again) makes PyBullet rebuild the
        # broadphase proxies of both bodies, which deletes their contact manifolds; otherwise the
        # points of the last step survive a reset and join the first step after it.
        link, enabled = self.bodies.floor_filter
        pybullet.setCollisionFilterPair(self.floor, self.robot, -1, link, enabled, physicsClientId=cid)
        pybullet.resetJointStatesMultiDof(
            self.robot, self._dof_links, [[x] for x in qpos - self.qpos0], [[v] for v in qvel], physicsClientId=cid
        )
        if self.rotor_dofs:
            pybullet.resetJointStatesMultiDof(
                self.rotors,
                self._rotor_links,
                [[qpos[a] - self.qpos0[a]] for a in self._rotor_qpos],
                [[qvel[d]] for d in self.rotor_dofs],
                physicsClientId=cid,
            )
        self._read_state()

    def get_state(self) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo's (qpos, qvel) of the current PyBullet state."""
        return self.qpos.copy(), self.qvel.copy()

    def _read_state(self) -> None:
        states = pybullet.getJointStates(self.robot, self._dof_links, physicsClientId=self.client)
        self.qpos = np.array([s[0] for s in states]) + self.qpos0
        self.qvel = np.array([s[1] for s in states])

    def step(self, ctrl: np.ndarray, n_steps: int) -> None:
        """Advance ``n_steps`` MuJoCo timesteps holding the actuator controls ``ctrl``."""
        bullet_steps = n_steps * self.substeps
        if bullet_steps % self.hold:
            raise ValueError(
                f"{n_steps} MuJoCo steps are {bullet_steps} PyBullet steps, not a multiple of hold={self.hold}"
            )
        ctrl = np.clip(np.asarray(ctrl, dtype=float), self.ctrlrange[:, 0], self.ctrlrange[:, 1])
        motor = np.zeros(self.model.nv)
        motor[self.actuated_dof] = self.gear * ctrl
        cid, robot, links = self.client, self.robot, self._dof_links
        for _ in range(bullet_steps // self.hold):
            tau = motor - self.damping * self.qvel - self.stiffness * (self.qpos - self.qpos_spring)
            # A TORQUE_CONTROL torque stays applied through the call's internal steps.
            pybullet.setJointMotorControlArray(robot, links, pybullet.TORQUE_CONTROL, forces=tau, physicsClientId=cid)
            pybullet.stepSimulation(physicsClientId=cid)
            self._read_state()

    def body_positions(self) -> dict[str, np.ndarray]:
        """World position of each MuJoCo body's centre of mass (MuJoCo's ``xipos``), by body name."""
        return {
            name: np.array(pybullet.getLinkState(self.robot, i, physicsClientId=self.client)[0])
            for name, i in self.body_links().items()
        }

    def body_links(self) -> dict[str, int]:
        """The PyBullet link of the robot carrying each MuJoCo body (mass, inertia, geoms), by body name."""
        return dict(self.bodies.body_links)

    def close(self) -> None:
        if self.client is not None:
            pybullet.disconnect(physicsClientId=self.client)
            self.client = None

    def __del__(self) -> None:
        # An environment dropped without close() must not keep its PyBullet world (PyBullet allows
        # a limited number of connections per process, and each world holds its memory).
        if getattr(self, "client", None) is not None:
            # pybullet.error: the interpreter is shutting down and PyBullet has gone first.
            with contextlib.suppress(pybullet.error):
                self.close()


def _exact_call_time(dt: float, hold: int) -> float:
    """The time of one ``stepSimulation`` call of ``hold`` steps of ``dt``, checked to split exactly.

    Bullet splits a call of time T into int(T / (T / n)) internal steps and carries the remainder to
    the next call; unless that is exactly n with no remainder (it is for the four tasks' steps and
    any power of two), calls would gain or lose a step.
    """
    total = dt * hold
    if hold > 1 and (int(total / (total / hold)) != hold or total - hold * (total / hold) != 0.0):
        raise ValueError(f"hold={hold} steps of {dt} s do not split exactly in floating point; use a power of two")
    return total
