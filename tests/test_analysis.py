"""The whole analysis on small synthetic datasets: artefacts, determinism, selections, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from synthetic_results import synthetic_rows, write_synthetic

from shaprl_ray.analysis.options import fast
from shaprl_ray.analysis.pipeline import run_analysis
from shaprl_ray.analysis.summary import read_summary
from shaprl_ray.cli import main
from shaprl_ray.errors import DatasetError
from shaprl_ray.report.findings import findings
from shaprl_ray.report.page import render_report
from shaprl_ray.store.results import STUDY_FILE, ResultStore
from shaprl_ray.store.schema import failed_row
from shaprl_ray.validation.plan import load_selections

ROOT = Path(__file__).resolve().parents[1]
FAST = fast()


def _numbers(out: Path) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    for key in ("timing", "dataset", "provenance"):  # wall times, paths and dates differ between runs
        summary.pop(key)
    return summary


@pytest.fixture(scope="module")
def analysed(tmp_path_factory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("analysis")
    data = write_synthetic(tmp / "data", configs=10)
    render_report(run_analysis(data, tmp / "a", FAST), tmp / "a")
    return data, tmp / "a"


def test_artefacts_and_summary(analysed) -> None:
    _data, out = analysed
    s = json.loads((out / "summary.json").read_text())
    scopes = [x["scope"] for x in s["surrogates"]]
    assert scopes == ["pooled", "PPO", "A2C", "DDPG", "SAC", "Hopper/mj2pb", "Hopper/pb2mj"]
    for x in s["surrogates"]:
        assert {
            "scope",
            "target",
            "n_rows",
            "cv_r2",
            "cv_r2_sd",
            "cv_r2_low",
            "cv_mae",
            "rf_same_cv_r2",
            "paper_rf_cv_r2",
            "context_cv_r2",
            "hp_gain_r2",
            "constant_cv_r2",
            "r2_ceiling",
            "ceiling_share",
            "p_permutation",
        } <= set(x)
        assert x["target"] == "gap" and x["repeats"] == FAST.repeats
        assert set(x["comparisons"]) == {"context", "rf_same", "paper_rf"}
        assert x["hp_gain_r2"] == pytest.approx(x["cv_r2"] - x["context_cv_r2"])
        # the hyperparameters' own share of the ceiling: no credit for the context means
        own = (x["cv_r2"] - x["context_cv_r2"]) / (x["r2_ceiling"] - x["context_cv_r2"])
        assert x["hp_ceiling_share"] == pytest.approx(own)
    pooled = s["surrogates"][0]
    assert pooled["n_rows"] == 4 * 2 * 10 * 2 and pooled["informative"] and pooled["cv_r2"] > pooled["context_cv_r2"]
    assert pooled["shap_method"] == "interventional_by_algorithm"
    assert s["surrogates"][1]["shap_method"] == "path_dependent"
    top = s["rankings"]["pooled"][0]
    assert top["feature"] == "learning_rate" and top["ci_low"] <= top["mean_abs_shap"] <= top["ci_high"]
    assert {"rank_ci_low", "rank_ci_high", "null_mean_abs_shap", "p_null", "significant"} <= set(top)
    assert top["mean_abs_shap"] > 3 * top["null_mean_abs_shap"]
    # 20 configurations per cell in 6 fold models: the held-out test ranks it first (p < 0.05), though
    # Holm's first threshold (0.05 / 13) needs more configurations or folds
    assert top["p_heldout"] < 0.05 and top["p_heldout"] == min(r["p_heldout"] for r in s["rankings"]["pooled"])
    assert set(s["interactions"]) == {"PPO", "A2C", "DDPG", "SAC"}
    assert set(s["methods"]) >= {"cv", "ceiling", "permutation", "intervals", "null", "selection"}
    for f in [
        "shap/pooled.parquet",
        "shap/Hopper-mj2pb.parquet",
        "shap/interactions_DDPG.parquet",
        "figures/beeswarm_SAC.png",
        "figures/beeswarm_SAC.svg",
        "figures/grid_DDPG.svg",
        "figures/dependence.png",
    ]:
        assert (out / f).is_file(), f
    shap = pd.read_parquet(out / "shap/pooled.parquet")
    rebuilt = shap["expected_value"] + shap.filter(like="shap:").sum(axis=1)
    assert (rebuilt - shap["prediction"]).abs().max() < 1e-6


def test_the_stored_out_of_fold_errors_rescore_what_the_hyperparameters_add(analysed) -> None:
    # the claims' bootstrap reweights these per-row errors: unweighted, they give the summary's numbers
    _, out = analysed
    summary = json.loads((out / "summary.json").read_text())
    for score in summary["surrogates"]:
        rows = pd.read_parquet(out / "shap" / f"{score['scope'].replace('/', '-')}.parquet")
        total = float(((rows["target"] - rows["target"].mean()) ** 2).sum())
        assert 1 - rows["cv_sq_error"].sum() / total == pytest.approx(score["cv_r2"], abs=1e-9)
        gain = (rows["context_sq_error"].sum() - rows["cv_sq_error"].sum()) / total
        assert gain == pytest.approx(score["hp_gain_r2"], abs=1e-9)


def test_the_grid_is_log_spaced_and_counts_its_rows(analysed) -> None:
    _, out = analysed
    grid = json.loads((out / "summary.json").read_text())["lr_gamma_grid"]["DDPG"]
    edges = grid["learning_rate_edges"]
    assert edges[0] == pytest.approx(1e-4) and edges[-1] == pytest.approx(1e-2)
    assert edges[1] / edges[0] == pytest.approx(edges[-1] / edges[-2])  # geometric, as Table 1 samples
    assert sum(map(sum, grid["count"])) == 2 * 10 * 2


def test_noise_is_not_informative_and_its_importances_are_not_significant(tmp_path: Path) -> None:
    data = write_synthetic(tmp_path / "d", algorithms=("PPO", "SAC"), configs=12, pure_noise=True)
    s = run_analysis(data, tmp_path / "a", replace(FAST, scopes=("pooled", "algorithm")))
    for score in s.surrogates:
        assert not score.informative and (score.p_permutation or 0) > 0.05, score.scope
    # Holm holds each scope's family-wise error at alpha, so one of the three scopes may call a noise
    # feature significant by chance; a broken test (importances against nothing, or no correction)
    # would call several in every scope.
    flagged = {scope: [r.feature for r in ranking if r.significant] for scope, ranking in s.rankings.items()}
    assert sum(map(len, flagged.values())) <= 1, flagged
    assert all((r.p_heldout or 0) > 0.001 for ranking in s.rankings.values() for r in ranking), flagged
    for score in s.surrogates:  # 19 permutations resolve p = 0.05 and no less
        assert score.p_permutation == pytest.approx((1 + score.permutation_exceed) / 20), score.scope


def test_the_null_tells_a_real_hyperparameter_from_a_noise_one(tmp_path: Path) -> None:
    # Known answer: A2C's gap depends on learning_rate and gamma, not on gae_lambda or vf_coef.
    data = write_synthetic(tmp_path / "d", algorithms=("A2C",), configs=40, noise=10.0)
    options = replace(FAST, scopes=("algorithm",), folds=5, repeats=2, null_permutations=10)
    s = run_analysis(data, tmp_path / "a", options)
    ranking = {r.feature: r for r in s.rankings["A2C"]}
    assert ranking["learning_rate"].significant and not ranking["gae_lambda"].significant
    assert not ranking["vf_coef"].significant
    # gamma's smaller effect reaches p < 0.05, not Holm's first thresholds, with 10 fold models: the
    # corrected test spends power for its calibration (benchmarks/bench_calibration.py)
    assert (ranking["gamma"].p_heldout or 1) < 0.05
    # The held-out test is analytic (a corrected t-test over the fold models), so its p can be small;
    # ten refits resolve a permutation p of 1/11 and no less, and it is reported as that, with its count.
    assert (ranking["learning_rate"].p_heldout or 1) < 0.01 and (ranking["vf_coef"].p_heldout or 0) > 0.05
    lr = ranking["learning_rate"]
    assert (lr.null_exceed, lr.null_draws, lr.p_null) == (0, 10, pytest.approx(1 / 11)), lr
    assert lr.heldout_folds == 5 * 2 and (lr.heldout_increase or 0) > 2 * (lr.heldout_se or 1)
    assert all(r.p_null is not None and r.p_null >= 1 / 11 for r in ranking.values())


def test_failures_and_validation_rows_are_counted_not_dropped_silently(tmp_path: Path) -> None:
    rows = synthetic_rows(configs=6, algorithms=("PPO", "SAC"))
    failed = [failed_row(r, "diverged") for r in rows if r["algorithm"] == "SAC" and r["learning_rate"] > 3e-3]
    ok = [r for r in rows if not (r["algorithm"] == "SAC" and r["learning_rate"] > 3e-3)]
    validation = [{**r, "trial_id": r["trial_id"] + "-v", "row_kind": "validation"} for r in ok[:8]]
    ResultStore(tmp_path / "d").write_rows(ok + failed + validation, name="all")
    options = replace(FAST, scopes=("pooled",))
    s = run_analysis(tmp_path / "d", tmp_path / "a", options)
    assert s.study.n_rows == len(ok)
    assert any("validation" in x.what and "--include-validation" in x.why for x in s.skipped)
    by_bin = {(f.algorithm, f.learning_rate_low): f for f in s.failures}
    assert sum(f.failed for f in s.failures) == len(failed) > 0
    assert all(f.failed == 0 for f in s.failures if f.algorithm == "PPO" or f.learning_rate_high <= 3e-3)
    assert sum(f.trials for f in s.failures) == len(ok) + len(failed) and by_bin
    with_validation = run_analysis(tmp_path / "d", tmp_path / "b", replace(options, include_validation=True))
    assert with_validation.study.n_rows == len(ok) + len(validation)


def test_selection_comes_from_the_studys_effective_space(tmp_path: Path) -> None:
    data = write_synthetic(tmp_path / "d", algorithms=("PPO",), configs=12)
    store = ResultStore(data)
    store.put(store.path(STUDY_FILE), b"[space.PPO]\nlearning_rate = [0.001, 0.01]\nn_steps = [512, 1024]\n")
    s = run_analysis(data, tmp_path / "a", replace(FAST, scopes=("algorithm",)))
    assert s.space_source == "study.toml"
    assert s.spaces["PPO"]["learning_rate"].low == 0.001 and s.spaces["PPO"]["n_steps"].values == [512, 1024]
    for sel in s.selections:
        assert 0.001 <= sel.config["learning_rate"] <= 0.01 and sel.config["n_steps"] in (512, 1024)
        assert len(sel.fold_predictions) == FAST.repeats * FAST.folds
        assert sel.predicted == pytest.approx(np.mean([p for p in sel.fold_predictions if p is not None]))
        assert sel.candidates > 0 and sel.trust_radius is not None
        assert {r.hyperparameter for r in sel.region} == {"learning_rate", "gamma", "clip_range", "n_steps"}
        assert sel.j_source is not None and 0 <= (sel.j_source_percentile or -1) <= 1


def test_selection_finds_the_known_optimum(analysed) -> None:
    _, out = analysed
    sels = {(x["scope"], x["goal"]): x for x in json.loads((out / "summary.json").read_text())["selections"]}
    best, worst = sels[("pooled", "best")], sels[("pooled", "worst")]
    # The known gap falls with lower learning_rate and higher gamma; PPO has the smallest offset.
    assert best["algorithm"] == "PPO" and best["config"]["learning_rate"] < 5e-4
    assert worst["config"]["learning_rate"] > 3e-3
    assert best["predicted"] < worst["predicted"]
    assert len(best["closest"]) == 2 and {c["direction"] for c in best["closest"]} == {"mj2pb", "pb2mj"}
    assert isinstance(sels[("PPO", "best")]["config"]["n_steps"], int)  # trainable as it stands
    for a in ("PPO", "A2C", "DDPG", "SAC"):
        assert sels[(a, "best")]["algorithm"] == a and sels[(a, "best")]["predicted"] < sels[(a, "worst")]["predicted"]


def test_the_first_screen_recommends_a_configuration_that_learns(analysed) -> None:
    # J_source = J_target + gap here, so the lowest gap is also the lowest source return: the
    # gap-best learns least. The robust pick is the best gap among candidates predicted to learn at
    # least as well as the median measured configuration.
    _, out = analysed
    summary = read_summary(out)
    sels = {(x.scope, x.goal): x for x in summary.selections}
    for a in ("PPO", "A2C", "DDPG", "SAC"):
        best, robust = sels[(a, "best")], sels[(a, "robust")]
        assert (best.j_source_percentile or 0) < 0.5 <= (robust.j_source_percentile or 0), a
        assert robust.source_floor == 0.5 and 0 < robust.candidates < best.candidates
        assert (robust.predicted or 0) > (best.predicted or 0)  # the gap it costs, shown beside
    said = [f.text for f in findings(summary) if f.question == "recommend"]
    assert len(said) == 4 and all("source-return percentile 0.50" in t for t in said), said
    assert all("beats" in t and "of the measured configurations" in t for t in said)
    plan_selections, _ = load_selections(out)  # validate trains the best and the worst, as before
    assert {s["goal"] for s in plan_selections} == {"best", "worst"}


def test_report_is_self_contained_and_readable(analysed) -> None:
    _, out = analysed
    page = (out / "report.html").read_text()
    for needle in ('id="surrogate-scores"', 'id="selections"', "data:image/png;base64,", "Pattern 1", "Pattern 4"):
        assert needle in page
    assert '<img src="http' not in page and 'alt=""' not in page
    assert page.count("<img") == len(list((out / "figures").glob("*.png"))) > 5


def test_same_data_and_seed_give_the_same_numbers(analysed, tmp_path: Path) -> None:
    data, first = analysed
    render_report(run_analysis(data, tmp_path / "b", FAST), tmp_path / "b")
    assert _numbers(first) == _numbers(tmp_path / "b")
    # Two worker processes instead of none: the same numbers (every task seeds itself).
    workers = replace(FAST, surrogate=replace(FAST.surrogate, threads=2))
    run_analysis(data, tmp_path / "c", workers)
    inline = {**_numbers(first), "options": _numbers(tmp_path / "c")["options"]}
    assert _numbers(tmp_path / "c") == inline
    for f in ("pooled.parquet", "interactions_SAC.parquet"):
        pd.testing.assert_frame_equal(pd.read_parquet(first / "shap" / f), pd.read_parquet(tmp_path / "b" / "shap" / f))
    for f in ("beeswarm_PPO.png", "interactions.png", "waterfall_pooled_best.png"):
        assert (first / "figures" / f).read_bytes() == (tmp_path / "b" / "figures" / f).read_bytes(), f


def test_report_command_re_renders(analysed, tmp_path: Path) -> None:
    import shutil

    _, out = analysed
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    (copy / "report.html").unlink()
    assert main(["report", str(copy)]) == 0
    assert 'id="selections"' in (copy / "report.html").read_text()


def test_one_algorithm_one_context_leaves_out_what_cannot_be_computed(tmp_path: Path) -> None:
    data = write_synthetic(tmp_path / "d", algorithms=("SAC",), contexts=(("Hopper", "mj2pb"),), configs=12)
    s = run_analysis(data, tmp_path / "a", FAST)
    assert [x.scope for x in s.surrogates] == ["SAC"]
    skipped = " ".join(x.what for x in s.skipped)
    assert "pooled" in skipped and "task x direction" in skipped


def test_bad_input_is_a_one_line_error(tmp_path: Path, capsys) -> None:
    with pytest.raises(DatasetError, match="no dataset"):
        run_analysis(tmp_path / "nothing", tmp_path / "a", FAST)
    rows = synthetic_rows(configs=3)
    ResultStore(tmp_path / "failed").write_rows([{**r, "status": "failed"} for r in rows], name="x")
    with pytest.raises(DatasetError, match="no usable rows"):
        run_analysis(tmp_path / "failed", tmp_path / "a", FAST)
    pd.DataFrame(rows).drop(columns=["config_id"]).to_parquet(tmp_path / "nocfg.parquet")
    with pytest.raises(DatasetError, match="config_id"):
        run_analysis(tmp_path / "nocfg.parquet", tmp_path / "a", FAST)
    write_synthetic(tmp_path / "tiny", configs=2, algorithms=("PPO",), contexts=(("Hopper", "mj2pb"),))
    with pytest.raises(DatasetError, match=r"no scope can be fitted.*fewer than the"):
        run_analysis(tmp_path / "tiny", tmp_path / "a", FAST)
    assert main(["analyze", str(tmp_path / "failed"), "--out", str(tmp_path / "a")]) == 2
    assert "no usable rows" in capsys.readouterr().err


def test_sensitivity_is_related_to_the_gap_and_explained(tmp_path: Path) -> None:
    data = write_synthetic(tmp_path / "d", algorithms=("PPO", "SAC"), configs=8, sensitivity=True)
    summary = run_analysis(data, tmp_path / "a", FAST)
    sens = summary.sensitivity
    assert sens is not None and sens.settings is not None
    assert (sens.settings.delta, sens.settings.episodes) == (0.05, 5)
    assert sens.pooled.n == 2 * 2 * 8 * 2 and (sens.pooled.spearman_abs_gap or 0) > 0.8
    assert {(c.task, c.direction) for c in sens.by_context} == {("Hopper", "mj2pb"), ("Hopper", "pb2mj")}
    # S(theta) here follows |gap|, which follows the learning rate: its own surrogate must say so.
    assert sens.rankings["pooled"][0].feature == "learning_rate"
    sub = json.loads((tmp_path / "a" / "sensitivity" / "summary.json").read_text())
    assert sub["target"]["name"] == "sensitivity" and sub["sensitivity"] is None
    assert not list((tmp_path / "a").rglob("*.html")), "the analysis renders nothing"
    render_report(summary, tmp_path / "a")
    assert "Pattern 1" in (tmp_path / "a" / "sensitivity" / "report.html").read_text()
    page = (tmp_path / "a" / "report.html").read_text()
    assert 'id="sensitivity-gap"' in page and "sensitivity/report.html" in page
    assert (tmp_path / "a" / "figures" / "sensitivity_gap.png").is_file()


def test_without_sensitivity_there_is_no_such_section_or_target(analysed, tmp_path: Path) -> None:
    data, out = analysed
    assert json.loads((out / "summary.json").read_text())["sensitivity"] is None
    assert 'id="sensitivity-gap"' not in (out / "report.html").read_text()
    with pytest.raises(DatasetError, match="sensitivity"):
        run_analysis(data, tmp_path / "a", replace(FAST, target="sensitivity"))


@pytest.mark.slow
def test_ray_job_script(tmp_path: Path) -> None:
    data = write_synthetic(tmp_path / "d", algorithms=("PPO", "SAC"), configs=6)
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "jobs" / "analyze.py"),
            str(data),
            "--out",
            str(tmp_path / "a"),
            "--folds",
            "3",
            "--bootstrap",
            "20",
            "--scopes",
            "pooled,algorithm",
            "--no-report",
        ],
        capture_output=True,
        text=True,
        timeout=600,  # a hang guard, not a timing: a loaded CI machine took 150 s
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert [x["scope"] for x in s["surrogates"]] == ["pooled", "PPO", "SAC"]


def test_a_saturated_task_is_predicted_as_a_constant_and_the_analysis_carries_on(tmp_path: Path) -> None:
    # InvertedPendulum saturates: 1,000 in both engines, so its J_source and its gap are constants
    # (and over 100 rows, CatBoost's gradient sampling has nothing to sample).
    rows = synthetic_rows(
        configs=13, algorithms=("PPO", "SAC"), contexts=(("Hopper", "mj2pb"), ("InvertedPendulum", "mj2pb"))
    )
    for r in rows:
        r["j_source"], r["gap"] = 1000.0, 1000.0 - r["j_target"]
        if r["task"] == "InvertedPendulum":
            r["j_target"], r["gap"] = 1000.0, 0.0
    ResultStore(tmp_path / "d").write_rows(rows, name="all")
    summary = run_analysis(tmp_path / "d", tmp_path / "a", FAST)
    render_report(summary, tmp_path / "a")
    skipped = {s.what: s.why for s in summary.skipped}
    assert (
        "a constant" in skipped["scope InvertedPendulum/mj2pb"]
        and "0 on every row" in skipped["scope InvertedPendulum/mj2pb"]
    )
    assert {s.scope for s in summary.surrogates} == {"pooled", "PPO", "SAC", "Hopper/mj2pb"}
    assert summary.selections and all(s.predicted is not None and np.isfinite(s.predicted) for s in summary.selections)
    assert all(s.j_source == pytest.approx(1000.0) for s in summary.selections)  # predicted, not fitted
    assert "InvertedPendulum/mj2pb" in (tmp_path / "a" / "report.html").read_text()
    for r in rows:
        r["gap"], r["j_target"] = 0.0, 1000.0
    ResultStore(tmp_path / "flat").write_rows(rows, name="all")
    with pytest.raises(DatasetError, match="gap is 0 on every row"):
        run_analysis(tmp_path / "flat", tmp_path / "b", FAST)
