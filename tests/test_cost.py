"""The cost before the run: ``shaprl plan`` and the estimate ``shaprl sweep`` prints first."""

from __future__ import annotations

import subprocess
import sys

import pytest

from shaprl_ray.study.cost import estimate, load_rates, measured, schedule
from shaprl_ray.study.plan import build_plan
from shaprl_ray.study.study import load_study, parse_study
from shaprl_ray.vocab import engines_of


def test_a_trial_is_its_training_plus_an_evaluation_per_budget_at_the_measured_rates() -> None:
    rates = load_rates()
    study = load_study("paper")
    cost = estimate(study, cores=1)
    assert cost.trials == 9600 and not cost.unpriced and cost.slots == 1
    for cell in cost.cells:
        source, target = engines_of(cell.direction)
        train = study.train_steps / rates["train_steps_per_cpu_s"]["sb3"][f"{cell.algorithm}/{cell.task}/{source}"]
        assert cell.train_cpu_s == pytest.approx(train)
        lengths = rates["episode_steps"]  # the algorithm's measured length, else the task's, else the limit
        episode = {
            e: lengths.get(f"{cell.algorithm}/{cell.task}/{e}", lengths.get(f"{cell.task}/{e}", 1000))
            for e in (source, target)
        }
        per_budget = sum(
            study.eval_episodes * episode[e] / rates["eval_steps_per_cpu_s"]["sb3"][f"{cell.algorithm}/{cell.task}/{e}"]
            + rates["env_cpu_s"][f"{cell.task}/{e}"]  # each evaluation makes its environment
            for e in (source, target)
        )
        assert cell.eval_cpu_s == pytest.approx(4 * per_budget)  # 4 budgets
        assert cell.trial_cpu_s > cell.train_cpu_s + cell.eval_cpu_s
    assert cost.cpu_h == pytest.approx(sum(c.trials * c.trial_cpu_s for c in cost.cells) / 3600)


def test_an_episode_is_as_long_as_measured_else_as_a_policy_that_learned_nothing_stands() -> None:
    rates = load_rates()
    study = parse_study({"preset": "smoke", "algorithms": ["PPO"], "tasks": ["Hopper", "HalfCheetah"]})
    cost, limit = estimate(study, cores=1), estimate(study, cores=1, rates={**rates, "episode_steps": {}})
    assert limit.cpu_h == pytest.approx(cost.cpu_h_at_most)  # no measured lengths: every episode at the limit
    by_task = {c.task: c for c in cost.cells}
    at_limit = {c.task: c for c in limit.cells}
    assert by_task["Hopper"].eval_cpu_s < at_limit["Hopper"].eval_cpu_s  # a hopper that learned nothing falls
    assert by_task["HalfCheetah"].eval_cpu_s == pytest.approx(at_limit["HalfCheetah"].eval_cpu_s)  # never ends


def test_checkpoints_cost_their_evaluations_and_nothing_else() -> None:
    final_only = estimate(parse_study({"preset": "smoke", "checkpoints": [1.0]}), cores=1)
    quarters = estimate(load_study("smoke"), cores=1)
    for a, b in zip(final_only.cells, quarters.cells, strict=True):
        assert b.train_cpu_s == a.train_cpu_s and b.eval_cpu_s == pytest.approx(4 * a.eval_cpu_s)


def test_the_wall_time_is_a_longest_first_schedule_on_the_slots() -> None:
    assert schedule([3, 3, 2, 2, 2], 2) == 7  # LPT: 3+2+2 and 3+2
    assert schedule([5, 1, 1, 1], 3) == 5 and schedule([], 4) == 0
    study = load_study("laptop")
    one, eight = estimate(study, cores=1), estimate(study, cores=8)
    assert eight.slots == 8 and one.cpu_h == pytest.approx(eight.cpu_h)  # a core of its own per trial
    assert eight.wall_s < one.wall_s / 4


def test_a_cell_without_a_measured_rate_is_named_not_guessed() -> None:
    rates = dict(load_rates())
    rates["train_steps_per_cpu_s"] = {
        "sb3": {k: v for k, v in rates["train_steps_per_cpu_s"]["sb3"].items() if not k.startswith("SAC/Hopper/")}
    }
    study = parse_study({"preset": "smoke", "algorithms": ["PPO", "SAC"], "tasks": ["Hopper"]})
    cost = estimate(study, cores=1, rates=rates)
    assert sorted(cost.unpriced) == ["sb3 SAC/Hopper/mujoco", "sb3 SAC/Hopper/pybullet"]
    assert {c.algorithm for c in cost.cells} == {"PPO"} and cost.trials == 2


def test_memory_counts_the_replay_buffer_a_trial_fills() -> None:
    rates = load_rates()
    study = parse_study(
        {
            "preset": "smoke",
            "algorithms": ["DDPG", "PPO"],
            "tasks": ["Hopper"],
            "train_steps": 5000,
            "space": {"PPO": {"n_steps": [128]}},
        }
    )
    cells = {c.algorithm: c for c in estimate(study, cores=1).cells}
    ddpg, ppo = rates["footprint"]["DDPG/Hopper"], rates["footprint"]["PPO/Hopper"]
    # DDPG's Table 1 buffer reaches 1e6 transitions, but 5,000 steps fill 5,000 of them.
    assert cells["DDPG"].peak_mib == pytest.approx(ddpg["peak_rss_mib"] + 5000 * ddpg["transition_bytes"] / 2**20)
    assert cells["PPO"].peak_mib == pytest.approx(ppo["peak_rss_mib"])


def test_a_resumed_run_is_priced_for_the_trials_it_has_left() -> None:
    study = load_study("laptop")
    rows = build_plan(study)
    left = estimate(study, cores=2, trials=rows[:10])
    assert left.trials == 10 and left.cpu_h < estimate(study, cores=2).cpu_h / 5


def test_measured_rows_are_compared_with_the_estimate_of_the_trials_that_finished() -> None:
    study = load_study("laptop")
    plan = build_plan(study)
    rows = [
        {**r, "status": s, "cpu_s": c}
        for r, s, c in zip(plan[:3], ["ok", "failed", "lost"], [60.0, 30.0, None], strict=True)
    ]
    cpu_h, trials, priced = measured(study, rows)
    assert (cpu_h, trials) == (90 / 3600, 2)  # the lost trial measured nothing and is not priced either
    assert priced.cpu_h == pytest.approx(estimate(study, trials=plan[:2]).cpu_h)
    # a finished row without a CPU figure (NaN from a DataFrame's records) adds none, as a column sum skips it
    assert measured(study, [*rows, {**plan[3], "status": "ok", "cpu_s": float("nan")}])[:2] == (90 / 3600, 3)


def _plan(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "shaprl_ray", "plan", *args], capture_output=True, text=True)


@pytest.mark.parametrize("preset", ["paper", "laptop"])
def test_shaprl_plan_prints_the_presets_trials_and_core_hours(preset) -> None:
    out = _plan(preset, "--cores", "64")
    assert out.returncode == 0, out.stderr
    study = load_study(preset)
    cost = estimate(study)
    assert f"{study.n_trials:,} trials" in out.stdout
    hours = (
        f"{cost.cpu_h:,.0f}" if cost.cpu_h >= 100 else f"{cost.cpu_h:,.1f}" if cost.cpu_h >= 1 else f"{cost.cpu_h:.2f}"
    )
    assert f"CPU: {hours} core-hours" in out.stdout
    assert "on 64 core(s)" in out.stdout and "memory:" in out.stdout and "disk:" in out.stdout


def test_shaprl_plan_refuses_a_bad_study_as_sweep_does(tmp_path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('algorithms = ["PPO", "TD4"]\n')
    plan = _plan(str(bad))
    sweep = subprocess.run(
        [sys.executable, "-m", "shaprl_ray", "sweep", "--study", str(bad), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
    )
    assert plan.returncode == sweep.returncode == 2
    assert plan.stderr.replace("shaprl plan", "shaprl sweep") == sweep.stderr
    assert len(plan.stderr.strip().splitlines()) == 1 and not (tmp_path / "o").exists()


def test_the_shipped_rates_are_the_benchmarks_results() -> None:
    # rates.json is written from benchmarks/results/*.json by benchmarks/rates.py, never by hand.
    check = subprocess.run([sys.executable, "benchmarks/rates.py", "--check"], capture_output=True, text=True)
    assert check.returncode == 0, check.stderr


def test_a_declared_testbed_of_built_in_environments_is_priced_as_their_engines_and_its_own_are_named() -> None:
    from pathlib import Path

    studies = Path(__file__).resolve().parents[1] / "docs" / "studies"
    perturbed = estimate(load_study(studies / "perturbed-hopper.toml"), cores=1)
    twin = estimate(load_study(studies / "twin-hopper.toml"), cores=1)
    assert not perturbed.unpriced and {c.direction for c in perturbed.cells} == {"a2b", "b2a"}
    mj2pb = {c.algorithm: c for c in twin.cells}
    for cell in perturbed.cells:  # trains in MuJoCo's Hopper-v5 (perturbed or not), as the twin's mj2pb does
        assert cell.train_cpu_s == pytest.approx(mj2pb[cell.algorithm].train_cpu_s)
    point_mass = estimate(load_study(studies / "point-mass.toml"), cores=1)
    assert not point_mass.cells and len(point_mass.unpriced) == 4
    assert "sb3 PPO/PointMass/a (shaprl_ray.envs.point_mass:PointMassEnv (integrator='euler'))" in point_mass.unpriced


def test_an_interrupted_run_is_compared_on_the_trials_it_trained_not_on_those_it_set_out_to() -> None:
    import pyarrow as pa

    from shaprl_ray.training.sweep import trained_cost

    study = load_study("laptop")
    todo = build_plan(study)[:10]
    before = pa.table(
        {
            "trial_id": pa.array([], pa.string()),
            "status": pa.array([], pa.string()),
            "cpu_s": pa.array([], pa.float64()),
        }
    )
    # The run was stopped after three trials: one failed, two ok; one more had only started (lost).
    after = pa.table(
        {
            "trial_id": [r["trial_id"] for r in todo[:4]],
            "status": ["ok", "failed", "ok", "lost"],
            "cpu_s": [100.0, 20.0, 80.0, None],
        }
    )
    measured, estimated = trained_cost(study, todo, before, after)
    assert measured == pytest.approx(200 / 3600)
    assert estimated is not None and estimated == pytest.approx(estimate(study, trials=todo[:3]).cpu_h)
    assert estimated < estimate(study, trials=todo).cpu_h  # not the ten it set out to train
    assert trained_cost(study, todo, after, after) == (0.0, None)  # a run that trained nothing


def test_the_plan_says_when_its_rates_were_measured_on_another_cpu() -> None:
    from shaprl_ray.study.cost import _measured_where

    rates = {"sources": {"core_hours": {"cpu_model": "Intel(R) Xeon(R) Processor", "nproc": 2, "commit": "abc"}}}
    same = _measured_where(rates, here="Intel(R) Xeon(R) Processor")
    other = _measured_where(rates, here="AMD EPYC")
    assert same.startswith("measured on Intel(R) Xeon(R) Processor (2 cores) at commit abc") and "another" not in same
    assert other.startswith(same) and "this machine's CPU is another (AMD EPYC)" in other
    assert "bench_core_hours.py" in other
