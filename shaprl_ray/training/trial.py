"""One trial, top to bottom: train an SB3 agent in the source engine, evaluate it in both engines.

:func:`run_trial` turns a plan row into a dataset row, in four stages: build the agent, train it,
evaluate its final deterministic policy in the source and the target engine, and optionally
measure its physics sensitivity S(theta). It never raises for a problem of the trial itself (an
SB3 error, a diverged policy): the row then says ``status = "failed"`` and ``error`` says why, and
the study goes on. It knows nothing about Ray; the sweep runs it inside Tune trials, and it can be
run alone::

    from shaprl_ray.study.plan import build_plan
    from shaprl_ray.study.study import load_study
    from shaprl_ray.training.trial import run_trial
    row = run_trial(build_plan(load_study("smoke"))[0])
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import stable_baselines3
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from shaprl_ray.common import library_versions
from shaprl_ray.envs import make_env
from shaprl_ray.envs.twin import TWIN_VERSION
from shaprl_ray.store.schema import failed_row
from shaprl_ray.study.study import SensitivityOptions
from shaprl_ray.training.sensitivity import policy_sensitivity
from shaprl_ray.vocab import applicable, engines_of

PROVENANCE = "shaprl-ray"


def run_trial(
    plan_row: Mapping[str, Any],
    sb3: Mapping[str, Any] | None = None,
    threads: int = 1,
    device: str = "cpu",
    model_dir: str | Path | None = None,
    sensitivity: SensitivityOptions | None = None,
) -> dict[str, Any]:
    """Train and evaluate the trial of ``plan_row``; return its dataset row.

    :param plan_row: a row of :func:`shaprl_ray.study.plan.build_plan` (identity, Table 1 values, budgets)
    :param sb3: extra SB3 constructor arguments for this algorithm (the study's ``[sb3.<ALGO>]``)
    :param threads: torch intra-op threads; one per CPU the trial holds, so trials don't contend
    :param device: torch device of the policy (``"cpu"``, ``"cuda"``)
    :param model_dir: save the trained model there as ``<trial_id>.zip``; None saves nothing
    :param sensitivity: also record S(theta) at the source physics with these settings
        (:mod:`shaprl_ray.training.sensitivity`); None skips it
    """
    start = time.perf_counter()
    row: dict[str, Any] = {
        **plan_row,
        "status": "ok",
        "error": None,
        "provenance": PROVENANCE,
        "twin_version": TWIN_VERSION,  # every direction trains or evaluates in the twin
        **library_versions(),
    }
    envs: list[VecEnv] = []
    try:
        # Ray's OMP_NUM_THREADS handling differs between versions; set torch's pool ourselves.
        torch.set_num_threads(threads)
        if torch.get_num_threads() != threads:
            raise RuntimeError(f"torch runs {torch.get_num_threads()} threads, wanted {threads}")
        model = build_agent(row, sb3 or {}, device, envs)
        train(model, row)
        evaluate(model, row, envs)
        if sensitivity is not None:
            measure_sensitivity(model, row, sensitivity)
        if model_dir is not None:
            row["model_path"] = save_model(model, Path(model_dir) / f"{row['trial_id']}.zip")
    except Exception as exc:  # a trial's failure is data, not a crash of the study
        row = failed_row(row, f"{type(exc).__name__}: {exc}")
    finally:
        for env in envs:
            env.close()
    row["wall_s"] = time.perf_counter() - start
    return row


def build_agent(row: Mapping[str, Any], sb3: Mapping[str, Any], device: str, envs: list[VecEnv]) -> BaseAlgorithm:
    """Stage 1: MlpPolicy in the source engine, SB3's defaults, Table 1's values, the study's overrides."""
    algorithm, task = row["algorithm"], row["task"]
    source, _ = engines_of(row["direction"])
    train_env = _vec_env(task, source)
    envs.append(train_env)
    hyperparameters = {name: row[name] for name in applicable(algorithm)}
    kwargs = dict(sb3)
    noise_std = kwargs.pop("action_noise_std", None)
    if noise_std:
        n = int(np.prod(train_env.action_space.shape or (1,)))
        kwargs["action_noise"] = NormalActionNoise(np.zeros(n), noise_std * np.ones(n))
    return getattr(stable_baselines3, algorithm)(
        "MlpPolicy",
        train_env,
        seed=int(row["seed"]),
        device=device,
        verbose=0,
        tensorboard_log=None,
        **hyperparameters,
        **kwargs,
    )


def train(model: BaseAlgorithm, row: dict[str, Any]) -> None:
    """Stage 2: train for the budget; a policy with non-finite parameters has diverged."""
    train_start = time.perf_counter()
    model.learn(total_timesteps=int(row["train_steps"]), progress_bar=False)
    row["steps_per_s"] = model.num_timesteps / (time.perf_counter() - train_start)
    bad = [name for name, p in model.policy.named_parameters() if not torch.isfinite(p).all()]
    if bad:
        raise FloatingPointError(f"diverged: non-finite policy parameters ({bad[0]})")


def evaluate(model: BaseAlgorithm, row: dict[str, Any], envs: list[VecEnv]) -> None:
    """Stage 3: the final deterministic policy's returns in the source and the target engine, and the gap."""
    source, target = engines_of(row["direction"])
    for side, engine in (("source", source), ("target", target)):
        eval_env = _vec_env(row["task"], engine)
        envs.append(eval_env)
        eval_env.seed(int(row["seed"]))
        returns, lengths = evaluate_policy(
            model,
            eval_env,
            n_eval_episodes=int(row["eval_episodes"]),
            deterministic=True,
            return_episode_rewards=True,
        )
        if not np.isfinite(returns).all():
            raise FloatingPointError(f"diverged: non-finite return in the {side} engine")
        row[f"j_{side}"], row[f"j_{side}_std"] = float(np.mean(returns)), float(np.std(returns))
        row[f"ep_len_{side}"] = float(np.mean(lengths))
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


def _vec_env(task: str, engine: str) -> DummyVecEnv:
    """``task`` in ``engine`` as SB3's one-environment vector env, episodes recorded by a Monitor."""

    def make() -> Monitor:
        return Monitor(make_env(task, engine))

    return DummyVecEnv([make])


def save_model(model: BaseAlgorithm, path: Path) -> str:
    """Save ``model`` as an SB3 zip at ``path``; return the path."""
    path.parent.mkdir(parents=True, exist_ok=True)
    model.save(path)
    return str(path)
