"""The record that declares a task: :class:`TaskSpec` and the parts it is made of.

A task's definition is gymnasium v5's, restated as pure functions of MuJoCo's generalized state
(:class:`State`), so that the PyBullet twin, which produces the same state from another engine,
computes the same observation, reward, termination and reset. The record also holds what the rest
of the project needs to know about the task: its environment ids per testbed, the twin's settings
(:class:`Twin`), the paper's own PyBullet environment and how it differs from v5
(:class:`PyBulletGym`), the return of random actions, and how the datasheet measures it
(:class:`Regimes`). Nothing here imports an engine, so every layer can read a declaration.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np

_NO_BODIES: Mapping[str, np.ndarray] = MappingProxyType({})


class State(NamedTuple):
    """What a task's definitions read: MuJoCo's generalized state, in MuJoCo's joint order and units."""

    qpos: np.ndarray
    """Generalized positions (m, rad)."""
    qvel: np.ndarray
    """Generalized velocities (m/s, rad/s)."""
    xpos: Mapping[str, np.ndarray] = _NO_BODIES
    """World position (m) of the origin of each body in :attr:`TaskSpec.bodies`, by body name."""


#: (rng, qpos0, qvel0, scale) -> the initial (qpos, qvel), drawn from the environment's ``np_random``
#: in gymnasium's order, so that the same seed gives the same start in both engines.
ResetNoise = Callable[[np.random.Generator, np.ndarray, np.ndarray, float], tuple[np.ndarray, np.ndarray]]
#: (state before, state after, action, dt in s, the model's qpos0) -> (reward, gymnasium v5's step info).
StepReward = Callable[[State, State, np.ndarray, float, np.ndarray], tuple[float, dict[str, Any]]]


@dataclass(frozen=True, kw_only=True)
class Twin:
    """The task's PyBullet twin (testbed ``twin``, :mod:`shaprl_ray.envs.twin`) and its default settings."""

    id: str
    """Gymnasium id of the twin, ``shaprl/<Task>PyBullet-v5``."""
    substeps: int
    """PyBullet steps per MuJoCo timestep."""
    hold: int
    """PyBullet steps per ``stepSimulation`` call, over which damping and springs are held."""
    engine_parameters: Mapping[str, float]
    """Overrides of Bullet's settings (:func:`shaprl_ray.envs.bullet.engine_parameters`)."""
    rotor_limits: bool = False
    """Whether a joint with armature has its limit on its rotor (:mod:`shaprl_ray.envs.multibody`):
    for joints whose armature outweighs their link by orders of magnitude."""
    why: str
    """Why these settings, as measured (``benchmarks/bench_twin_solvers.py``)."""


class Difference(NamedTuple):
    """One way the paper's PyBullet environment of a task differs from gymnasium's v5 task."""

    property: str
    pybullet_gym: str
    """The value in ``shaprl/<Task>PyBulletGym-v0`` (pybullet-gym's ``<Task>MuJoCoEnv-v0``)."""
    gymnasium_v5: str
    """The value in gymnasium's ``<Task>-v5``."""


@dataclass(frozen=True, kw_only=True)
class PyBulletGym:
    """The paper's PyBullet environment of the task (testbed ``pybullet-gym``, :mod:`shaprl_ray.envs.pybullet_gym`)."""

    id: str
    """Gymnasium id of the port, ``shaprl/<Task>PyBulletGym-v0``."""
    original_id: str
    """pybullet-gym's own id, as in the paper's published file names (``HopperMuJoCoEnv-v0``)."""
    environment: str
    """The port's class in :mod:`shaprl_ray.envs.pybullet_gym.env`."""
    differences: tuple[Difference, ...]
    """How it differs from ``<Task>-v5``, beyond what every pybullet-gym environment shares."""


@dataclass(frozen=True, kw_only=True)
class Regimes:
    """Where the twin's datasheet (:mod:`shaprl_ray.envs.datasheet`) measures the task."""

    contact: bool
    """Whether the robot touches the floor: start states on the floor ("contact") and lifted clear of
    it ("air"); otherwise its own random-episode states, all "air"."""
    lift_dof: int | None
    """The qpos index that lifts the robot clear of everything (a planar root's z); None for a fixed base."""
    joint_dofs: tuple[int, ...]
    """The dofs of the robot's own joints, whose peak speeds the datasheet reports (a planar root
    and passive bodies left out)."""


def never(state: State) -> bool:
    """The termination of a task whose episodes end only at the time limit."""
    return False


@dataclass(frozen=True, kw_only=True)
class TaskSpec:
    """Everything the project knows about one task, declared once (``shaprl_ray/tasks/<task>.py``)."""

    name: str
    """The study's task name (one of :data:`~shaprl_ray.vocab.TASKS`)."""
    code: int
    """The task's integer code (its place in :data:`~shaprl_ray.vocab.TASKS` and in the surrogate's
    integer encodings); a new task takes the next one, so no old code changes."""
    paper: bool
    """Whether the task is one of the paper's (the ``paper`` presets' grid)."""
    mujoco_id: str
    """Gymnasium's own MuJoCo environment, ``<Task>-v5``."""
    xml_file: str
    """The MJCF file gymnasium ships (in ``gymnasium/envs/mujoco/assets``)."""
    frame_skip: int
    """MuJoCo timesteps per environment step."""
    definition: str
    """Gymnasium v5's definition of the task in words (the docs' task card)."""
    bodies: tuple[str, ...] = ()
    """Bodies whose world positions the definitions read (:attr:`State.xpos`)."""
    observe: Callable[[State], np.ndarray]
    """State -> observation vector."""
    is_terminated: Callable[[State], bool] = never
    """State -> whether the episode ends (default: never)."""
    step_reward: StepReward
    """Reward of one environment step and gymnasium v5's step ``info`` with its terms."""
    reset_info: Callable[[State, np.ndarray], dict[str, Any]]
    """(state, the model's qpos0) -> gymnasium v5's ``info`` of ``reset()``."""
    reset_noise: ResetNoise
    """How a reset draws the initial state."""
    reset_noise_scale: float
    """Scale of the reset noise."""
    random_return: float
    """Mean return of uniform random actions in ``<Task>-v5`` over 30 episodes (reset seeds 0..29,
    actions from one ``numpy.random.default_rng(0)``); the twin restates the same rewards, so it
    serves both engines (:mod:`shaprl_ray.analysis.targets`)."""
    twin: Twin
    """The PyBullet twin and its settings."""
    pybullet_gym: PyBulletGym | None = None
    """The paper's PyBullet environment of the task; None where the paper had none."""
    regimes: Regimes
    """How the datasheet measures the twin."""

    @property
    def terminates(self) -> bool:
        """Whether an episode can end before its time limit."""
        return self.is_terminated is not never

    @property
    def pybullet_ids(self) -> dict[str, str]:
        """Testbed -> gymnasium id of the task's PyBullet environment there (only the testbeds it has)."""
        ids = {"twin": self.twin.id}
        if self.pybullet_gym is not None:
            ids["pybullet-gym"] = self.pybullet_gym.id
        return ids
