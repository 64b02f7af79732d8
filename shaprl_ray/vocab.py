"""The study's vocabulary: every name the paper and the project use, defined here and only here.

==========================  ==================================================================
Name                        Meaning
==========================  ==================================================================
:data:`ALGORITHMS`          the four SB3 algorithms of the paper, in the paper's order
:func:`ordered_algorithms`  algorithms in the analyses' order: the paper's four, then a study's own
:func:`algorithm_class`     the Stable-Baselines3 or sb3-contrib class of an algorithm's name
:func:`class_defaults`      a class's constructor defaults of the hyperparameter columns (its signature)
:func:`library_defaults`    the defaults an algorithm trains with: :data:`SB3_DEFAULTS`, or its class's
:data:`TASKS`               every task (gymnasium v5 robots), from its declaration in :mod:`shaprl_ray.tasks`
:data:`PAPER_TASKS`         the paper's four tasks, in the paper's order
:data:`ENGINES`             the physics engines a policy is trained or evaluated in
:data:`DIRECTIONS`          transfer direction -> (source engine, target engine)
:data:`SIDE_DIRECTIONS`     a declared testbed's directions -> (source side, target side)
:data:`TESTBEDS`            which PyBullet environments stand opposite MuJoCo's v5 tasks
:data:`PERTURBATIONS`       the physics scales a perturbed MuJoCo side may name
:class:`Side`               one side of a testbed: a gymnasium id, its kwargs, its physics scales
:class:`Testbed`            a testbed: per task, the environment on each of its two sides
:func:`builtin_testbed`     ``twin`` or ``pybullet-gym`` as a :class:`Testbed` declaration
:data:`PROTOCOLS`           how a trial trains and evaluates (fixed budget, or the paper's script)
:data:`BACKENDS`            which library's learners train the agents (SB3 on PyTorch, SBX on JAX)
:data:`POOL_KEYS`           what rows of one analysis must share unless it is asked to pool them
:data:`HYPERPARAMETERS`     the nine Table 1 names, in the paper's order
:data:`TABLE1`              algorithm -> {hyperparameter: :class:`Range`} (the paper's Table 1)
:data:`SB3_DEFAULTS`        algorithm -> {hyperparameter: SB3's constructor default} (Table 1's names)
:meth:`Range.declared`      the range a study's ``[space.<ALGO>]`` declares for an algorithm beyond Table 1
:data:`ROW_KINDS`           the dataset's ``row_kind``: a sampled study trial or a validation one
:data:`STATUSES`            the dataset's ``status`` of a trial
:data:`FINISHED`            the statuses of a trial that ran to an end (its row is final)
:data:`ERROR_KINDS`         why a trial has no measurement: its own failure, or the infrastructure's
:data:`SCOPE_TYPES`         what one surrogate is fitted on: all rows, one algorithm, one context
:data:`GOALS`               what a selection looks for: the best or the worst configuration
:data:`CONTEXT`             the columns that make a context (task x direction)
:func:`env_id`              (task, engine, testbed) -> gymnasium id (the dataset's source_env/target_env)
:func:`env_testbed`         the testbed a pair of gymnasium ids belongs to
:func:`tasks_in`            the tasks a testbed has environments for
==========================  ==================================================================

Ray Tune's domains of Table 1 (:mod:`shaprl_ray.study.space`) and every check of a name are built
from these; nothing here imports a heavy library, so every layer can import it.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import inspect
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Literal

import numpy as np

from shaprl_ray.errors import StudyError, check_name
from shaprl_ray.tasks import SPECS, get_task

ALGORITHMS = ("PPO", "A2C", "DDPG", "SAC")
#: The libraries an algorithm beyond the paper's four is looked up in, in order (sb3-contrib: the
#: ``[contrib]`` extra).
ALGORITHM_LIBRARIES = ("stable_baselines3", "sb3_contrib")
#: The distributions a study may declare for a hyperparameter of an algorithm beyond Table 1.
DECLARED_KINDS = ("loguniform", "uniform", "choice")
TASKS = tuple(SPECS)
PAPER_TASKS = tuple(name for name, spec in SPECS.items() if spec.paper)
ENGINES = ("mujoco", "pybullet")
DIRECTIONS: Mapping[str, tuple[str, str]] = MappingProxyType(
    {"mj2pb": ("mujoco", "pybullet"), "pb2mj": ("pybullet", "mujoco")}
)
#: ``twin``: the project's PyBullet twins of the v5 tasks (same robot, actuation, control period
#: and task: the gap is the engines'); ``pybullet-gym``: the paper's own PyBullet environments
#: (pybullet-gym's ``*MuJoCoEnv-v0``, ported: the gap mixes the engines with task differences).
#: MuJoCo is gymnasium's ``<Task>-v5`` in both.
TESTBEDS = ("twin", "pybullet-gym")
#: The two sides of a testbed a study declares itself (:class:`Testbed`), ``a`` and ``b``, and its
#: directions: ``a2b`` trains on side ``a`` and evaluates on side ``b``, ``b2a`` the reverse.
SIDE_DIRECTIONS: Mapping[str, tuple[str, str]] = MappingProxyType({"a2b": ("a", "b"), "b2a": ("b", "a")})
#: Relative scales a perturbed side applies to its MuJoCo model at every reset
#: (:mod:`shaprl_ray.envs.physics`): every body's mass (and inertia), every geom's sliding friction,
#: every joint's damping, gravity, every actuator's gear, the integrator's timestep.
PERTURBATIONS = ("mass", "friction", "gear", "damping", "gravity", "timestep")
#: ``fixed``: train exactly ``train_steps``, evaluate in fresh seeded environments; ``paper``: the
#: paper script's training and evaluation (:mod:`shaprl_ray.training.trial`).
PROTOCOLS = ("fixed", "paper")
#: ``sb3``: Stable-Baselines3's learners (PyTorch); ``sbx``: SBX's (Stable Baselines Jax, the
#: ``[jax]`` extra), built with SB3's defaults (:mod:`shaprl_ray.training.sbx_agents`).
BACKENDS = ("sb3", "sbx")
#: Where a row was made: its testbed, its trial's training budget (``train_budget``: training steps
#: and evaluation episodes; not the ``budget`` column, a checkpoint's steps), for a twin row the
#: twin's physics version, and the backend whose learner trained it. An analysis pools rows that
#: differ in one of these only when asked, and then as a categorical feature
#: (:mod:`shaprl_ray.analysis.pooling`).
POOL_KEYS = ("testbed", "train_budget", "twin_version", "backend")
HYPERPARAMETERS = (
    "learning_rate",
    "gamma",
    "clip_range",
    "n_steps",
    "gae_lambda",
    "vf_coef",
    "tau",
    "buffer_size",
    "ent_coef",
)
#: Hyperparameters drawn from a list; they are integers in SB3 and in the dataset.
INTEGER_HYPERPARAMETERS = ("n_steps", "buffer_size")
ROW_KINDS = ("study", "validation")
#: ``ok``: measured; ``failed``: the trial itself failed (an SB3 error, a diverged policy), which is
#: data; ``lost``: the infrastructure lost it (its worker or node died, its row could not be
#: written) after every retry, which is not data (a rerun, or ``shaprl sweep --retry-lost``, trains it).
STATUSES = ("ok", "failed", "lost")
#: The statuses of a trial that ran to an end: its row is final (never trained again) and carries its CPU.
FINISHED = ("ok", "failed")
#: The dataset's ``error_kind``: null for an ``ok`` row, ``trial`` for a ``failed`` one, and for a
#: ``lost`` one what lost it: ``worker_died`` (its worker process died or was killed), ``node_died``
#: (its node went away), ``oom`` (Ray's memory monitor killed it), ``preempted`` (its node was
#: drained for preemption), ``io`` (its row or model could not be written), ``exception`` (any other
#: error outside the trial's own code), ``attempts`` (it reached the cap on attempts across runs).
ERROR_KINDS = ("trial", "worker_died", "node_died", "oom", "preempted", "io", "exception", "attempts")
SCOPE_TYPES = ("pooled", "algorithm", "task_direction")
GOALS = ("best", "worst")
CONTEXT = ("task", "direction")


@dataclass(frozen=True)
class Range:
    """The values one hyperparameter may take.

    :param kind: ``"loguniform"`` or ``"uniform"`` over ``[low, high]``, or ``"choice"`` of ``values``
    :param low: smallest value
    :param high: largest value
    :param values: the allowed values of a ``"choice"`` (sorted); empty otherwise
    """

    kind: Literal["loguniform", "uniform", "choice"]
    low: float
    high: float
    values: tuple[float, ...] = ()

    @classmethod
    def choice(cls, values: list[Any] | tuple[Any, ...]) -> Range:
        ordered = tuple(sorted(set(values)))
        return cls("choice", ordered[0], ordered[-1], ordered)

    @property
    def log(self) -> bool:
        return self.kind == "loguniform"

    def describe(self, digits: int = 6) -> str:
        """``loguniform(0.0001, 0.01)``, ``uniform(0.1, 0.3)`` or ``choice[128, 512]`` (bounds to
        ``digits`` significant digits)."""
        if self.kind == "choice":
            return f"choice{list(self.values)}"
        return f"{self.kind}({self.low:.{digits}g}, {self.high:.{digits}g})"

    def contains(self, value: float) -> bool:
        if self.kind == "choice":
            return value in self.values
        return self.low <= value <= self.high

    def unit(self, value: float) -> float:
        """``value`` in [0, 1] coordinates: log scale where Table 1 samples log-uniformly, list
        position for a choice (the nearest listed value), linear otherwise."""
        if self.kind == "choice":
            nearest = min(self.values, key=lambda v: abs(v - value))
            return self.values.index(nearest) / max(len(self.values) - 1, 1)
        if self.high == self.low:
            return 0.0
        if self.log:
            return (math.log(value) - math.log(self.low)) / (math.log(self.high) - math.log(self.low))
        return (value - self.low) / (self.high - self.low)

    @classmethod
    def declared(cls, value: Any, where: str, integer: bool = False) -> Range:
        """The range a study declares under ``[space.<ALGO>]`` for an algorithm beyond Table 1:
        ``{ loguniform = [low, high] }``, ``{ uniform = [low, high] }`` or ``{ choice = [values] }``.

        ``integer``: the hyperparameter is an integer (:data:`INTEGER_HYPERPARAMETERS`); ``where``
        prefixes errors. Whether the constructor accepts the bounds is the study's check
        (:func:`shaprl_ray.study.space.declared_space`).
        """
        if not isinstance(value, Mapping) or len(value) != 1 or next(iter(value)) not in DECLARED_KINDS:
            raise StudyError(
                f"{where}: expected one of {{ loguniform = [low, high] }}, {{ uniform = [low, high] }}, "
                f"{{ choice = [values] }}; got {value!r}"
            )
        kind, bounds = next(iter(value.items()))
        numbers = bounds if isinstance(bounds, list) else [bounds]
        if not numbers or not all(_is_number(v) for v in numbers):
            raise StudyError(f"{where}: expected numbers, got {bounds!r}")
        if integer and not all(_is_int(v) for v in numbers):
            raise StudyError(f"{where}: {where.rsplit('.', 1)[-1]} is an integer, got {bounds!r}")
        if kind == "choice":
            return cls.choice(numbers)
        if len(numbers) != 2 or not numbers[0] < numbers[1]:
            raise StudyError(f"{where}: expected [low, high] with low < high, got {bounds!r}")
        return cls(kind, float(numbers[0]), float(numbers[1]))

    def narrow(self, value: Any, where: str) -> Range:
        """This range narrowed by a study's ``[space.<ALGO>]`` entry, never widened.

        ``value`` is ``[low, high]`` or one number for a continuous range (kept log-uniform or
        uniform), a list of allowed values or one value for a choice. ``where`` prefixes errors.
        """
        if self.kind == "choice":
            values = value if isinstance(value, list) else [value]
            if not values or any(not _is_int(v) or v not in self.values for v in values):
                raise StudyError(f"{where}: {value!r} is not a non-empty subset of Table 1's {list(self.values)}")
            return Range.choice(values)
        if _is_number(value):
            low = high = value
        elif isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value):
            low, high = value
        else:
            raise StudyError(f"{where}: expected a number or [low, high], got {value!r}")
        if not (self.low <= low <= high <= self.high):
            raise StudyError(f"{where}: {value!r} leaves Table 1's range [{self.low:g}, {self.high:g}]")
        if low == high:
            return Range.choice([float(low)])
        return Range(self.kind, float(low), float(high))


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


_SHARED = {"learning_rate": Range("loguniform", 1e-4, 1e-2), "gamma": Range("loguniform", 0.8, 0.999)}

#: The paper's Table 1: algorithm -> {hyperparameter: range}, in the paper's order.
TABLE1: Mapping[str, Mapping[str, Range]] = MappingProxyType(
    {
        "PPO": {**_SHARED, "clip_range": Range("uniform", 0.1, 0.3), "n_steps": Range.choice([128, 512, 1024, 2048])},
        "A2C": {**_SHARED, "gae_lambda": Range("uniform", 0.9, 0.99), "vf_coef": Range("uniform", 0.25, 1.0)},
        "DDPG": {
            **_SHARED,
            "tau": Range("uniform", 0.001, 0.01),
            "buffer_size": Range.choice([10_000, 100_000, 1_000_000]),
        },
        "SAC": {**_SHARED, "tau": Range("uniform", 0.001, 0.01), "ent_coef": Range("uniform", 0.01, 0.2)},
    }
)


#: Stable-Baselines3's constructor defaults of the Table 1 hyperparameters (SB3 2.x; a test reads
#: them back from SB3's signatures). Two lie outside Table 1: A2C's ``gae_lambda`` 1.0 (Table 1:
#: uniform(0.9, 0.99)) and SAC's ``ent_coef`` ``"auto"`` (learned during training, starting at 1.0:
#: no number). :mod:`shaprl_ray.analysis.tunability` says how it treats each.
SB3_DEFAULTS: Mapping[str, Mapping[str, float | int | str]] = MappingProxyType(
    {
        "PPO": {"learning_rate": 3e-4, "gamma": 0.99, "clip_range": 0.2, "n_steps": 2048},
        "A2C": {"learning_rate": 7e-4, "gamma": 0.99, "gae_lambda": 1.0, "vf_coef": 0.5},
        "DDPG": {"learning_rate": 1e-3, "gamma": 0.99, "tau": 0.005, "buffer_size": 1_000_000},
        "SAC": {"learning_rate": 3e-4, "gamma": 0.99, "tau": 0.005, "ent_coef": "auto"},
    }
)


def ordered_algorithms(names: Iterable[str]) -> list[str]:
    """The distinct ``names`` in the analyses' order: the paper's four in the paper's order, then
    the algorithms a study declared, alphabetically."""
    present = set(names)
    return [a for a in ALGORITHMS if a in present] + sorted(present - set(ALGORITHMS))


def algorithm_class(name: str) -> type[Any] | None:
    """The class called ``name`` in :data:`ALGORITHM_LIBRARIES` (the first that has it), or None.

    Imports the library (and PyTorch): only a study or an analysis of such an algorithm calls it.
    """
    for library in ALGORITHM_LIBRARIES:
        try:
            module = importlib.import_module(library)
        except ImportError:
            continue
        found = getattr(module, name, None)
        if isinstance(found, type) and hasattr(found, "learn"):
            return found
    return None


def class_defaults(name: str) -> dict[str, Any]:
    """The constructor defaults of ``name``'s class (:func:`algorithm_class`) for the dataset's
    hyperparameter columns it takes, read from its signature.

    Raises :class:`~shaprl_ray.errors.StudyError` for a name neither library (installed) has.
    """
    cls = algorithm_class(name)
    if cls is None:
        raise StudyError(f"{name}: neither {' nor '.join(ALGORITHM_LIBRARIES)} has such an algorithm")
    params = inspect.signature(cls.__init__).parameters
    return {h: params[h].default for h in HYPERPARAMETERS if h in params}


def library_defaults(algorithm: str) -> Mapping[str, Any]:
    """The defaults ``algorithm`` trains with where a study samples nothing: :data:`SB3_DEFAULTS`
    for the paper's four, its class's (:func:`class_defaults`) for any other."""
    return SB3_DEFAULTS[algorithm] if algorithm in SB3_DEFAULTS else class_defaults(algorithm)


@dataclass(frozen=True)
class Side:
    """One side of a testbed for one task: the environment a policy trains or is evaluated in.

    :param id: a registered gymnasium id (``"Hopper-v5"``) or an entry point ``"module:Class"`` of a
        ``gymnasium.Env`` subclass, which is registered under that name for the study
    :param kwargs: keyword arguments of ``gymnasium.make`` (the environment's own, or
        ``max_episode_steps``)
    :param perturbed: relative scales of :data:`PERTURBATIONS` applied to the side's MuJoCo model at
        every reset (``{"friction": 0.5}``); empty: the environment's own physics
    """

    id: str
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    perturbed: Mapping[str, float] = field(default_factory=dict)

    def digest(self) -> str:
        """The first 12 hex digits of the SHA-256 of the side's kwargs and scales (sorted JSON):
        two sides with the same id and digest make the same environment."""
        text = json.dumps({"kwargs": dict(self.kwargs), "perturbed": dict(self.perturbed)}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def describe(self) -> str:
        """``Hopper-v5``, with its kwargs and scales where it has any."""
        extra = [f"{k}={v!r}" for k, v in self.kwargs.items()] + [f"{k} x{v:g}" for k, v in self.perturbed.items()]
        return f"{self.id} ({', '.join(extra)})" if extra else self.id


@dataclass(frozen=True)
class Testbed:
    """Which two environments face each other, per task: the built-in ``twin`` and ``pybullet-gym``
    (sides ``mujoco`` and ``pybullet``, directions :data:`DIRECTIONS`) and any a study declares
    (sides ``a`` and ``b``, directions :data:`SIDE_DIRECTIONS`).

    :param name: the rows' ``testbed``
    :param tasks: task -> side -> :class:`Side`
    """

    name: str
    tasks: Mapping[str, Mapping[str, Side]]

    @property
    def builtin(self) -> bool:
        return self.name in TESTBEDS

    @property
    def directions(self) -> Mapping[str, tuple[str, str]]:
        """The testbed's transfer directions -> (source side, target side)."""
        return DIRECTIONS if self.builtin else SIDE_DIRECTIONS

    def side(self, task: str, side: str) -> Side:
        """The environment of ``task`` on ``side``; :class:`~shaprl_ray.errors.StudyError` for a
        task the testbed does not have."""
        if task not in self.tasks:
            raise StudyError(
                f"task {task} has no environment in testbed {self.name!r}; it has: {', '.join(self.tasks)}"
            )
        return self.tasks[task][check_name("side", side, self.tasks[task])]

    def to_dict(self) -> dict[str, Any]:
        """The testbed as a study file's ``[testbed]`` table: its ``name``, and a table per task."""
        tasks = {
            task: {
                name: {"id": s.id, "kwargs": dict(s.kwargs), "perturbed": dict(s.perturbed)}
                for name, s in sides.items()
            }
            for task, sides in self.tasks.items()
        }
        return {"name": self.name, **tasks}


@functools.cache
def builtin_testbed(name: str) -> Testbed:
    """The built-in testbed ``name`` (:data:`TESTBEDS`) as a declaration: MuJoCo's ``<Task>-v5``
    against the task's PyBullet environment in that testbed, for each task that has one."""
    check_name("testbed", name, TESTBEDS)
    return Testbed(
        name,
        {
            task: {"mujoco": Side(spec.mujoco_id), "pybullet": Side(spec.pybullet_ids[name])}
            for task, spec in SPECS.items()
            if name in spec.pybullet_ids
        },
    )


def sides_of(direction: str) -> tuple[str, str]:
    """(source side, target side) of any direction: a built-in testbed's engines, a declared one's sides."""
    every = {**DIRECTIONS, **SIDE_DIRECTIONS}
    return every[check_name("direction", direction, every)]


def engines_of(direction: str) -> tuple[str, str]:
    """(source engine, target engine) of a transfer direction (``"mj2pb"`` or ``"pb2mj"``)."""
    return DIRECTIONS[check_name("direction", direction, DIRECTIONS)]


def env_id(task: str, engine: str, testbed: str = "twin") -> str:
    """Gymnasium id of ``task`` in ``engine`` within the built-in ``testbed`` (the dataset's
    ``source_env`` and ``target_env``), from :func:`builtin_testbed`: gymnasium's own ``Hopper-v5``
    for MuJoCo in every testbed; for PyBullet the project's twin ``shaprl/HopperPyBullet-v5`` or the
    paper's ``shaprl/HopperPyBulletGym-v0``.

    Raises :class:`~shaprl_ray.errors.StudyError` for a task the testbed does not have.
    """
    spec = get_task(task)
    declared = builtin_testbed(testbed)
    if check_name("engine", engine, ENGINES) == "mujoco":
        return spec.mujoco_id  # the same in every testbed, one without the task's PyBullet side included
    return declared.side(task, engine).id


def tasks_in(testbed: str) -> tuple[str, ...]:
    """The tasks that the built-in ``testbed`` has a PyBullet environment for, in :data:`TASKS`'s order."""
    return tuple(builtin_testbed(testbed).tasks)


def env_testbed(source_env: str, target_env: str) -> str:
    """The testbed of a trial from its two gymnasium ids (one of them is MuJoCo's, the same in both).

    Raises :class:`~shaprl_ray.errors.StudyError` for an id no testbed makes.
    """
    for env in (source_env, target_env):
        for testbed in TESTBEDS:
            if any(sides["pybullet"].id == env for sides in builtin_testbed(testbed).tasks.values()):
                return testbed
    raise StudyError(f"no testbed has the environments {source_env!r} and {target_env!r}")


def applicable(algorithm: str) -> tuple[str, ...]:
    """The Table 1 hyperparameters of ``algorithm``; the dataset holds null in the others."""
    return tuple(TABLE1[check_name("algorithm", algorithm, ALGORITHMS)])


def python_config(config: Mapping[str, Any]) -> dict[str, Any]:
    """A configuration in plain Python types: ``n_steps`` and ``buffer_size`` as ints, the rest floats.

    Configurations pass through pandas and JSON, where a list-valued hyperparameter turns into a
    float (``512.0``); SB3 wants the integer.
    """
    return {name: int(value) if name in INTEGER_HYPERPARAMETERS else float(value) for name, value in config.items()}
