"""The four pybullet-gym ``*MuJoCoEnv-v0`` environments, ported call for call to gymnasium 1.x.

Each class makes the same PyBullet calls, in the same order, as pybullet-gym (commit bc68201) makes
for its environment: the same world settings, the same files loaded with ``loadMJCF``, the same
motor switches, torques, resets and ``restoreState``. So the physics is the original's, and
``tests/test_pybullet_gym.py`` replays trajectories recorded from the original code. What differs
from gymnasium's v5 tasks is listed in :mod:`shaprl_ray.envs.pybullet_gym`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from shaprl_ray.envs.multibody import quiet_c_output

with quiet_c_output():
    import pybullet
    from pybullet_utils import bullet_client

ASSETS = Path(__file__).with_name("assets")

# pybullet-gym's world (scene_bases.World, stadium.StadiumScene), the same for every task.
CONTROL_PERIOD = 0.0165  # s per environment step: one PyBullet step of fixedTimeStep
GRAVITY = 9.8  # m/s^2
SOLVER_ITERATIONS = 5
CONTACT_ERP = 0.9
FLOOR_FRICTION = 0.8
FLOOR_RESTITUTION = 0.5
RESET_NOISE = 0.1  # joint positions start at U(-RESET_NOISE, RESET_NOISE), rad or m
MAX_EPISODE_STEPS = 1000  # the TimeLimit of pybullet-gym's registration
# loadMJCF flags of MJCFBasedRobot (self_collision=True for all four robots).
_LOAD_FLAGS = pybullet.URDF_USE_SELF_COLLISION | pybullet.URDF_USE_SELF_COLLISION_EXCLUDE_ALL_PARENTS


class PyBulletGymEnv(gym.Env[np.ndarray, np.ndarray]):
    """What the four environments share: the world, the robot loaded from MJCF, reset and close."""

    metadata = {"render_modes": []}  # noqa: RUF012  (gymnasium declares it an instance attribute)
    xml_file: ClassVar[str]
    substeps: ClassVar[int]  # PyBullet substeps per environment step (numSubSteps)
    dt = CONTROL_PERIOD

    def __init__(self) -> None:
        with quiet_c_output():
            self._p = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        p = self._p
        p.setGravity(0, 0, -GRAVITY)
        p.setDefaultContactERP(CONTACT_ERP)
        # pybullet-gym leaves deterministicOverlappingPairs at 0, which orders colliding pairs by memory
        # address: its runs are not reproducible from process to process. Sorted pairs are one of the
        # orders the original could take, and the same in every run.
        p.setPhysicsEngineParameter(
            fixedTimeStep=CONTROL_PERIOD,
            numSolverIterations=SOLVER_ITERATIONS,
            numSubSteps=self.substeps,
            deterministicOverlappingPairs=1,
        )
        self.floor = self._load_floor()
        with quiet_c_output():
            bodies = p.loadMJCF(str(ASSETS / self.xml_file), flags=_LOAD_FLAGS)
        self.robot = bodies[-1]  # the articulated body (the pendulum's rail is a static body before it)
        self.joints = {p.getJointInfo(self.robot, j)[1].decode(): j for j in range(p.getNumJoints(self.robot))}
        self.links = {p.getJointInfo(self.robot, j)[12].decode(): j for j in range(p.getNumJoints(self.robot))}
        for j in range(p.getNumJoints(self.robot)):
            # XmlBasedRobot.addToScene: PyBullet's default velocity motors off.
            p.setJointMotorControl2(
                self.robot, j, pybullet.POSITION_CONTROL, positionGain=0.1, velocityGain=0.1, force=0
            )
        self._setup()
        # pybullet-gym restores the state saved at its first reset before every later one: the joints it
        # does not randomise (the pendulum's slider) restart from zero. PyBullet's contact points of the
        # last step survive the restore, so an episode's first step depends on how the one before ended.
        self._initial_state = p.saveState()

    def _load_floor(self) -> int | None:
        return None

    def _setup(self) -> None:
        raise NotImplementedError

    def _randomize(self) -> None:
        raise NotImplementedError

    def _observe(self) -> np.ndarray:
        raise NotImplementedError

    def _reset_joint(self, joint: int, position: float) -> None:
        """Joint.reset_position: set the joint at rest and switch its motor off again."""
        self._p.resetJointState(self.robot, joint, targetValue=position, targetVelocity=0)
        self._p.setJointMotorControl2(
            self.robot,
            joint,
            controlMode=pybullet.POSITION_CONTROL,
            targetPosition=0,
            targetVelocity=0,
            positionGain=0.1,
            velocityGain=0.1,
            force=0,
        )

    def _check_action(self, action: np.ndarray) -> np.ndarray:
        a = np.asarray(action)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action has shape {a.shape}, expected {self.action_space.shape}")
        if not np.isfinite(a).all():  # pybullet-gym asserts this too
            raise ValueError(f"action is not finite: {a}")
        return a

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._p.restoreState(self._initial_state)
        self._randomize()
        return self._observe(), {}

    def set_state(self, positions: np.ndarray, velocities: np.ndarray) -> None:
        """Put the observed joints at ``positions`` and ``velocities`` (PyBullet joint values, m or rad).

        The joints are those of the observation, in its order: root x, root z, pitch and the actuated
        joints for the walkers; slider and hinge for the pendulum.
        """
        for j, q, qd in zip(self._state_joints(), positions, velocities, strict=True):
            self._p.resetJointState(self.robot, j, float(q), float(qd))

    def _state_joints(self) -> list[int]:
        raise NotImplementedError

    def close(self) -> None:
        if self._p is not None:
            self._p.disconnect()
            self._p = None


class InvertedPendulumPyBulletGymEnv(PyBulletGymEnv):
    """pybullet-gym's ``InvertedPendulumMuJoCoEnv-v0`` (see :mod:`shaprl_ray.envs.pybullet_gym`)."""

    xml_file = "inverted_pendulum.xml"
    substeps = 1
    force = 100.0  # N on the slider per unit of action

    def _setup(self) -> None:
        self.slider, self.hinge = self.joints["slider"], self.joints["hinge"]
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def _state_joints(self) -> list[int]:
        return [self.slider, self.hinge]

    def _randomize(self) -> None:
        self._reset_joint(self.hinge, self.np_random.uniform(low=-RESET_NOISE, high=RESET_NOISE))
        self._p.setJointMotorControl2(self.robot, self.hinge, controlMode=pybullet.TORQUE_CONTROL, force=0)

    def _state(self) -> np.ndarray:
        (x, vx, *_), (theta, theta_dot, *_) = self._p.getJointStates(self.robot, [self.slider, self.hinge])
        return np.array([x, theta, vx, theta_dot])

    def _observe(self) -> np.ndarray:
        return self._state().astype(np.float32)

    @staticmethod
    def is_terminated(state: np.ndarray) -> bool:
        """The pole leaned past 0.2 rad or the state is not finite (obs = [x, theta, vx, theta_dot])."""
        return bool(not np.isfinite(state).all() or np.abs(state[1]) > 0.2)

    def step(self, action: np.ndarray):
        a = self._check_action(action)
        self._p.setJointMotorControl2(
            self.robot,
            self.slider,
            controlMode=pybullet.TORQUE_CONTROL,
            force=self.force * float(np.clip(a[0], -1, +1)),
        )
        self._p.stepSimulation()
        state = self._state()
        # The survival reward is paid on the terminal step too.
        return state.astype(np.float32), 1.0, self.is_terminated(state), False, {"reward_survive": 1.0}


class _WalkerEnv(PyBulletGymEnv):
    """pybullet-gym's ``WalkerBaseMuJoCoEnv`` with the step of its Hopper, Walker2D and HalfCheetah."""

    substeps = 4  # 4 PyBullet substeps of 4.125 ms per environment step
    xml_file: ClassVar[str]
    power: ClassVar[float]  # WalkerBase.power
    power_coef: ClassVar[dict[str, float]] = {}  # per joint; 100 for the others (addToScene)
    alive_bonus: ClassVar[float]
    ctrl_cost_weight: ClassVar[float]
    clip_velocity: ClassVar[bool]
    # Whether the robot's reset also sets the floor's dynamics (HalfCheetah, see _setup).
    sets_floor_dynamics: ClassVar[bool] = False

    def _load_floor(self) -> int | None:
        with quiet_c_output():
            floor = self._p.loadSDF(str(ASSETS / "plane_stadium.sdf"))[0]
        self._p.changeDynamics(floor, -1, lateralFriction=FLOOR_FRICTION, restitution=FLOOR_RESTITUTION)
        return floor

    def _setup(self) -> None:
        names = {j: name for name, j in self.joints.items()}
        # Joint order of the state: the root joints ("ignore*") and then the motors, as in the file.
        self.state_joints = [j for j in sorted(names) if not names[j].startswith("jointfix")]
        self.motors = [j for j in self.state_joints if not names[j].startswith("ignore")]
        self.torque_limits = np.array([self.power * self.power_coef.get(names[j], 100.0) for j in self.motors])
        self.torso = self.links["torso"]
        n = len(self.state_joints)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2 * n - 1,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(len(self.motors),), dtype=np.float32)
        if self.sets_floor_dynamics:
            # HalfCheetah.robot_specific_reset means to give every cheetah part these dynamics, but it
            # passes the part's index in its body list (0) as the body id, which is the floor's: from the
            # second reset on (once the floor is among the parts) only the floor's base gets them. The
            # paper's scripts reset each environment once before training or evaluating it, so every
            # episode they ran had them; here they hold from the start.
            self._p.changeDynamics(
                self.floor, -1, lateralFriction=0.8, spinningFriction=0.1, rollingFriction=0.1, restitution=0.5
            )
        self._x = 0.0

    def _state_joints(self) -> list[int]:
        return self.state_joints

    def _torso_x(self) -> float:
        """x of the torso's centre of mass (WalkerBase's robot_body pose), m."""
        return self._p.getLinkState(self.robot, self.torso)[0][0]

    def _randomize(self) -> None:
        for j in self.state_joints:
            self._reset_joint(j, self.np_random.uniform(low=-RESET_NOISE, high=RESET_NOISE))
        self._x = self._torso_x()

    def set_state(self, positions: np.ndarray, velocities: np.ndarray) -> None:
        super().set_state(positions, velocities)
        self._x = self._torso_x()

    def _observe(self) -> np.ndarray:
        states = self._p.getJointStates(self.robot, self.state_joints)
        qpos = np.array([s[0] for s in states], dtype=np.float32)
        qvel = np.array([s[1] for s in states], dtype=np.float32)
        if self.clip_velocity:
            qvel = np.clip(qvel, -10, 10)
        return np.concatenate([qpos[1:], qvel])

    @staticmethod
    def is_terminated(obs: np.ndarray) -> bool:
        return False

    def step(self, action: np.ndarray):
        a = self._check_action(action)
        for j, limit, u in zip(self.motors, self.torque_limits, a, strict=True):
            self._p.setJointMotorControl2(
                bodyIndex=self.robot,
                jointIndex=j,
                controlMode=pybullet.TORQUE_CONTROL,
                force=float(limit) * float(np.clip(u, -1, +1)),
            )
        self._p.stepSimulation()
        x_before, self._x = self._x, self._torso_x()
        forward = (self._x - x_before) / CONTROL_PERIOD
        # The control cost is of the action as given, not of the clipped one the torques use.
        ctrl = -self.ctrl_cost_weight * float(np.square(a.astype(np.float32)).sum())
        obs = self._observe()
        terms = [forward, self.alive_bonus, ctrl] if self.alive_bonus else [forward, ctrl]
        info = {"x_position": self._x, "x_velocity": forward, "reward_forward": forward, "reward_ctrl": ctrl}
        if self.alive_bonus:
            info["reward_survive"] = self.alive_bonus  # paid on the terminal step too
        return obs, float(sum(terms)), self.is_terminated(obs), False, info


class HalfCheetahPyBulletGymEnv(_WalkerEnv):
    """pybullet-gym's ``HalfCheetahMuJoCoEnv-v0`` (see :mod:`shaprl_ray.envs.pybullet_gym`)."""

    xml_file = "half_cheetah.xml"
    power = 1.0
    power_coef: ClassVar[dict[str, float]] = {
        "bthigh": 120.0,
        "bshin": 90.0,
        "bfoot": 60.0,
        "fthigh": 140.0,
        "fshin": 60.0,
        "ffoot": 30.0,
    }
    alive_bonus = 0.0
    ctrl_cost_weight = 0.1
    clip_velocity = False
    sets_floor_dynamics = True


class HopperPyBulletGymEnv(_WalkerEnv):
    """pybullet-gym's ``HopperMuJoCoEnv-v0`` (see :mod:`shaprl_ray.envs.pybullet_gym`)."""

    xml_file = "hopper.xml"
    power = 0.75
    alive_bonus = 1.0
    ctrl_cost_weight = 1e-3
    clip_velocity = True

    @staticmethod
    def is_terminated(obs: np.ndarray) -> bool:
        """HopperMuJoCoEnv.step: obs[0] is the root z relative to its start, obs[1] the pitch."""
        height, ang = obs[0], obs[1]
        return not (np.isfinite(obs).all() and (np.abs(obs[2:]) < 100).all() and height > -0.3 and abs(ang) < 0.2)


class Walker2dPyBulletGymEnv(_WalkerEnv):
    """pybullet-gym's ``Walker2DMuJoCoEnv-v0`` (see :mod:`shaprl_ray.envs.pybullet_gym`)."""

    xml_file = "walker2d.xml"
    power = 0.40
    power_coef: ClassVar[dict[str, float]] = {
        "foot_joint": 30.0,
        "foot_left_joint": 30.0,
    }  # Walker2D.robot_specific_reset
    alive_bonus = 1.0
    ctrl_cost_weight = 1e-3
    clip_velocity = True

    @staticmethod
    def is_terminated(obs: np.ndarray) -> bool:
        """Walker2DMuJoCoEnv.step: obs[0] is the root z relative to its start, obs[1] the pitch."""
        height, ang = obs[0], obs[1]
        return not (
            np.isfinite(obs).all() and (np.abs(obs[2:]) < 100).all() and 1.0 > height > -0.2 and -1.0 < ang < 1.0
        )
