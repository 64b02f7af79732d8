"""Closed-loop validation: the configuration is the unit, the arms are fair, and the verdicts are honest.

Known answers on synthetic validation frames (no training): a configuration that is truly better
than random is found, one that is not is not; the test's null is exact and keeps its size where a
trial-level test would not; failures count against a configuration. One tiny real run trains the
plan through the sweep's machinery.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from synthetic_results import synthetic_summary

from shaprl_ray import cli
from shaprl_ray.analysis.multiple_testing import holm_adjusted
from shaprl_ray.analysis.sign_flip import sign_flip_test
from shaprl_ray.analysis.summary import (
    Selection,
    Summary,
    SurrogateScore,
    read_validation,
    write_summary,
    write_validation,
)
from shaprl_ray.errors import ShaprlError
from shaprl_ray.store.results import ResultStore, read_results
from shaprl_ray.study import space
from shaprl_ray.study.study import load_study
from shaprl_ray.validation.output import write_markdown
from shaprl_ray.validation.plan import (
    analysed_study,
    best_measured,
    engine_warnings,
    sb3_default,
    trust_warnings,
    validation_plan,
)
from shaprl_ray.validation.run import refuse_declared, run_validation
from shaprl_ray.validation.statistics import stratified_rank_test, validation_report
from shaprl_ray.vocab import TABLE1, env_id

PPO_BEST = {"learning_rate": 3e-3, "gamma": 0.9, "clip_range": 0.2, "n_steps": 128}
PPO_WORST = {"learning_rate": 1e-4, "gamma": 0.99, "clip_range": 0.3, "n_steps": 128}
CONTEXTS = ("Hopper/mj2pb", "Hopper/pb2mj", "Walker2d/mj2pb", "Walker2d/pb2mj")


def _selection(scope: str, goal: str, config: dict, contexts: dict[str, float], algorithm: str = "PPO") -> dict:
    return {
        "scope": scope,
        "goal": goal,
        "algorithm": algorithm,
        "config": config,
        "predicted": float(np.mean(list(contexts.values()))),
        "by_context": contexts,
        "expected_value": 0.0,
        "shap": {},
        "closest": [],
    }


def summary_of(selections: list[dict], dataset: Path, train_steps: int, eval_episodes: int) -> Summary:
    """A summary.json holding only what validate reads: the dataset, selections, target and budgets."""
    return synthetic_summary(
        dataset=str(dataset),
        study={"tasks": ["InvertedPendulum"], "train_steps": [train_steps], "eval_episodes": [eval_episodes]},
        selections=[Selection(**s) for s in selections],
    )


def dataset_rows(context: str, configs: list[dict], gaps: list[list[float | None]], algorithm: str = "PPO") -> list:
    """Study rows of ``configs`` in ``context`` with the given per-seed gaps (None: a failed trial)."""
    task, direction = context.split("/")
    source, target = ("mujoco", "pybullet") if direction == "mj2pb" else ("pybullet", "mujoco")
    rows = []
    for c, (config, values) in enumerate(zip(configs, gaps, strict=True)):
        for s, gap in enumerate(values):
            rows.append(
                {
                    "study": "synthetic",
                    "trial_id": f"{algorithm}-{task}-{direction}-c{c}-s{s}",
                    "config_id": f"{algorithm}-{task}-{direction}-c{c}",
                    "row_kind": "study",
                    "algorithm": algorithm,
                    "task": task,
                    "direction": direction,
                    "source_env": env_id(task, source),
                    "target_env": env_id(task, target),
                    "seed": s,
                    **config,
                    "train_steps": 256,
                    "eval_episodes": 2,
                    "j_source": None if gap is None else 100.0 + gap,
                    "j_target": None if gap is None else 100.0,
                    "gap": gap,
                    "status": "failed" if gap is None else "ok",
                    "provenance": "shaprl-ray",
                    "testbed": "twin",
                }
            )
    return rows


def validation_frame(plan: dict, mean_of, noise: float = 1.0, seed: int = 0, failed=()) -> pd.DataFrame:
    """Validation rows for every planned trial: gap = mean_of(config_id, arm) + N(0, noise)."""
    rng = np.random.default_rng(seed)
    rows = []
    for cid, arm in sorted(plan["arms"].items()):
        task, direction = arm["context"].split("/")
        for k, s in enumerate(plan["seeds"][arm["context"]]):
            tid = f"{cid}-s{k}"
            gap = float(mean_of(cid, arm) + rng.normal(0, noise))
            bad = tid in failed
            rows.append(
                {
                    "trial_id": tid,
                    "config_id": cid,
                    "seed": s,
                    "task": task,
                    "direction": direction,
                    "status": "failed" if bad else "ok",
                    "gap": None if bad else gap,
                    "j_source": None if bad else 0.0,
                    "j_target": None if bad else -gap,
                }
            )
    return pd.DataFrame(rows)


def _plan(selections: list[dict], **kwargs) -> dict:
    _, plan = validation_plan(selections, algorithms=["PPO"], train_steps=100, eval_episodes=2, **kwargs)
    return plan


# --- the plan -----------------------------------------------------------------------------------


def test_every_configuration_of_a_context_gets_the_same_seeds_and_controls_come_from_the_study_space() -> None:
    sels = [
        _selection("PPO", "best", PPO_BEST, {"Hopper/mj2pb": -5.0, "Hopper/pb2mj": 1.0}),
        _selection("pooled", "worst", {**PPO_WORST, "n_steps": 512}, {"Hopper/mj2pb": 50.0}),
    ]
    narrowed = {"PPO": space.restrict("PPO", {"n_steps": [128], "learning_rate": [1e-3, 2e-3]}), "A2C": TABLE1["A2C"]}
    rows, plan = validation_plan(
        sels, algorithms=["PPO", "A2C"], seeds=3, random_configs=4, train_steps=100, eval_episodes=2, spaces=narrowed
    )
    arms = plan["arms"]
    seeds_of: dict[str, set] = {}
    for r in rows:
        seeds_of.setdefault(f"{r['task']}/{r['direction']}", set()).add((r["config_id"], r["seed"]))
    for context, pairs in seeds_of.items():
        by_config: dict[str, list[int]] = {}
        for cid, s in pairs:
            by_config.setdefault(cid, []).append(s)
        assert {tuple(sorted(v)) for v in by_config.values()} == {tuple(sorted(plan["seeds"][context]))}
    assert len({tuple(v) for v in plan["seeds"].values()}) == 2  # contexts differ, configurations within do not
    best = arms["val-Hopper-mj2pb-PPO-best"]
    pooled = arms["val-Hopper-mj2pb-pooled-worst"]
    assert len(best["controls"]) == 4 and len(pooled["controls"]) == 8  # pooled: PPO's and A2C's, not all four
    assert {arms[c]["algorithm"] for c in pooled["controls"]} == {"PPO", "A2C"}
    for cid in best["controls"]:
        assert arms[cid]["config"]["n_steps"] == 128 and 1e-3 <= arms[cid]["config"]["learning_rate"] <= 2e-3
    # SB3's PPO default (n_steps 2048) is inside Table 1 but outside this study's space, and is said so.
    assert arms[best["default"]]["label"] == "SB3 default (outside the study's space)"
    assert arms[best["default"]]["config"]["n_steps"] == 2048
    assert pooled["default"] is None and pooled["incumbent"] is None  # worst selections: random only
    assert {r["row_kind"] for r in rows} == {"validation"} and len({r["trial_id"] for r in rows}) == len(rows)
    again, _ = validation_plan(
        sels, algorithms=["PPO", "A2C"], seeds=3, random_configs=4, train_steps=100, eval_episodes=2, spaces=narrowed
    )
    assert again == rows  # deterministic: a rerun resumes the same trials


def test_sb3_defaults_come_from_sb3_and_say_where_they_leave_table_1() -> None:
    config, label = sb3_default("A2C", TABLE1["A2C"])
    assert config == {"learning_rate": 7e-4, "gamma": 0.99, "gae_lambda": 1.0, "vf_coef": 0.5}
    assert label == "SB3 default (outside Table 1)"  # gae_lambda 1.0 is outside U(0.9, 0.99)
    assert sb3_default("PPO", TABLE1["PPO"]) == (
        {"learning_rate": 3e-4, "gamma": 0.99, "clip_range": 0.2, "n_steps": 2048},
        "SB3 default",
    )
    assert (sb3_default("DDPG", TABLE1["DDPG"])[0] or {})["buffer_size"] == 1_000_000
    config, why = sb3_default("SAC", TABLE1["SAC"])
    assert config is None and "ent_coef='auto'" in why
    # The A2C default is trained with its own gae_lambda, although plan_row checks Table 1.
    rows, plan = validation_plan(
        [_selection("A2C", "best", {"learning_rate": 1e-3, "gamma": 0.9, "gae_lambda": 0.95, "vf_coef": 0.5},
                    {"Hopper/mj2pb": 0.0}, algorithm="A2C")],
        algorithms=["A2C"], seeds=1, random_configs=1, train_steps=100, eval_episodes=2,
    )  # fmt: skip
    (default,) = [r for r in rows if plan["arms"][r["config_id"]]["arm"] == "default"]
    assert default["gae_lambda"] == 1.0
    _, plan = validation_plan(
        [_selection("SAC", "best", {"learning_rate": 1e-3, "gamma": 0.9, "tau": 0.005, "ent_coef": 0.1},
                    {"Hopper/mj2pb": 0.0, "Hopper/pb2mj": 0.0}, algorithm="SAC")],
        algorithms=["SAC"], seeds=1, random_configs=1, train_steps=100, eval_episodes=2,
    )  # fmt: skip
    assert not any(a["arm"] == "default" for a in plan["arms"].values())
    (note,) = plan["notes"]  # once, not once per context
    assert note == "no default arm for SAC: SB3's SAC default ent_coef='auto' is no number the dataset can hold"


def test_the_incumbent_is_the_best_seed_mean_with_failures_at_the_worst(tmp_path: Path) -> None:
    configs = [dict(PPO_BEST, learning_rate=lr) for lr in (1e-4, 1e-3, 5e-3)]
    # c0: mean 10; c1: a lucky seed at -50 and a failed one (the context's worst, 10): mean -20; c2: -5
    rows = dataset_rows("Hopper/mj2pb", configs, [[10.0, 10.0], [-50.0, None], [-5.0, -5.0]])
    ResultStore(tmp_path).write_rows(rows, name="all")
    frame = analysed_study(tmp_path).frame
    best = best_measured(frame, "gap")
    assert best[("Hopper/mj2pb", "PPO")]["source_config_id"] == "PPO-Hopper-mj2pb-c1"
    assert best[("Hopper/mj2pb", "PPO")]["recorded"] == pytest.approx((-50.0 + 10.0) / 2)
    assert best[("Hopper/mj2pb", None)] == best[("Hopper/mj2pb", "PPO")]
    assert best[("Hopper/mj2pb", "PPO")]["config"] == configs[1]


def test_the_space_and_the_sb3_settings_come_from_the_study_folder(tmp_path: Path) -> None:
    study = load_study("smoke")  # narrows PPO's n_steps to [128]
    store = ResultStore(tmp_path)
    store.write_plan(study.to_toml(), [])
    store.write_rows(dataset_rows("Hopper/mj2pb", [PPO_BEST], [[1.0]]), name="all")
    analysed = analysed_study(tmp_path)
    assert analysed.space_source == f"study.toml of {tmp_path}"
    assert analysed.space("PPO")["n_steps"].values == (128,)
    imported = tmp_path / "imported"
    ResultStore(imported).write_rows(dataset_rows("Hopper/mj2pb", [PPO_BEST], [[1.0]]), name="all")
    assert analysed_study(imported).space_source.startswith("Table 1")


def test_analysed_rows_from_other_engines_or_projects_are_named() -> None:
    frame = pd.DataFrame(dataset_rows("Hopper/pb2mj", [PPO_BEST], [[1.0]]))
    assert engine_warnings(frame, ["Hopper/pb2mj"]) == []
    paper = frame.assign(source_env="shaprl/HopperPyBulletGym-v0")
    (warning,) = engine_warnings(paper, ["Hopper/pb2mj"])
    assert "shaprl/HopperPyBulletGym-v0 -> Hopper-v5" in warning and "shaprl/HopperPyBullet-v5" in warning
    imported = frame.assign(provenance="shap-rlrobo@9dd2ef0:exp3/combined_HopperMuJoCoEnv-v0.csv")
    (warning,) = engine_warnings(imported, ["Hopper/pb2mj"])
    assert "imported" in warning and "shap-rlrobo" in warning


# --- the statistics -----------------------------------------------------------------------------


def test_the_stratified_rank_test_is_exact() -> None:
    # Best in both of two contexts among 1 + 3: p = (1/4)^2 exactly; half-ranks for ties.
    assert stratified_rank_test([[9, 1, 2, 3], [9, 1, 2, 3]]) == (1.0, 1 / 16, 16)
    share, p, n = stratified_rank_test([[2, 1, 2, 3]])
    assert (share, p, n) == (0.5, 0.75, 4)
    # Against a Monte Carlo of the same stratified permutation null, with unequal R per context.
    rng = np.random.default_rng(0)
    scores = [rng.normal(size=r + 1) + np.r_[0.8, np.zeros(r)] for r in (10, 10, 5, 2)]
    share, p, n = stratified_rank_test(scores)
    assert n == 11 * 11 * 6 * 3
    draws = 40_000
    null = np.zeros(draws)
    for v in scores:
        j = rng.integers(len(v), size=draws)
        beats = (v[j][:, None] > v[None, :]).sum(1) + 0.5 * ((v[j][:, None] == v[None, :]).sum(1) - 1)
        null += beats / (len(v) - 1)
    mc = np.mean(null / len(scores) >= share - 1e-12)
    assert p == pytest.approx(mc, abs=4 * np.sqrt(mc * (1 - mc) / draws))


def test_the_configuration_level_test_keeps_its_size_where_trial_level_mann_whitney_does_not() -> None:
    """H0: the selection is one more random configuration. Seeds cluster within configurations
    (configuration SD 1, seed SD 0.3): the review's W6 says a trial-level test is anti-conservative."""
    rng = np.random.default_rng(1)
    sims, contexts, r, k = 400, 4, 10, 3
    ours, mwu = 0, 0
    for _ in range(sims):
        trials = rng.normal(size=(contexts, r + 1, 1)) + 0.3 * rng.normal(size=(contexts, r + 1, k))
        _, p, _ = stratified_rank_test([-trials[c].mean(axis=1) for c in range(contexts)])
        ours += p < 0.05
        p_trials = stats.mannwhitneyu(trials[:, 0].ravel(), trials[:, 1:].ravel(), alternative="less").pvalue
        mwu += p_trials < 0.05
    assert ours / sims <= 0.05 + 2.5 * np.sqrt(0.05 * 0.95 / sims)
    assert mwu / sims > 0.10  # pseudo-replication: twice and more the nominal 5% of false "verdicts"


def test_sign_flip_test_is_exact_when_small_and_seeded_when_not() -> None:
    assert sign_flip_test([1.0, 2.0, 3.0]) == (2.0, 1 / 8, "exact", 8)
    assert sign_flip_test([1.0, -1.0])[1] == 0.75  # observed 0: three of four patterns reach it
    big = sign_flip_test(np.linspace(-1, 2, 24), seed=3)
    assert big[2:] == ("monte carlo", 9999) and big == sign_flip_test(np.linspace(-1, 2, 24), seed=3)


def test_holm_adjusts_step_down_and_ignores_untestable() -> None:
    assert holm_adjusted([0.01, 0.04, 0.03, None]) == pytest.approx([0.03, 0.06, 0.06, None])
    assert holm_adjusted([0.2, 0.9]) == pytest.approx([0.4, 0.9]) and holm_adjusted([0.5, 0.9]) == [1.0, 1.0]


# --- the report on synthetic frames with a known answer -----------------------------------------


def test_a_truly_better_configuration_is_found_and_an_equal_one_is_not() -> None:
    sels = [
        _selection("PPO", "best", PPO_BEST, dict.fromkeys(CONTEXTS, -1.0)),
        _selection("PPO", "worst", PPO_WORST, dict.fromkeys(CONTEXTS, 9.0)),
    ]
    plan = _plan(sels, seeds=3, random_configs=9)
    control_mean = {cid: 10.0 * (i % 9) for i, cid in enumerate(sorted(plan["arms"]))}

    def truly_better(cid: str, arm: dict) -> float:  # lower gap is better
        return -20.0 if arm["arm"] == "selected" and arm["goal"] == "best" else control_mean[cid]

    report = validation_report(validation_frame(plan, truly_better), plan, "gap")
    assert report.complete and report.failure_rates == {k: 0.0 for k in ("default", "random", "selected")}
    verdict = {(v.goal, v.comparison): v for v in report.verdicts}
    assert set(verdict) == {("best", "random"), ("best", "default"), ("worst", "random")}  # no incumbent given
    best = verdict[("best", "random")]
    assert best.statistic == 1.0 and best.p_value == pytest.approx(10.0**-4) and best.null == "exact"
    assert best.permutations == 10**4 and best.as_predicted is True
    assert verdict[("best", "default")].as_predicted is True  # 12 seed pairs, exact: p = 2^-12
    assert verdict[("best", "default")].p_value == pytest.approx(2.0**-12)
    entry = next(e for e in report.selections if e.goal == "best")
    assert entry.share_of_random_beaten == 1.0 and entry.rank == 1.0 and entry.n_controls == 9
    assert [v.p_holm for v in report.verdicts] == pytest.approx(holm_adjusted([v.p_value for v in report.verdicts]))

    def equal(cid: str, arm: dict) -> float:  # the selection sits at the controls' median
        return 40.0 if arm["arm"] in ("selected", "default") else control_mean[cid]

    report = validation_report(validation_frame(plan, equal, noise=0.01), plan, "gap")
    assert not any(v.as_predicted for v in report.verdicts)
    assert all((v.p_value or 0) > 0.3 for v in report.verdicts if v.comparison == "random")
    # j_target = -gap here, and higher is better: the same selection must still come out best.
    report = validation_report(validation_frame(plan, truly_better), plan, "j_target")
    assert {(v.goal, v.comparison): v.as_predicted for v in report.verdicts}[("best", "random")] is True


def test_a_failed_trial_counts_as_the_worst_value_not_as_missing() -> None:
    sels = [_selection("PPO", "best", PPO_BEST, dict.fromkeys(CONTEXTS, -1.0))]
    plan = _plan(sels, seeds=3, random_configs=9)
    selected = [cid for cid, a in plan["arms"].items() if a["arm"] == "selected"]
    # The selection's one surviving seed is the best of all, but two of its three seeds diverge.
    failed = {f"{cid}-s{k}" for cid in selected for k in (1, 2)}

    control_mean = {cid: 10.0 * (i % 9) for i, cid in enumerate(sorted(plan["arms"]))}

    def mean(cid: str, arm: dict) -> float:
        return -10.0 if arm["arm"] == "selected" else control_mean[cid]

    report = validation_report(validation_frame(plan, mean, failed=failed), plan, "gap")
    entry = report.selections[0]
    assert entry.measured_mean == pytest.approx(-10.0, abs=5) and entry.n_failed == 2
    assert (entry.scored_mean or 0) > (entry.control_mean or 0)  # two worst values outweigh one good one
    assert report.failure_rates["selected"] == pytest.approx(2 / 3)
    random = next(v for v in report.verdicts if v.comparison == "random")
    assert random.as_predicted is False and random.failure_rate_selection == pytest.approx(2 / 3)


def test_missing_planned_rows_mean_no_verdict() -> None:
    plan = _plan([_selection("PPO", "best", PPO_BEST, {"Hopper/mj2pb": -1.0})], seeds=2, random_configs=3)
    frame = validation_frame(plan, lambda cid, arm: 0.0)
    report = validation_report(frame.iloc[1:], plan, "gap")
    assert not report.complete and report.verdicts == [] and report.missing_trials == [frame["trial_id"].iloc[0]]


def test_the_markdown_page_is_made_from_validation_json_alone(tmp_path: Path) -> None:
    plan = _plan([_selection("PPO", "best", PPO_BEST, {"Hopper/mj2pb": -1.0})], seeds=2, random_configs=3)
    frame = validation_frame(plan, lambda cid, arm: -20.0 if arm["arm"] == "selected" else 10.0, noise=0.01)
    write_validation(validation_report(frame, plan, "gap"), tmp_path)  # the folder holds nothing else
    page = write_markdown(tmp_path)
    assert page == tmp_path / "validation.md"
    text = page.read_text()
    assert text.startswith("# Closed-loop validation (gap, lower is better)")
    assert "Holm-adjusted across the 2 verdicts at 0.05." in text
    assert "| PPO | best | random | 1 | 1.000 | " in text  # beats all 3 controls, but 3 cannot show it:
    assert "| exact | 0.25 | 0.5 | not shown: the selection is better than random ones |" in text
    # What the page says comes from the file: an edited file gives an edited page.
    data = json.loads((tmp_path / "validation.json").read_text())
    data["verdicts"][0]["as_predicted"] = None
    (tmp_path / "validation.json").write_text(json.dumps(data))
    assert "| not testable |" in write_markdown(tmp_path).read_text()
    incomplete = validation_report(frame.iloc[1:], plan, "gap")
    write_validation(incomplete, tmp_path)
    assert "**Incomplete**: 1 planned trial(s) have no row; no verdict." in write_markdown(tmp_path).read_text()


def test_validate_warns_before_training_the_selections_of_an_untrusted_surrogate(tmp_path: Path) -> None:
    sels = [_selection("PPO", "best", PPO_BEST, {"Hopper/mj2pb": -1.0}), _selection("SAC", "best", PPO_BEST, {})]
    common: dict[str, Any] = {"scope_type": "algorithm", "target": "gap", "n_rows": 60, "n_configs": 20}
    common |= {"folds": 5, "cv_mae": 1.0}
    common |= {"constant_cv_r2": 0.0, "seed_variance_fraction": 0.5, "r2_ceiling": 0.5, "seeds_per_config": 3.0}
    common |= {"features": ["learning_rate"], "expected_value": 0.0, "permutations": 19, "cv_r2": 0.3}
    scores = [
        SurrogateScore(
            scope="PPO", informative=False, p_permutation=0.35, permutation_exceed=6, cv_r2_low=-0.1, **common
        ),
        SurrogateScore(scope="SAC", informative=True, p_permutation=0.05, cv_r2_low=0.1, **common),
    ]
    summary = summary_of(sels, tmp_path, 256, 2).model_copy(update={"surrogates": scores})
    (line,) = trust_warnings(summary, [s.model_dump() for s in summary.selections])
    assert line.startswith("the PPO surrogate is not trusted") and "permutation p 0.35 from 19" in line


def test_validate_refuses_in_one_line_what_it_cannot_train(tmp_path: Path) -> None:

    sels = [_selection("PPO", "best", PPO_BEST, {"Hopper/mj2pb": -1.0})]
    summary = summary_of(sels, tmp_path, 256, 2)
    refuse_declared(summary, [s.model_dump() for s in summary.selections])  # the twin's PPO: it trains
    declared = summary.model_copy(
        update={"study": summary.study.model_copy(update={"versions": {"testbed": ["hopper-friction-mass"]}})}
    )
    with pytest.raises(ShaprlError, match="declared testbed hopper-friction-mass: validate trains in the built-in"):
        refuse_declared(declared, [s.model_dump() for s in summary.selections])
    td3 = [_selection("TD3", "best", {"learning_rate": 1e-3, "tau": 0.01}, {"Hopper/mj2pb": -1.0}, "TD3")]
    with pytest.raises(ShaprlError, match=r"TD3 is an algorithm beyond Table 1.*--scopes") as caught:
        refuse_declared(summary, td3)
    assert "\n" not in str(caught.value)


# --- one tiny real run --------------------------------------------------------------------------


@pytest.mark.slow
def test_validate_trains_every_arm_with_common_seeds_as_validation_rows(ray_local, tmp_path: Path, capsys) -> None:
    context = "InvertedPendulum/mj2pb"
    data = tmp_path / "data"
    measured = [dict(PPO_BEST, learning_rate=lr) for lr in (1e-4, 1e-3)]
    ResultStore(data).write_rows(dataset_rows(context, measured, [[5.0, 7.0], [1.0, 2.0]]), name="all")
    analysis = tmp_path / "analysis"
    analysis.mkdir()
    sels = [_selection("PPO", "best", PPO_BEST, {context: -1.0}), _selection("PPO", "worst", PPO_WORST, {context: 5.0})]
    write_summary(summary_of(sels, data, train_steps=256, eval_episodes=2), analysis)
    out = tmp_path / "validation"
    report = run_validation(analysis, out, seeds=2, random_configs=2, progress="off")
    frame = read_results(out)
    # 2 selections + SB3's default + the incumbent + 2 random controls, 2 seeds each
    assert len(frame) == 6 * 2 and set(frame["row_kind"]) == {"validation"}
    assert (frame["status"] == "ok").all(), frame["error"].tolist()
    assert frame.groupby("config_id")["seed"].apply(frozenset).nunique() == 1  # the same seeds everywhere
    incumbent = frame[frame["config_id"].str.contains("incumbent")]
    assert set(incumbent["learning_rate"]) == {1e-3}  # the measured configuration with the lowest gap
    assert set(frame.loc[frame["config_id"].str.endswith("default"), "n_steps"]) == {2048}
    assert report.complete and report.warnings == []
    assert {(v.goal, v.comparison) for v in report.verdicts} == {
        ("best", "random"),
        ("best", "default"),
        ("best", "incumbent"),
        ("worst", "random"),
    }
    assert read_validation(out) == report
    assert json.loads((out / "validation.json").read_text())["schema_version"] == 1
    assert write_markdown(out).read_text().startswith("# Closed-loop validation")
    # The command resumes (nothing new to train) and prints the page it renders from validation.json.
    (out / "validation.md").unlink()
    argv = ["validate", str(analysis), "--out", str(out), "--seeds", "2", "--random", "2", "--progress", "off"]
    assert cli.main(argv) == 0
    assert len(read_results(out)) == 12
    assert (out / "validation.md").read_text() in capsys.readouterr().out


def test_conformal_coverage_is_checked_on_the_freshly_trained_selections() -> None:
    sels = [
        _selection("PPO", "best", PPO_BEST, dict.fromkeys(CONTEXTS, -1.0)),
        _selection("PPO", "worst", PPO_WORST, dict.fromkeys(CONTEXTS, 9.0)),
    ]
    plan = _plan(sels, seeds=3, random_configs=3)

    def measured(cid: str, arm: dict) -> float:  # best: 19 below its prediction; worst: 1 above
        return {"best": -20.0, "worst": 10.0}.get(arm.get("goal", ""), 0.0) if arm["arm"] == "selected" else 5.0

    frame = validation_frame(plan, measured, noise=0.01)
    widths = {("PPO", c): 5.0 for c in CONTEXTS}  # covers the worst's miss of 1, not the best's of 19
    report = validation_report(frame, plan, "gap", conformal=widths, conformal_level=0.9)
    inside = {(e.goal, e.context): e.within_conformal for e in report.selections}
    assert inside == {**{("best", c): False for c in CONTEXTS}, **{("worst", c): True for c in CONTEXTS}}
    assert report.conformal_coverage == pytest.approx(0.5) and report.conformal_n == 2 * len(CONTEXTS)
    assert report.conformal_level == 0.9 and all(e.conformal_half_width == 5.0 for e in report.selections)
    # Without the analysis's intervals nothing is claimed.
    bare = validation_report(frame, plan, "gap")
    assert bare.conformal_coverage is None and all(e.within_conformal is None for e in bare.selections)


def test_conformal_coverage_is_measured_on_the_random_controls_failures_scored() -> None:
    sels = [_selection("PPO", "best", PPO_BEST, dict.fromkeys(CONTEXTS, -1.0))]
    plan = _plan(sels, seeds=3, random_configs=4)
    controls = sorted(c for c, arm in plan["arms"].items() if arm["arm"] == "random")
    # controls measure 5; the selection 40, the worst of its context, which a failed seed scores as
    frame = validation_frame(
        plan, lambda cid, arm: 40.0 if arm["arm"] == "selected" else 5.0, noise=0.01, failed={f"{controls[0]}-s0"}
    )
    # the intervals 5 +- 3 hold every control but one predicted 50, and the one whose failed seed
    # scores (5 + 5 + 40) / 3 (its surviving seeds alone would have been inside)
    predictions = {c: 50.0 if c == controls[1] else 5.0 for c in controls}
    widths = {("PPO", c): 3.0 for c in CONTEXTS}
    report = validation_report(frame, plan, "gap", conformal=widths, conformal_level=0.9, predictions=predictions)
    assert report.control_n == len(controls)
    assert report.control_coverage == pytest.approx((len(controls) - 2) / len(controls))
    assert validation_report(frame, plan, "gap", conformal=widths, conformal_level=0.9).control_coverage is None


def test_the_controls_are_predicted_by_the_analysis_surrogate_refitted(tmp_path: Path) -> None:
    from shaprl_ray.validation.run import control_predictions

    # the gap is 1,000 x learning rate in Hopper/mj2pb: the refit predicts each control near it
    rng = np.random.default_rng(0)
    lrs = rng.uniform(1e-4, 1e-2, 40)
    configs = [dict(PPO_BEST, learning_rate=float(lr)) for lr in lrs]
    ResultStore(tmp_path).write_rows(dataset_rows("Hopper/mj2pb", configs, [[1e3 * lr] * 2 for lr in lrs]), name="all")
    plan = _plan([_selection("PPO", "best", PPO_BEST, {"Hopper/mj2pb": -1.0})], seeds=2, random_configs=5)
    summary = summary_of([], tmp_path, 256, 2)
    predicted = control_predictions(tmp_path, summary, plan["arms"], "gap")
    controls = {c: a for c, a in plan["arms"].items() if a["arm"] == "random"}
    assert set(predicted) == set(controls)
    for cid, arm in controls.items():
        assert predicted[cid] == pytest.approx(1e3 * arm["config"]["learning_rate"], abs=1.5)
