"""The main job in one command (``make demo``), and a short twin-transfer demo.

:func:`main_job` runs a study on an embedded local Ray, analyses it and writes the report; run it
again on the same folder and it trains only missing trials and re-analyses only a changed dataset.
"""

from __future__ import annotations

import time
from pathlib import Path

from shaprl_ray.store.results import ResultStore

ANALYSIS_DIR = "analysis"
FINGERPRINT = "dataset.sha256"


def main_job(study: str = "smoke", out: str | Path = "runs/demo", seed: int = 0) -> Path:
    """Sweep ``study`` into ``out``, analyse it into ``out/analysis``; return the report's path."""
    from shaprl_ray.analysis.options import fast
    from shaprl_ray.analysis.pipeline import run_analysis
    from shaprl_ray.report.page import REPORT_FILE, render_report
    from shaprl_ray.study.study import load_study
    from shaprl_ray.training.sweep import sweep

    out = Path(out)
    start = time.perf_counter()
    summary = sweep(load_study(study), out)
    print(f"sweep: {summary.line()}")
    analysis = out / ANALYSIS_DIR
    report = analysis / REPORT_FILE
    fingerprint = ResultStore(out).fingerprint()
    stamp = analysis / FINGERPRINT
    if report.exists() and stamp.exists() and stamp.read_text() == fingerprint:
        print(f"analysis: up to date with the dataset ({analysis})")
    else:
        render_report(run_analysis(out, analysis, fast(seed=seed)), analysis)
        stamp.write_text(fingerprint)
        print(f"analysis: written to {analysis}")
    print(f"done in {time.perf_counter() - start:.0f} s; report: {report.resolve()}")
    return report


def transfer_demo(task: str = "InvertedPendulum", steps: int = 20_000, episodes: int = 10, seed: int = 0) -> dict:
    """Train PPO for ``steps`` environment steps in each engine; print its return in both engines.

    :return: ``{direction: (J_source, J_target)}``, mean returns over ``episodes`` episodes.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.monitor import Monitor

    from shaprl_ray.envs import make_env
    from shaprl_ray.vocab import DIRECTIONS, engines_of, env_id

    torch.set_num_threads(1)
    results = {}
    for direction in DIRECTIONS:
        source, target = engines_of(direction)
        start = time.perf_counter()
        model = PPO("MlpPolicy", make_env(task, source), seed=seed, verbose=0)
        model.learn(total_timesteps=steps)
        returns: dict[str, float] = {}
        for engine in (source, target):
            env = Monitor(make_env(task, engine))
            env.reset(seed=seed + 10_000)
            mean, _ = evaluate_policy(model, env, n_eval_episodes=episodes, deterministic=True)
            returns[engine] = float(mean)  # type: ignore[arg-type]  # a float unless asked for episode lists
        results[direction] = (returns[source], returns[target])
        print(
            f"PPO {task}, trained {steps} steps in {source} ({env_id(task, source)}), "
            f"{time.perf_counter() - start:.0f} s:"
        )
        print(f"  return in {source:8s} {returns[source]:8.1f}   (source)")
        print(
            f"  return in {target:8s} {returns[target]:8.1f}   (target)   gap {returns[source] - returns[target]:+.1f}"
        )
    return results
