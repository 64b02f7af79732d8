"""One trial, top to bottom: train an SB3 agent in the source engine, evaluate it in both engines.

:func:`run_trial` turns a plan row into a dataset row. It never raises for a problem of the
trial itself (an SB3 error, a diverged policy): the row then says ``status = "failed"`` and
``error`` says why, and the study goes on. It knows nothing about Ray; the sweep runs it inside
Tune trials, and it can be run alone::

    from shaprl_ray.plan import build_plan
    from shaprl_ray.study import load_study
    from shaprl_ray.trial import run_trial
    row = run_trial(build_plan(load_study("smoke"))[0])
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import stable_baselines3
import torch
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.vec_env import DummyVecEnv

import shaprl_ray.envs  # noqa: F401  (registers the PyBullet twins with gymnasium)
from shaprl_ray import space
from shaprl_ray.common import library_versions
from shaprl_ray.envs import engines_of, make_env
from shaprl_ray.sensitivity import policy_sensitivity

PROVENANCE = "shaprl-ray"


def run_trial(
    plan_row: Mapping[str, Any],
    sb3: Mapping[str, Any] | None = None,
    threads: int = 1,
    device: str = "cpu",
    model_dir: str | Path | None = None,
    sensitivity: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Train and evaluate the trial of ``plan_row``; return its dataset row.

    :param plan_row: a row of :func:`shaprl_ray.plan.build_plan` (identity, Table 1 values, budgets)
    :param sb3: extra SB3 constructor arguments for this algorithm (the study's ``[sb3.<ALGO>]``)
    :param threads: torch intra-op threads; one per CPU the trial holds, so trials don't contend
    :param device: torch device of the policy (``"cpu"``, ``"cuda"``)
    :param model_dir: save the trained model there as ``<trial_id>.zip``; None saves nothing
    :param sensitivity: ``{"delta": relative perturbation, "episodes": per perturbed physics}``:
        also record S(theta) at the source physics (:mod:`shaprl_ray.sensitivity`); None skips it
    """
    start = time.perf_counter()
    row: dict[str, Any] = {**plan_row, "status": "ok", "error": None, "provenance": PROVENANCE, **library_versions()}
    envs = []
    try:
        # Ray's OMP_NUM_THREADS handling differs between versions; set torch's pool ourselves.
        torch.set_num_threads(threads)
        if torch.get_num_threads() != threads:
            raise RuntimeError(f"torch runs {torch.get_num_threads()} threads, wanted {threads}")

        # 1. the agent: MlpPolicy, SB3's defaults, Table 1's values, the study's overrides
        algorithm, task, seed = row["algorithm"], row["task"], int(row["seed"])
        source, target = engines_of(row["direction"])
        train_env = DummyVecEnv([lambda: Monitor(make_env(task, source))])
        envs.append(train_env)
        hyperparameters = {name: row[name] for name in space.applicable(algorithm)}
        kwargs = dict(sb3 or {})
        noise_std = kwargs.pop("action_noise_std", None)
        if noise_std:
            n = train_env.action_space.shape[0]
            kwargs["action_noise"] = NormalActionNoise(np.zeros(n), noise_std * np.ones(n))
        model = getattr(stable_baselines3, algorithm)(
            "MlpPolicy",
            train_env,
            seed=seed,
            device=device,
            verbose=0,
            tensorboard_log=None,
            **hyperparameters,
            **kwargs,
        )

        # 2. training for the budget
        train_start = time.perf_counter()
        model.learn(total_timesteps=int(row["train_steps"]), progress_bar=False)
        row["steps_per_s"] = model.num_timesteps / (time.perf_counter() - train_start)
        bad = [name for name, p in model.policy.named_parameters() if not torch.isfinite(p).all()]
        if bad:
            raise FloatingPointError(f"diverged: non-finite policy parameters ({bad[0]})")

        # 3. the final deterministic policy, in the source engine and in the target engine
        for side, engine in (("source", source), ("target", target)):
            eval_env = DummyVecEnv([lambda engine=engine: Monitor(make_env(task, engine))])
            envs.append(eval_env)
            eval_env.seed(seed)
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

        # 4. optionally, how fragile the policy is to its own engine's physics (Theorem 1)
        if sensitivity:
            s = policy_sensitivity(
                model, task, source, episodes=int(sensitivity["episodes"]), delta=float(sensitivity["delta"]), seed=seed
            )
            if not np.isfinite(s.norm):
                raise FloatingPointError("diverged: non-finite physics sensitivity")
            row["sensitivity"], row["sensitivity_json"] = s.norm, s.to_json()

        if model_dir is not None:
            path = Path(model_dir) / f"{row['trial_id']}.zip"
            path.parent.mkdir(parents=True, exist_ok=True)
            model.save(path)
            row["model_path"] = str(path)
    except Exception as exc:  # a trial's failure is data, not a crash of the study
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}"[:2000])
        for key in (
            "j_source",
            "j_source_std",
            "j_target",
            "j_target_std",
            "ep_len_source",
            "ep_len_target",
            "gap",
            "sensitivity",
            "sensitivity_json",
        ):
            row[key] = None
    finally:
        for env in envs:
            env.close()
    row["wall_s"] = time.perf_counter() - start
    return row
