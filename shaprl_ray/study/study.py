"""Study descriptions: which trials to run, read from a TOML or YAML file or a built-in preset.

A study file names a subset of the paper's grid and the budgets; every key it omits takes the
``paper`` preset's value, and ``preset = "small"`` starts from another preset instead.
``example.toml`` beside this module is a study file with every key, each explained in a comment
(docs/studies.md shows it; :data:`EXAMPLE_STUDY` is its path).

Tables merge key by key with the preset's; lists and values replace. Any problem raises
:class:`~shaprl_ray.errors.StudyError` with one line that names the field.

The module's length is the study file's every key: its parsing, its checks with their one-line
errors, the presets and defaults, and the stored study's round trip on resume.
"""

from __future__ import annotations

import inspect
import itertools
import math
import re
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

import yaml

from shaprl_ray.errors import StudyError, did_you_mean
from shaprl_ray.study import space
from shaprl_ray.vocab import (
    ALGORITHM_LIBRARIES,
    ALGORITHMS,
    BACKENDS,
    HYPERPARAMETERS,
    PERTURBATIONS,
    PROTOCOLS,
    SIDE_DIRECTIONS,
    TABLE1,
    TASKS,
    TESTBEDS,
    Range,
    Side,
    Testbed,
    algorithm_class,
    builtin_testbed,
)

PRESETS = ("paper", "paper-original", "small", "smoke", "laptop", "twin-pilot")
#: A study file with every key, each explained in a comment.
EXAMPLE_STUDY = resources.files("shaprl_ray.study").joinpath("example.toml")
#: Study keys that only schedule trials: a rerun on a study folder may change them, while every
#: other key decides the plan or what a trial computes and must match the stored study.
SCHEDULING_KEYS = ("retries", "resources", "tracking")
#: Study keys added since the first release, with the value a study folder written before them
#: implies: such a folder resumes as it was made (its trials recorded the final budget only).
LEGACY_VALUES: Mapping[str, Any] = MappingProxyType({"checkpoints": [1.0]})
#: SB3 arguments the trial sets itself; a study may not override them.
RESERVED_SB3 = ("policy", "env", "seed", "verbose", "tensorboard_log", "device", "_init_setup_model")
#: The least value of SB3's count arguments (their constructors do not check them all: PPO trains
#: nothing with n_epochs = 0 and fails later with a negative batch_size).
SB3_LEAST = {
    "n_steps": 1,
    "batch_size": 1,
    "n_epochs": 1,
    "buffer_size": 1,
    "train_freq": 1,
    "policy_delay": 1,
    "target_update_interval": 1,
    "stats_window_size": 1,
    "learning_starts": 0,
}
#: Extra study-level SB3 options the trial turns into SB3 objects, per algorithm.
EXTRA_SB3 = {"DDPG": ("action_noise_std",), "SAC": ("action_noise_std",)}
#: What a study may write for a backend by the name of its library or framework: the backend meant.
BACKEND_ALIASES = {"stable-baselines3": "sb3", "torch": "sb3", "pytorch": "sb3", "sbx-rl": "sbx", "jax": "sbx"}


@dataclass(frozen=True)
class Resources:
    """What one trial holds while it runs (Ray resources)."""

    cpu: float = 1
    """CPUs per trial; torch gets ``floor(cpu)`` intra-op threads."""
    gpu: float = 0
    """GPUs per trial; fractions share a GPU."""
    memory: float = 0
    """GiB of memory Ray reserves for each trial (its logical ``memory`` resource: a node runs only
    as many trials as fit, and the autoscaler counts it); 0 reserves none."""

    def ray_resources(self) -> dict[str, float]:
        """The resources as ``tune.with_resources`` takes them (memory in bytes)."""
        resources = {"cpu": self.cpu, "gpu": self.gpu}
        if self.memory:
            resources["memory"] = self.memory * 2**30
        return resources


@dataclass(frozen=True)
class SensitivityOptions:
    """The ``[sensitivity]`` table: whether and how each trial measures S(theta)."""

    enabled: bool = False
    """Record S(theta) of every trained policy (costs (1 + 2 x 3 physics parameters) x episodes episodes)."""
    delta: float = 0.05
    """Relative perturbation of each physics scale, in (0, 1)."""
    episodes: int = 5
    """Evaluation episodes per perturbed physics (at least 2)."""


@dataclass(frozen=True)
class TrackingOptions:
    """The ``[tracking]`` table: training watched as it runs, written under the study folder; all off by default."""

    tensorboard: bool = False
    """SB3's TensorBoard logs of every trial (losses, episode returns, speed) under
    ``<out>/tracking/tensorboard/<trial_id>/``: ``tensorboard --logdir <out>/tracking/tensorboard``."""
    mlflow: bool = False
    """Ray Tune's MLflow callback: an MLflow run per trial, with its result, in ``<out>/tracking/mlruns``
    (``mlflow ui --backend-store-uri <out>/tracking/mlruns``; needs ``pip install mlflow``)."""
    wandb_project: str = ""
    """Ray Tune's Weights & Biases callback into this project, a run per trial; "" for none (needs
    ``pip install wandb`` and ``wandb login``, or ``WANDB_API_KEY``, on the driver's machine)."""


@dataclass(frozen=True)
class Study:
    """A validated study description; every field is a key of the study file."""

    name: str
    """Study name (the results' ``study`` column); defaults to the file's stem."""
    algorithms: tuple[str, ...]
    """SB3 algorithms: PPO, A2C, DDPG, SAC."""
    tasks: tuple[str, ...]
    """Tasks: InvertedPendulum, HalfCheetah, Hopper, Walker2d."""
    directions: tuple[str, ...]
    """Transfer directions: mj2pb (train MuJoCo, test PyBullet), pb2mj."""
    testbed: str | Testbed
    """Which environments face each other: a built-in testbed's name, ``twin`` (the project's
    PyBullet twins against MuJoCo's v5 tasks: the gap is the engines') or ``pybullet-gym`` (the
    paper's own PyBullet environments: the gap mixes the engines with task differences), or a
    ``[testbed]`` table that declares, per task, the environment of side ``a`` and side ``b``
    (:class:`~shaprl_ray.vocab.Testbed`; docs/custom-testbeds.md)."""
    protocol: str
    """How a trial trains and evaluates: ``fixed`` (exactly ``train_steps``, evaluation in fresh
    seeded environments) or ``paper`` (the paper script's evaluation callback and early stop, the
    source engine evaluated in the training environment itself). :data:`~shaprl_ray.vocab.PROTOCOLS`."""
    backend: str
    """Which library's learners train the agents: ``sb3`` (Stable-Baselines3 on PyTorch) or ``sbx``
    (SBX on JAX, the ``[jax]`` extra), each with SB3's defaults. :data:`~shaprl_ray.vocab.BACKENDS`."""
    configs: int
    """Sampled configurations per (algorithm, task, direction)."""
    seeds: int
    """Training seeds per configuration."""
    train_steps: int
    """Environment steps of training per trial."""
    eval_episodes: int
    """Evaluation episodes per engine."""
    checkpoints: tuple[int | float, ...]
    """When each trial evaluates its policy in both engines, with the final evaluation's episodes and
    seeds: fractions of ``train_steps`` (floats in (0, 1]) or step counts (integers in [1,
    train_steps]), increasing. The final budget is always evaluated; :attr:`budgets` resolves them."""
    seed: int
    """Seed of the plan (configurations and training seeds)."""
    retries: int
    """Ray Tune retries of a trial whose worker died."""
    save_models: bool
    """Keep each trained policy as an SB3 zip under ``<out>/models/``."""
    resources: Resources = field(default_factory=Resources)
    """Per-trial resources (``[resources]``)."""
    space: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Table 1 narrowed per algorithm (``[space.<ALGO>]``), never widened."""
    sb3: dict[str, dict[str, Any]] = field(default_factory=dict)
    """SB3 constructor arguments other than Table 1's, per algorithm (``[sb3.<ALGO>]``)."""
    sensitivity: SensitivityOptions = field(default_factory=SensitivityOptions)
    """Physics sensitivity S(theta) of every policy (``[sensitivity]``)."""
    tracking: TrackingOptions = field(default_factory=TrackingOptions)
    """Logs of training as it runs (``[tracking]``); changes nothing a trial computes."""

    @property
    def declared_testbed(self) -> Testbed:
        """The testbed as a declaration, a built-in one's included (:func:`~shaprl_ray.vocab.builtin_testbed`)."""
        return self.testbed if isinstance(self.testbed, Testbed) else builtin_testbed(self.testbed)

    @property
    def testbed_name(self) -> str:
        """The rows' ``testbed``."""
        return self.declared_testbed.name

    @property
    def budgets(self) -> tuple[int, ...]:
        """The training steps at which each trial is evaluated (a dataset row each), the last ``train_steps``."""
        return resolve_checkpoints(self.checkpoints, self.train_steps)

    @property
    def n_trials(self) -> int:
        """Planned trials: algorithms x tasks x directions x configs x seeds."""
        return len(self.algorithms) * len(self.tasks) * len(self.directions) * self.configs * self.seeds

    def search_space(self, algorithm: str) -> dict[str, Range]:
        """Table 1 of ``algorithm`` as narrowed by the study's ``[space.<algorithm>]`` table, or for
        an algorithm beyond the paper's four the space that table declares."""
        if algorithm not in TABLE1:
            return space.declared_space(algorithm, self.space.get(algorithm, {}))
        return space.restrict(algorithm, self.space.get(algorithm, {}))

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        for key in ("algorithms", "tasks", "directions", "checkpoints"):
            data[key] = list(data[key])
        if isinstance(self.testbed, Testbed):
            data["testbed"] = self.testbed.to_dict()
        return data

    def to_toml(self) -> str:
        """The fully resolved study as TOML; loading it gives back an equal study."""
        return dump_toml(self.to_dict())


def load_study(name_or_path: str | Path) -> Study:
    """A preset by name (``paper``, ``paper-original``, ``small``, ``smoke``) or a ``.toml`` / ``.yaml``
    study file."""
    text = str(name_or_path)
    if text in PRESETS:
        return parse_study(_preset(text), default_name=text)
    path = Path(text)
    if not path.is_file():
        hint = did_you_mean(text, PRESETS)
        raise StudyError(
            f"study {text!r}: no such file and no preset of that name{hint} (presets: {', '.join(PRESETS)})"
        )
    return parse_study(_read(path), default_name=path.stem, source=path.name)


def parse_study(data: Mapping[str, Any], default_name: str = "study", source: str = "study") -> Study:
    """Validate a study mapping (as read from a file) on top of its preset and the ``paper`` one."""
    if not isinstance(data, Mapping):
        raise StudyError(f"{source}: expected a table of keys, got {type(data).__name__}")
    data = dict(data)
    base = _preset("paper")
    preset = data.pop("preset", None)
    if preset is not None:
        if preset not in PRESETS:
            raise StudyError(f"{source}: preset: unknown preset {preset!r}; expected one of {', '.join(PRESETS)}")
        base = _merge(base, _preset(preset))
    base["name"] = default_name  # a study is named after its file unless it says otherwise
    merged = _merge(base, data)
    if isinstance(merged.get("testbed"), Mapping):
        # A declared testbed brings its own tasks and sides: every one of them unless the study names some.
        if "tasks" not in data:
            merged["tasks"] = [k for k in merged["testbed"] if k != "name"]
        if "directions" not in data:
            merged["directions"] = list(SIDE_DIRECTIONS)
    named = "checkpoints" in data or (preset is not None and "checkpoints" in _preset(preset))
    if merged.get("protocol") == "paper" and not named:
        # The paper's script evaluates on its own schedule: the fixed protocol's default checkpoints
        # do not apply to it unless the study names some (which is then refused).
        merged["checkpoints"] = [1.0]
    try:
        return _validate(merged)
    except StudyError as exc:
        raise StudyError(f"{source}: {_one_line(str(exc))}") from None


def _one_line(message: str) -> str:
    """``message`` with the control characters a key or value of the file may bring (a newline in
    a YAML key) written as escapes, so that a refusal stays one line."""
    return re.sub(r"[\x00-\x1f\x7f]", lambda m: repr(m.group())[1:-1], message)


def stored_study(stored_text: str, where: str) -> Study:
    """The study a folder stores (its ``study.toml``, at ``where``), keys it predates at their
    :data:`LEGACY_VALUES` (its trials were made so)."""
    try:
        data = tomllib.loads(stored_text)
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{where}/study.toml: cannot parse: {' '.join(str(exc).split())}") from None
    return parse_study(
        {**{k: v for k, v in LEGACY_VALUES.items() if k not in data}, **data}, source=f"{where}/study.toml"
    )


def resumed_study(stored_text: str, study: Study, where: str) -> Study:
    """The study a run on a folder that stores ``stored_text`` (its ``study.toml``) trains: ``study``,
    with the keys the folder predates at their :data:`LEGACY_VALUES` (its trials were made so).

    Raises :class:`StudyError` naming the first other key, scheduling keys aside
    (:data:`SCHEDULING_KEYS`), whose value differs: the folder holds a different study.
    """
    stored = stored_study(stored_text, where)
    predated = [k for k in LEGACY_VALUES if k not in tomllib.loads(stored_text)]
    if predated:
        study = replace(study, **{k: getattr(stored, k) for k in predated})
    for f in fields(Study):
        if f.name not in SCHEDULING_KEYS and getattr(stored, f.name) != getattr(study, f.name):
            raise StudyError(
                f"{where}: holds a different study ({f.name} is {getattr(stored, f.name)!r} there, "
                f"{getattr(study, f.name)!r} here); choose another --out"
            )
    return study


def _validate(d: dict[str, Any]) -> Study:
    known = {f.name for f in fields(Study)}
    unknown = sorted(set(d) - known)
    if unknown:
        hint = did_you_mean(unknown[0], known)
        raise StudyError(f"{unknown[0]}: unknown key{hint}; study keys are {', '.join(sorted(known | {'preset'}))}")
    if not isinstance(d["name"], str) or not d["name"] or "/" in d["name"]:
        raise StudyError(f"name: expected a non-empty string without '/', got {d['name']!r}")
    testbed = _testbed(d["testbed"])
    declared = testbed if isinstance(testbed, Testbed) else builtin_testbed(testbed)
    study = Study(
        name=d["name"],
        algorithms=_algorithms(d["algorithms"], d["space"]),
        tasks=_names("tasks", d["tasks"], declared.tasks if isinstance(testbed, Testbed) else TASKS),
        directions=_names("directions", d["directions"], declared.directions),
        testbed=testbed,
        protocol=_choice("protocol", d["protocol"], PROTOCOLS),
        backend=_backend(d["backend"]),
        configs=_integer("configs", d["configs"], 1),
        seeds=_integer("seeds", d["seeds"], 1),
        train_steps=_integer("train_steps", d["train_steps"], 1),
        eval_episodes=_integer("eval_episodes", d["eval_episodes"], 1),
        checkpoints=_checkpoints(d["checkpoints"], d["train_steps"]),
        seed=_integer("seed", d["seed"], 0),
        retries=_integer("retries", d["retries"], 0),
        save_models=_boolean("save_models", d["save_models"]),
        resources=_resources(d["resources"]),
        space=_per_algorithm("space", d["space"]),
        sb3=_per_algorithm("sb3", d["sb3"]),
        sensitivity=_sensitivity(d["sensitivity"]),
        tracking=_tracking(d.get("tracking", {})),
    )
    absent = [task for task in study.tasks if task not in declared.tasks]
    if absent:
        raise StudyError(
            f"tasks: testbed {declared.name} has no environment for {', '.join(absent)}; "
            f"its tasks are {', '.join(declared.tasks)}"
        )
    if study.sensitivity.enabled and study.testbed == "pybullet-gym" and "pb2mj" in study.directions:
        raise StudyError(
            "sensitivity.enabled: S(theta) perturbs the source engine's physics, and the paper's PyBullet "
            "environments (testbed pybullet-gym, direction pb2mj) have no physics scales"
        )
    if isinstance(testbed, Testbed) and study.sensitivity.enabled:
        raise StudyError(
            "sensitivity.enabled: S(theta) perturbs a built-in testbed's engines; a declared testbed has none"
        )
    if isinstance(testbed, Testbed) and study.protocol == "paper":
        raise StudyError(
            "protocol: the paper protocol runs the paper's own environments; a declared testbed takes fixed"
        )
    if study.protocol == "paper" and study.budgets != (study.train_steps,):
        raise StudyError(
            "checkpoints: the paper protocol evaluates on its own schedule and may stop early; "
            f"set checkpoints = [1.0] (got {list(study.checkpoints)})"
        )
    for algorithm in study.space:
        study.search_space(algorithm)
    beyond = [a for a in study.algorithms if a not in TABLE1]
    if beyond and study.backend != "sb3":
        raise StudyError(f'algorithms: {beyond[0]} is trained by its own library\'s class; set backend = "sb3"')
    for algorithm, overrides in study.sb3.items():
        _check_sb3(algorithm, overrides)
    return study


def _table_keys(key: str, value: Any, table: type) -> dict[str, Any]:
    valid = [f.name for f in fields(table)]
    if not isinstance(value, Mapping):
        raise StudyError(f"{key}: expected a table with keys {', '.join(valid)}, got {value!r}")
    unknown = sorted(set(value) - set(valid))
    if unknown:
        raise StudyError(f"{key}.{unknown[0]}: unknown key{did_you_mean(unknown[0], valid)}; valid: {', '.join(valid)}")
    return {**asdict(table()), **value}


def _testbed(value: Any) -> str | Testbed:
    """A built-in testbed's name, or a ``[testbed]`` table: ``name`` and, per task, sides ``a`` and ``b``."""
    if not isinstance(value, Mapping):
        return _choice("testbed", value, TESTBEDS)
    name = value.get("name")
    if not isinstance(name, str) or not name or "/" in name or name in TESTBEDS:
        raise StudyError(f"testbed.name: expected a new testbed's name (not {', '.join(TESTBEDS)}), got {name!r}")
    tasks = {task: sides for task, sides in value.items() if task != "name"}
    if not tasks:
        raise StudyError(f"testbed: {name} declares no task; add [testbed.<Task>] with a and b")
    declared = {}
    for task, sides in tasks.items():
        if not isinstance(sides, Mapping) or set(sides) != {"a", "b"}:
            raise StudyError(f"testbed.{task}: expected a table with the two sides a and b, got {sides!r}")
        declared[task] = {side: _side(f"testbed.{task}.{side}", sides[side]) for side in ("a", "b")}
    return Testbed(name, declared)


def _side(where: str, value: Any) -> Side:
    """One side: a gymnasium id (or ``"module:Class"``), or a table of ``id``, ``kwargs`` and ``perturbed``."""
    if isinstance(value, str):
        value = {"id": value}
    valid = ("id", "kwargs", "perturbed")
    if not isinstance(value, Mapping) or not isinstance(value.get("id"), str) or not value["id"]:
        raise StudyError(f"{where}: expected a gymnasium id or a table with id (and kwargs, perturbed), got {value!r}")
    unknown = sorted(set(value) - set(valid))
    if unknown:
        raise StudyError(
            f"{where}.{unknown[0]}: unknown key{did_you_mean(unknown[0], valid)}; valid: {', '.join(valid)}"
        )
    kwargs, perturbed = value.get("kwargs", {}), value.get("perturbed", {})
    if not isinstance(kwargs, Mapping):
        raise StudyError(f"{where}.kwargs: expected a table of gymnasium.make arguments, got {kwargs!r}")
    if not isinstance(perturbed, Mapping):
        raise StudyError(f"{where}.perturbed: expected a table of physics scales, got {perturbed!r}")
    for key, scale in perturbed.items():
        if key not in PERTURBATIONS:
            hint = did_you_mean(key, PERTURBATIONS)
            raise StudyError(
                f"{where}.perturbed.{key}: no such physics parameter{hint}; valid: {', '.join(PERTURBATIONS)}"
            )
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (math.isfinite(scale) and scale > 0):
            raise StudyError(f"{where}.perturbed.{key}: a scale must be a positive number, got {scale!r}")
    return Side(value["id"], dict(kwargs), {key: float(scale) for key, scale in perturbed.items()})


def _sensitivity(value: Any) -> SensitivityOptions:
    value = _table_keys("sensitivity", value, SensitivityOptions)
    enabled = _boolean("sensitivity.enabled", value["enabled"])
    delta = value["delta"]
    if isinstance(delta, bool) or not isinstance(delta, (int, float)) or not 0 < delta < 1:
        raise StudyError(f"sensitivity.delta: expected a relative perturbation in (0, 1), got {delta!r}")
    episodes = _integer("sensitivity.episodes", value["episodes"], 2)
    return SensitivityOptions(enabled=enabled, delta=float(delta), episodes=episodes)


def _tracking(value: Any) -> TrackingOptions:
    value = _table_keys("tracking", value, TrackingOptions)
    project = value["wandb_project"]
    if not isinstance(project, str):
        raise StudyError(f"tracking.wandb_project: expected a project name (a string), got {project!r}")
    return TrackingOptions(
        tensorboard=_boolean("tracking.tensorboard", value["tensorboard"]),
        mlflow=_boolean("tracking.mlflow", value["mlflow"]),
        wandb_project=project,
    )


def resolve_checkpoints(checkpoints: Iterable[int | float], train_steps: int) -> tuple[int, ...]:
    """Checkpoints as training steps (a fraction ``f`` is ``round(f * train_steps)``, at least 1),
    with ``train_steps`` itself last whether or not it is listed."""
    steps = [max(1, round(c * train_steps)) if isinstance(c, float) else int(c) for c in checkpoints]
    return tuple(sorted(set(steps) | {train_steps}))


def _checkpoints(value: Any, train_steps: Any) -> tuple[int | float, ...]:
    expected = "a non-empty list of fractions of train_steps in (0, 1] or step counts in [1, train_steps]"
    if not isinstance(value, list) or not value:
        raise StudyError(f"checkpoints: expected {expected}, got {value!r}")
    for c in value:
        if isinstance(c, bool) or not isinstance(c, (int, float)):
            raise StudyError(f"checkpoints: expected {expected}, got {c!r}")
        if isinstance(c, float) and not (0 < c <= 1):
            raise StudyError(f"checkpoints: a fraction must lie in (0, 1], got {c!r} (step counts are integers)")
        if isinstance(c, int) and isinstance(train_steps, int) and not (1 <= c <= train_steps):
            raise StudyError(f"checkpoints: {c} steps lies outside [1, train_steps = {train_steps}]")
    if isinstance(train_steps, int) and train_steps >= 1:
        steps = [max(1, round(c * train_steps)) if isinstance(c, float) else c for c in value]
        if any(b <= a for a, b in itertools.pairwise(steps)):
            raise StudyError(f"checkpoints: must increase, got {value!r} ({steps} steps of {train_steps})")
    return tuple(value)


def _algorithms(value: Any, declared: Any) -> tuple[str, ...]:
    """The study's algorithms: the paper's four, and any other SB3 or sb3-contrib class whose space
    the study declares under ``[space.<ALGO>]``."""
    own = [a for a in declared if a not in ALGORITHMS] if isinstance(declared, Mapping) else []
    if isinstance(value, list):
        for name in value:
            if isinstance(name, str) and name not in ALGORITHMS and name not in own:
                known = algorithm_class(name) is not None
                why = (
                    "has no declared space; add [space.{0}] with a distribution per hyperparameter"
                    if known
                    else ("is neither one of the paper's nor a class of " + " or ".join(ALGORITHM_LIBRARIES))
                )
                hint = "" if known else did_you_mean(name, ALGORITHMS)
                raise StudyError(f"algorithms: {name}{hint} {why.format(name)} (the paper's: {', '.join(ALGORITHMS)})")
    return _names("algorithms", value, (*ALGORITHMS, *own))


def _names(key: str, value: Any, valid: Iterable[str]) -> tuple[str, ...]:
    valid = tuple(valid)
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise StudyError(f"{key}: expected a non-empty list of names from {', '.join(valid)}, got {value!r}")
    for v in value:
        if v not in valid:
            raise StudyError(f"{key}: unknown name {v!r}{did_you_mean(v, valid)}; expected one of {', '.join(valid)}")
    if len(set(value)) != len(value):
        raise StudyError(f"{key}: names repeat in {value!r}")
    return tuple(value)


def _choice(key: str, value: Any, valid: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in valid:
        raise StudyError(
            f"{key}: unknown value {value!r}{did_you_mean(str(value), valid)}; expected one of {', '.join(valid)}"
        )
    return value


def _backend(value: Any) -> str:
    alias = BACKEND_ALIASES.get(str(value).lower())
    if isinstance(value, str) and alias is not None:
        expected = ", ".join(BACKENDS)
        raise StudyError(f"backend: unknown value {value!r} (did you mean {alias!r}?); expected one of {expected}")
    return _choice("backend", value, BACKENDS)


def _integer(key: str, value: Any, minimum: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool):
        raise StudyError(f"{key}: expected an integer, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise StudyError(f"{key}: must be at least {minimum}, got {value}")
    return value


def _boolean(key: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise StudyError(f"{key}: expected true or false, got {value!r}")
    return value


def _resources(value: Any) -> Resources:
    out = _table_keys("resources", value, Resources)
    for key, v in out.items():
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0:
            raise StudyError(f"resources.{key}: expected a non-negative number, got {v!r}")
    if out["cpu"] <= 0:
        raise StudyError(f"resources.cpu: must be positive, got {out['cpu']!r}")
    return Resources(**out)


def _per_algorithm(key: str, value: Any) -> dict[str, dict[str, Any]]:
    if not isinstance(value, Mapping):
        raise StudyError(f"{key}: expected a table per algorithm, got {value!r}")
    for algorithm, table in value.items():
        if algorithm not in ALGORITHMS and algorithm_class(algorithm) is None:
            hint = did_you_mean(algorithm, ALGORITHMS)
            libraries = " nor ".join(ALGORITHM_LIBRARIES)
            raise StudyError(
                f"{key}.{algorithm}: unknown algorithm{hint}: not one of {', '.join(ALGORITHMS)}, and neither "
                f"{libraries} has it"
            )
        if not isinstance(table, Mapping):
            raise StudyError(f"{key}.{algorithm}: expected a table, got {table!r}")
    return {algorithm: dict(table) for algorithm, table in value.items()}


def _check_sb3(algorithm: str, overrides: Mapping[str, Any]) -> None:
    cls = algorithm_class(algorithm)  # imports torch: only when a study overrides something
    params = inspect.signature(cls.__init__).parameters if cls is not None else {}
    sampled = TABLE1.get(algorithm, HYPERPARAMETERS)
    for key, value in overrides.items():
        where = f"sb3.{algorithm}.{key}"
        if key in sampled:
            raise StudyError(
                f"{where}: a Table 1 hyperparameter is sampled; narrow it under [space.{algorithm}] instead"
            )
        if key in RESERVED_SB3:
            raise StudyError(f"{where}: set by the trial itself and cannot be overridden")
        if key == "action_noise_std" and key in EXTRA_SB3.get(algorithm, ()):
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not value >= 0:
                raise StudyError(f"{where}: expected a non-negative number, got {value!r}")
            continue
        if key not in params:
            raise StudyError(f"{where}: not an argument of stable_baselines3.{algorithm}")
        _check_sb3_value(where, value, params[key].default, key)


def _check_sb3_value(where: str, value: Any, default: Any, key: str) -> None:
    """Refuse an override that every trial would fail on: one of another kind than the argument's
    default (an integer for an integer, a number for a float, true/false for a flag), or a count
    below its least value. A default of None or a class takes anything (SB3 checks those)."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, bool):
        ok, kind = isinstance(value, bool), "true or false"
    elif isinstance(default, int):  # some (train_freq) also take [n, "step" | "episode"]
        ok, kind = (isinstance(value, int) and not isinstance(value, bool)) or isinstance(value, list), "an integer"
    elif isinstance(default, float):
        ok, kind = number and math.isfinite(value), "a finite number"
    elif isinstance(default, str):  # "auto" or a number (SAC's target_entropy)
        ok, kind = isinstance(value, str) or number, "a string or a number"
    else:
        return
    if not ok:
        raise StudyError(f"{where}: expected {kind}, like its default {default!r}; got {value!r}")
    least = SB3_LEAST.get(key)
    if least is not None and isinstance(value, int) and value < least:
        raise StudyError(f"{where}: expected at least {least}, got {value!r}")


def _preset(name: str) -> dict[str, Any]:
    return tomllib.loads(resources.files("shaprl_ray.study").joinpath(f"presets/{name}.toml").read_text())


def _read(path: Path) -> dict[str, Any]:
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StudyError(f"{path.name}: not UTF-8 text (byte {exc.start}); a study file is TOML or YAML") from None
    except OSError as exc:
        raise StudyError(f"{path.name}: cannot read: {exc.strerror or exc}") from None
    try:
        if path.suffix in (".yaml", ".yml"):
            return yaml.safe_load(text) or {}
        return tomllib.loads(text)
    except (tomllib.TOMLDecodeError, yaml.YAMLError) as exc:
        raise StudyError(f"{path.name}: cannot parse: {' '.join(str(exc).split())}") from None


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


# tomllib reads TOML but cannot write it; studies only hold scalars, lists and tables.
def dump_toml(data: Mapping[str, Any], prefix: str = "") -> str:
    lines, tables = [], []
    for key, value in data.items():
        if isinstance(value, Mapping):
            tables.append((key, value))
        else:
            lines.append(f"{key} = {_toml_value(value)}")
    text = "\n".join(lines) + ("\n" if lines else "")
    for key, value in tables:
        name = f"{prefix}{key}"
        if any(not isinstance(v, Mapping) for v in value.values()) or not value:
            text += f"\n[{name}]\n"
        text += dump_toml(value, prefix=f"{name}.")
    return text


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise StudyError(f"cannot write {value!r} to TOML")
