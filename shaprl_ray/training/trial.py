"""One trial, top to bottom: train an SB3 agent in the source engine, evaluate it in both engines.

The agent is Stable-Baselines3's, or with ``backend = "sbx"`` SBX's JAX learner built with SB3's
defaults (:mod:`shaprl_ray.training.backends`); the row records which (``backend``).

:func:`run_trial` turns a plan row into dataset rows, in four stages: build the agent, train it,
evaluate its final deterministic policy in the source and the target engine, and optionally
measure its physics sensitivity S(theta). With ``checkpoints`` it also evaluates the policy as it
is at those training steps, in the same way (the same episodes and evaluation seeds as the final
evaluation), from a callback inside training: one row per checkpoint, with its ``budget``, before
the final row. Deterministic evaluation draws no random numbers, so the final row is the same with
or without checkpoints. It never raises for a problem of the trial itself (an SB3 error, a diverged
policy): the final row then says ``status = "failed"`` and ``error`` says why (the checkpoints it
had passed keep their rows), and the study goes on. It knows nothing about Ray; the sweep runs it
inside Tune trials, and it can be run alone::

    from shaprl_ray.study.plan import build_plan
    from shaprl_ray.study.study import load_study
    from shaprl_ray.training.trial import run_trial
    *curve, final = run_trial(build_plan(load_study("smoke"))[0], checkpoints=(64, 128, 192))

The environments are those of the plan row's testbed (its ``source_env`` and ``target_env``): a
built-in one's, or the sides of the study's declared testbed (``testbed``, with their kwargs and
physics scales); the row records the testbed's name as ``testbed`` and each side's digest. Two
protocols (:data:`~shaprl_ray.vocab.PROTOCOLS`, the study's ``protocol``):

- ``fixed``: train exactly ``train_steps`` steps, then evaluate in a fresh environment of each
  engine seeded with the trial's seed.
- ``paper``: what the paper's script (engineerkong/SHAP-RLROBO ``CrossEnvRLHyperparameter.py``)
  did, so its published rows can be reproduced: an ``EvalCallback`` of 5 deterministic episodes
  every ``max(1000, train_steps // 10)`` steps on the training environment itself (its episodes
  cut into the training episode), and the script's early stop (every ``max(1000, train_steps //
  20)`` steps it notes the mean return of the last 5 training episodes; when no note of the last 5
  rose by more than 0.005 over the one before, 3 checks in a row, training ends: at 35% of the
  budget at the earliest). The final policy is evaluated in the training environment itself, going
  on from where training left it, then in a target environment reset once with the seed.
"""

from __future__ import annotations

import io
import os
import time
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, EvalCallback
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from shaprl_ray.common import code_provenance, library_versions
from shaprl_ray.envs import make_env, make_side
from shaprl_ray.envs.twin import TWIN_VERSION
from shaprl_ray.store.schema import failed_row
from shaprl_ray.study.study import SensitivityOptions
from shaprl_ray.training.backends import agent_class, backend_versions, configure_jax, nonfinite_parameter
from shaprl_ray.training.policy_sensitivity import policy_sensitivity
from shaprl_ray.training.tracking import tensorboard_logger
from shaprl_ray.vocab import (
    BACKENDS,
    HYPERPARAMETERS,
    PROTOCOLS,
    Testbed,
    builtin_testbed,
    engines_of,
    env_testbed,
    sides_of,
)

PROVENANCE = "shaprl-ray"


def run_trial(
    plan_row: Mapping[str, Any],
    sb3: Mapping[str, Any] | None = None,
    threads: int = 1,
    device: str = "cpu",
    model_dir: str | Path | None = None,
    sensitivity: SensitivityOptions | None = None,
    protocol: str = "fixed",
    checkpoints: Sequence[int] = (),
    backend: str = "sb3",
    testbed: Testbed | None = None,
    tensorboard_dir: str | Path | None = None,
) -> list[dict[str, Any]]:
    """Train and evaluate the trial of ``plan_row``; return its dataset rows, the final one last.

    :param plan_row: a row of :func:`shaprl_ray.study.plan.build_plan` (identity, Table 1 values, budgets)
    :param sb3: extra SB3 constructor arguments for this algorithm (the study's ``[sb3.<ALGO>]``)
    :param threads: torch intra-op threads; one per CPU the trial holds, so trials don't contend
    :param device: torch device of the policy (``"cpu"``, ``"cuda"``)
    :param model_dir: save the trained model there as ``<trial_id>.zip``; None saves nothing
    :param sensitivity: also record S(theta) at the source physics with these settings
        (:mod:`shaprl_ray.training.policy_sensitivity`); None skips it
    :param protocol: ``"fixed"`` or ``"paper"`` (see the module docstring)
    :param checkpoints: training steps, below ``train_steps``, at which the policy is also evaluated
        (``fixed`` protocol only): a row each, before the final row
    :param backend: whose learners train: ``"sb3"`` or ``"sbx"`` (:data:`~shaprl_ray.vocab.BACKENDS`);
        SBX's get ``threads`` XLA threads and ``device``, their JIT compilation inside the trial's time
    :param testbed: the study's declared testbed; None: the built-in one the row's ids belong to
    :param tensorboard_dir: write SB3's TensorBoard logs to ``<tensorboard_dir>/<trial_id>/``; None writes none
    """
    start, cpu_start = time.perf_counter(), time.process_time()
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; expected one of {', '.join(PROTOCOLS)}")
    early = sorted(c for c in checkpoints if c < int(plan_row["train_steps"]))
    if early and protocol != "fixed":
        raise ValueError(f"checkpoints need the fixed protocol, not {protocol!r}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {', '.join(BACKENDS)}")
    testbed = testbed or builtin_testbed(env_testbed(plan_row["source_env"], plan_row["target_env"]))
    source, target = (testbed.side(plan_row["task"], side) for side in sides_of(plan_row["direction"]))
    row: dict[str, Any] = {
        **plan_row,
        "budget": int(plan_row["train_steps"]),
        "testbed": testbed.name,
        "source_env_digest": source.digest(),
        "target_env_digest": target.digest(),
        "status": "ok",
        "error": None,
        "provenance": PROVENANCE,
        # Every direction of the twin testbed trains or evaluates in the twin; the paper's uses none.
        "twin_version": TWIN_VERSION if testbed.name == "twin" else None,
        **library_versions(),
        **code_provenance(),
        **backend_versions(backend),
    }
    curve: list[dict[str, Any]] = []
    envs: list[VecEnv] = []
    try:
        # Ray's OMP_NUM_THREADS handling differs between versions; set torch's pool ourselves.
        torch.set_num_threads(threads)
        if torch.get_num_threads() != threads:
            raise RuntimeError(f"torch runs {torch.get_num_threads()} threads, wanted {threads}")
        if backend == "sbx":
            configure_jax(threads, device)
        model = build_agent(row, sb3 or {}, device, envs, testbed)
        if tensorboard_dir is not None:
            model.set_logger(tensorboard_logger(Path(tensorboard_dir) / row["trial_id"]))
        if protocol == "paper":
            train_paper(model, row, envs[0])
            evaluate_paper(model, row, envs)
        else:
            clock = Clock(start, cpu_start)
            train(model, row, CheckpointEvaluation(early, row, curve, clock, testbed))
            evaluate(model, row, testbed)
        if tensorboard_dir is not None:  # what SB3 recorded since its last log interval, then the file closed
            model.logger.dump(model.num_timesteps)
            model.logger.close()
        if sensitivity is not None:
            measure_sensitivity(model, row, sensitivity)
    except Exception as exc:  # a trial's failure is data, not a crash of the study
        row = failed_row(row, f"{type(exc).__name__}: {exc}")
    finally:
        for env in envs:
            env.close()
    if model_dir is not None and row["status"] == "ok":
        # Outside the trial's failures: a disk that cannot take the zip is the infrastructure's
        # loss (its OSError ends the attempt; the sweep records it lost, error_kind io), not data.
        row["model_path"] = save_model(model, Path(model_dir) / f"{row['trial_id']}.zip")
    row["wall_s"], row["cpu_s"] = time.perf_counter() - start, time.process_time() - cpu_start
    return [*curve, row]


@dataclass(frozen=True)
class Clock:
    """When the trial started: wall (``time.perf_counter``) and this process's CPU (``time.process_time``)."""

    wall: float
    cpu: float

    def since(self) -> tuple[float, float]:
        """(wall, CPU) seconds since the start."""
        return time.perf_counter() - self.wall, time.process_time() - self.cpu


class CheckpointEvaluation(BaseCallback):
    """Evaluates the policy at each checkpoint during training, as :func:`evaluate` does at the end.

    A row per checkpoint goes to ``rows``: the trial's row with ``budget`` = the steps trained so
    far, its measurements, and its wall and CPU time so far; ``steps_per_s`` leaves the evaluations
    out. A checkpoint's evaluation failing (a diverged policy) ends training with that error.

    :param checkpoints: training steps at which to evaluate, increasing
    :param row: the trial's row so far (identity, hyperparameters, versions)
    :param rows: where the checkpoints' rows are appended
    :param clock: the trial's start
    :param testbed: the trial's testbed (None: the row's built-in one)
    """

    def __init__(
        self,
        checkpoints: Sequence[int],
        row: Mapping[str, Any],
        rows: list[dict[str, Any]],
        clock: Clock,
        testbed: Testbed | None = None,
    ):
        super().__init__(verbose=0)
        self.pending, self.row, self.rows, self.clock = list(checkpoints), row, rows, clock
        self.testbed = testbed
        self.evaluating_s = 0.0
        """Wall seconds spent in checkpoint evaluations so far (not training)."""
        self.train_start = 0.0

    def _on_training_start(self) -> None:
        self.train_start = time.perf_counter()

    def _on_step(self) -> bool:
        while self.pending and self.num_timesteps >= self.pending[0]:
            budget = self.pending.pop(0)
            began = time.perf_counter()
            training_s = began - self.train_start - self.evaluating_s
            row = {**self.row, "budget": budget, "steps_per_s": self.num_timesteps / max(training_s, 1e-9)}
            _check_finite(self.model)
            evaluate(self.model, row, self.testbed)
            self.evaluating_s += time.perf_counter() - began
            row["wall_s"], row["cpu_s"] = self.clock.since()
            self.rows.append(row)
        return True


def build_agent(
    row: Mapping[str, Any], sb3: Mapping[str, Any], device: str, envs: list[VecEnv], testbed: Testbed | None = None
) -> BaseAlgorithm:
    """Stage 1: MlpPolicy in the source engine, SB3's defaults, Table 1's values, the study's overrides,
    from the row's backend's library."""
    algorithm = row["algorithm"]
    train_env = _vec_env(row, "source", testbed)
    envs.append(train_env)
    # A null value leaves the library's default (SAC's ent_coef "auto" has no number); the plan holds
    # null in every column the algorithm does not sample.
    hyperparameters = {name: row[name] for name in HYPERPARAMETERS if row.get(name) is not None}
    kwargs = dict(sb3)
    noise_std = kwargs.pop("action_noise_std", None)
    if noise_std:
        n = int(np.prod(train_env.action_space.shape or (1,)))
        kwargs["action_noise"] = NormalActionNoise(np.zeros(n), noise_std * np.ones(n))
    return agent_class(row.get("backend", "sb3"), algorithm)(
        "MlpPolicy",
        train_env,
        seed=int(row["seed"]),
        device=device,
        verbose=0,
        tensorboard_log=None,
        **hyperparameters,
        **kwargs,
    )


def train(model: BaseAlgorithm, row: dict[str, Any], checkpoints: CheckpointEvaluation | None = None) -> None:
    """Stage 2: train for the budget (evaluating at the checkpoints on the way); a policy with
    non-finite parameters has diverged. ``steps_per_s`` leaves the checkpoints' evaluations out."""
    train_start = time.perf_counter()
    model.learn(total_timesteps=int(row["train_steps"]), progress_bar=False, callback=checkpoints)
    evaluating = checkpoints.evaluating_s if checkpoints is not None else 0.0
    row["steps_per_s"] = model.num_timesteps / (time.perf_counter() - train_start - evaluating)
    _check_finite(model)


def _check_finite(model: BaseAlgorithm) -> None:
    bad = nonfinite_parameter(model)
    if bad:
        raise FloatingPointError(f"diverged: non-finite policy parameters ({bad})")


def evaluate(model: BaseAlgorithm, row: dict[str, Any], testbed: Testbed | None = None) -> None:
    """Stage 3: the deterministic policy's returns in fresh source and target environments seeded
    with the trial's seed, and the gap (at the end of training, and at each checkpoint)."""
    cpu = time.process_time()
    for side in ("source", "target"):
        eval_env = _vec_env(row, side, testbed)
        try:
            eval_env.seed(int(row["seed"]))
            _record_returns(model, row, side, eval_env)
        finally:
            eval_env.close()
    row["gap"] = row["j_source"] - row["j_target"]
    row["eval_cpu_s"] = time.process_time() - cpu


def _record_returns(model: BaseAlgorithm, row: dict[str, Any], side: str, env: VecEnv) -> None:
    """``eval_episodes`` deterministic episodes of ``model`` in ``env``: J, its std and the mean length."""
    returns, lengths = evaluate_policy(
        model,
        env,
        n_eval_episodes=int(row["eval_episodes"]),
        deterministic=True,
        return_episode_rewards=True,
        warn=False,
    )
    if not np.isfinite(returns).all():
        raise FloatingPointError(f"diverged: non-finite return in the {side} engine")
    row[f"j_{side}"], row[f"j_{side}_std"] = float(np.mean(returns)), float(np.std(returns))
    row[f"ep_len_{side}"] = float(np.mean(lengths))


class PaperEarlyStop(BaseCallback):
    """The paper script's ``EarlyStoppingCallback``, as it ran (``window_size=5, min_delta=0.005,
    patience=3``): every ``check_freq`` steps it notes the mean return of the last 5 training
    episodes (of all, if fewer) and keeps the last 5 notes; once it has 5, a check where no note rose
    by more than ``min_delta`` over the one before counts as a plateau, any other resets the count,
    and ``patience`` plateaus in a row end training.

    :param check_freq: steps between checks (the script: ``max(1000, train_steps // 20)``)
    """

    def __init__(self, check_freq: int, window: int = 5, min_delta: float = 0.005, patience: int = 3) -> None:
        super().__init__(verbose=0)
        self.check_freq, self.window, self.min_delta, self.patience = check_freq, window, min_delta, patience
        self.notes: list[float] = []
        self.plateaus = 0

    def _on_step(self) -> bool:
        if self.n_calls % self.check_freq or not self.model.ep_info_buffer:
            return True
        returns = [info["r"] for info in self.model.ep_info_buffer]
        self.notes = [*self.notes, float(np.mean(returns[-self.window :]))][-self.window :]
        if len(self.notes) == self.window:
            rose = any(b - a > self.min_delta for a, b in zip(self.notes, self.notes[1:], strict=False))
            self.plateaus = 0 if rose else self.plateaus + 1
            return self.plateaus < self.patience
        return True


def _paper_env(row: Mapping[str, Any], train_env: VecEnv) -> gym.Env:
    """The training environment as the paper's script handed it to its EvalCallback and final
    evaluation: the Monitor SB3 trains through (a gymnasium env, mj2pb), or the environment
    beneath it (pb2mj: SB3 put a gym 0.22 env behind shimmy and a Monitor of its own, which the
    callback's and the evaluation's own wrappers bypass)."""
    monitor = cast(Monitor, cast(DummyVecEnv, train_env).envs[0])
    return monitor if row["direction"] == "mj2pb" else monitor.env


def train_paper(model: BaseAlgorithm, row: dict[str, Any], train_env: VecEnv) -> None:
    """Stage 2 of the ``paper`` protocol: the budget, the evaluation callback on the training
    environment itself, and the early stop; ``model.num_timesteps`` is where training ended."""
    steps = int(row["train_steps"])
    # The script's EvalCallback also saved a best model and logs, which its published numbers never use.
    evaluation = EvalCallback(
        _paper_env(row, train_env),
        n_eval_episodes=5,
        eval_freq=max(1000, steps // 10),
        deterministic=True,
        verbose=0,
        warn=False,
    )
    train_start = time.perf_counter()
    model.learn(total_timesteps=steps, callback=CallbackList([evaluation, PaperEarlyStop(max(1000, steps // 20))]))
    row["steps_per_s"] = model.num_timesteps / (time.perf_counter() - train_start)
    _check_finite(model)


def evaluate_paper(model: BaseAlgorithm, row: dict[str, Any], envs: list[VecEnv]) -> None:
    """Stage 3 of the ``paper`` protocol: the final deterministic policy in the training environment
    itself (going on from its state after training), then in a target environment reset once with
    the trial's seed, each evaluated from an unseeded reset as the script's ``evaluate_policy`` did."""
    _, target = engines_of(row["direction"])
    _record_returns(model, row, "source", DummyVecEnv([lambda: _paper_env(row, envs[0])]))
    target_env = Monitor(make_env(row["task"], target, testbed=row["testbed"]))
    target_env.reset(seed=int(row["seed"]))
    target_vec = DummyVecEnv([lambda: target_env])
    envs.append(target_vec)
    _record_returns(model, row, "target", target_vec)
    row["gap"] = row["j_source"] - row["j_target"]


def measure_sensitivity(model: BaseAlgorithm, row: dict[str, Any], options: SensitivityOptions) -> None:
    """Stage 4 (optional): how fragile the policy is to its own engine's physics (Theorem 1)."""
    source, _ = engines_of(row["direction"])
    s = policy_sensitivity(
        model, row["task"], source, episodes=options.episodes, delta=options.delta, seed=int(row["seed"])
    )
    if not np.isfinite(s.norm):
        raise FloatingPointError("diverged: non-finite physics sensitivity")
    row["sensitivity"], row["sensitivity_se"], row["sensitivity_debiased"] = s.norm, s.norm_stderr, s.debiased
    row["sensitivity_j0"], row["sensitivity_curvature"] = s.j0, s.curvature_norm
    row["sensitivity_json"] = s.to_json()


def _vec_env(row: Mapping[str, Any], role: str, testbed: Testbed | None) -> DummyVecEnv:
    """The row's ``role`` (``"source"`` or ``"target"``) side of ``testbed`` (None: the row's built-in
    one) as SB3's one-environment vector env, episodes recorded by a Monitor."""
    testbed = testbed or builtin_testbed(row["testbed"])
    side = testbed.side(row["task"], sides_of(row["direction"])[("source", "target").index(role)])

    def make() -> Monitor:
        return Monitor(make_side(side))

    return DummyVecEnv([make])


def save_model(model: BaseAlgorithm, path: Path) -> str:
    """Save ``model`` as an SB3 zip at ``path``, whole or not at all (a temporary beside it,
    fsynced, renamed over ``path``); return the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    model.save(buffer)
    temporary = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with open(temporary, "wb") as f:
            f.write(buffer.getvalue())
            f.flush()
            os.fsync(f.fileno())
        os.replace(temporary, path)
    finally:
        temporary.unlink(missing_ok=True)
    return str(path)
