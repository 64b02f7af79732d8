"""The practitioner's stage end to end: real CatBoost surrogates of a dataset with a known answer,
on their own and inside ``run_analysis`` (fast options)."""

from __future__ import annotations

import argparse
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from synthetic_results import GAP_LR, synthetic_rows, synthetic_validation, write_synthetic

from shaprl_ray.analysis.explanation import shap_values
from shaprl_ray.analysis.options import (
    PracticeOptions,
    SurrogateParams,
    add_arguments,
    fast,
    fast_practice,
    from_args,
)
from shaprl_ray.analysis.pipeline import run_analysis
from shaprl_ray.analysis.practice import FittedScope, assemble, practice_stage
from shaprl_ray.analysis.summary import (
    PracticeSection,
    Summary,
    ValidationArm,
    ValidationReport,
    read_summary,
)
from shaprl_ray.analysis.surrogate import FeatureSet, design_matrix, feature_set, fit_catboost, repeated_folds
from shaprl_ray.errors import ShaprlError
from shaprl_ray.report.findings import g
from shaprl_ray.report.markdown import PRACTICE_MARKDOWN, readme_tables, worth_tuning
from shaprl_ray.report.page import render_practice, render_section
from shaprl_ray.vocab import HYPERPARAMETERS, TABLE1

PARAMS = SurrogateParams(iterations=60)
CONTEXTS = tuple((t, d) for t in ("Hopper", "Walker2d") for d in ("mj2pb", "pb2mj"))


def _fit(without: str):
    def fit(rows: pd.DataFrame, y: np.ndarray):
        found = feature_set(rows)
        features = FeatureSet(tuple(c for c in found.categorical if c != without), found.numeric)
        model = fit_catboost(design_matrix(rows, features), y, features, PARAMS)
        return lambda frame: np.asarray(model.predict(design_matrix(frame, features)))

    return fit


def _n(value: float | None) -> float:
    """A number the schema allows to be null, which here must have been measured."""
    assert value is not None
    return value


def _predictor(model, features: FeatureSet):
    return lambda frame: np.asarray(model.predict(design_matrix(frame, features)))


def _spread(point: float, replicates) -> tuple[float, float]:
    """An interval that is easy to check: the fold models' range, widened to hold the point."""
    return min(point, *replicates), max(point, *replicates)


@pytest.fixture(scope="module")
def section() -> PracticeSection:
    frame = pd.DataFrame(synthetic_rows(configs=24, seeds=2, algorithms=("A2C",), contexts=CONTEXTS))
    rows = frame.reindex(columns=list(dict.fromkeys([*frame.columns, *HYPERPARAMETERS])))
    y = rows["gap"].to_numpy(dtype=float)
    features = feature_set(rows)
    X = design_matrix(rows, features)
    oof = np.empty_like(y)
    folds = []
    for train, test in repeated_folds(rows["config_id"].to_numpy(), 3, 1, 0)[0]:
        fold = fit_catboost(X.iloc[train], y[train], features, PARAMS)
        folds.append((_predictor(fold, features), test))
        oof[test] = folds[-1][0](rows.iloc[test])
    model = fit_catboost(X, y, features, PARAMS)
    j_target = fit_catboost(X, rows["j_target"].to_numpy(dtype=float), features, PARAMS)
    fitted = FittedScope(
        algorithm="A2C",
        rows=rows,
        y=y,
        predict=_predictor(model, features),
        folds=folds,
        oof=oof,
        refit=_fit,
        mean_abs_shap=dict(zip(features.names, np.abs(shap_values(model, X, features).values).mean(0), strict=True)),
        others={"j_target": _predictor(j_target, features)},
    )
    result = practice_stage(fitted, TABLE1["A2C"], "gap", {"gap": True, "j_target": False}, _spread, fast_practice())
    return assemble({"A2C": result}, fast_practice())


def test_the_section_survives_summary_json(section: PracticeSection) -> None:
    again = PracticeSection.model_validate_json(section.model_dump_json())
    assert again == section
    assert {d.hyperparameter: d.treatment for d in section.defaults["A2C"]}["gae_lambda"] == "nearest"


def test_learning_rate_is_worth_tuning_and_its_gain_is_the_known_one(section: PracticeSection) -> None:
    """The gap rises 300 per decade of learning rate: from SB3's 7e-4 down to Table 1's 1e-4 that is
    300 log10(7) = 254; gamma moves it by 4.5 at most, the other two not at all."""
    every = next(t for t in section.tunability if t.context == "all")
    assert [t.context for t in section.tunability] == [*(f"{t}/{d}" for t, d in CONTEXTS), "all"]
    lr = every.single["learning_rate"]
    assert _n(lr.value) == pytest.approx(GAP_LR * np.log10(7), rel=0.25)
    assert _n(lr.low) <= _n(lr.value) <= _n(lr.high)
    assert max(every.single, key=lambda h: _n(every.single[h].value)) == "learning_rate"
    assert _n(every.single["vf_coef"].value) < 0.2 * _n(lr.value)
    assert sum(_n(e.value) for e in every.shapley.values()) == pytest.approx(every.gain.value)
    assert every.incumbent["learning_rate"] < 2e-4
    ablation = next(a for a in section.ablation if a.context == "all")
    assert ablation.path[0].hyperparameter == "learning_rate"
    assert max(ablation.local_importance, key=lambda h: _n(ablation.local_importance[h])) == "learning_rate"


def test_importances_agree_and_the_effect_holds_across_tasks(section: PracticeSection) -> None:
    [importance] = section.importance
    assert importance.agree_on_top and importance.top["fanova_total"] == "learning_rate"
    assert [x.held_out for x in section.loto] == ["task=Hopper"] * 2 + ["task=Walker2d"] * 2
    assert min(_n(x.spearman) for x in section.loto) > 0.6
    assert min(_n(x.spearman) for x in section.lodo) > 0.6
    [cross] = section.cross_context
    assert _n(cross.mean_spearman) > 0.6 and _n(cross.p) < 0.05
    [w] = section.concordance
    assert w.what == "importance" and w.items == 4 and len(w.raters) == 4


def test_conformal_widths_and_the_target_comparison_are_recorded(section: PracticeSection) -> None:
    assert [c.unit for c in section.conformal] == ["config", "row"]
    for c in section.conformal:
        assert set(c.half_width) == {f"{t}/{d}" for t, d in CONTEXTS}
        assert all(_n(w) > 0 for w in c.half_width.values())
    [targets] = section.targets
    assert targets.targets == ["gap", "j_target"]
    # J_target of the synthetic rows is noise: its best configuration stands anywhere under the gap.
    best_gap = next(b for b in targets.best if b.target == "gap")
    assert best_gap.percentile["gap"] == 1.0 and best_gap.config["learning_rate"] < 2e-4


def test_readme_tables_name_what_is_worth_tuning(section: PracticeSection) -> None:
    text = "\n".join(readme_tables(section, "gap"))
    assert "| A2C |" in text and "learning_rate" in text
    assert "nearest point of Table 1: 0.99" in text
    assert "Kendall's W" in text and "held-out coverage" not in text
    # Scores re-split from the calibration cannot fail a coverage check: the one measured is validate's.
    assert "coverage is measured by `shaprl validate` on its random-control arms" in text


def _validation(arms: list[ValidationArm], control_coverage: float | None = None) -> ValidationReport:
    """``shaprl validate``'s report with these arms (no selections or verdicts: the practice tables read arms)."""
    return synthetic_validation(
        space_source="Table 1",
        arms=arms,
        conformal_level=0.9 if control_coverage is not None else None,
        control_coverage=control_coverage,
        control_n=40 if control_coverage is not None else 0,
    )


def test_the_coverage_shown_is_validates_on_its_random_controls(section: PracticeSection) -> None:
    text = "\n".join(readme_tables(section, "gap", _validation([], control_coverage=0.875)))
    assert "88% of 40" in text and "random-control arms" in text
    html = render_section(section, "gap", include_plotly=False, validation=_validation([], control_coverage=0.875))
    assert "88% of 40" in html and "held-out coverage" not in html
    assert "random-control arms" in render_section(section, "gap", include_plotly=False)


def test_at_defaults_shows_validates_trained_default_arm_beside_the_prediction(section: PracticeSection) -> None:
    """A2C's gae_lambda default 1.0 lies outside Table 1: the surrogate predicts at its nearest point,
    validate trains SB3's own; the table shows the measured one beside the prediction, labelled."""
    arm = ValidationArm(
        config_id="val-Hopper-mj2pb-A2C-default",
        arm="default",
        label="SB3 default (outside Table 1)",
        algorithm="A2C",
        context="Hopper/mj2pb",
        config={"learning_rate": 7e-4, "gamma": 0.99, "gae_lambda": 1.0, "vf_coef": 0.5},
        n_planned=3,
        n_ok=2,
        n_failed=1,
        mean=100.0,
        ci95=(90.0, 110.0),
        scored_mean=123.0,
    )
    there = next(t for t in section.tunability if (t.algorithm, t.context) == ("A2C", "Hopper/mj2pb"))
    overall = next(t for t in section.tunability if (t.algorithm, t.context) == ("A2C", "all"))
    row = next(r for r in readme_tables(section, "gap", _validation([arm])) if r.startswith("| A2C |"))
    assert f"| {g(overall.default_prediction)} predicted at the nearest point; 123 measured at SB3's own" in row
    assert f"1 context(s); predicted there {g(there.default_prediction)}; 1 failed seed(s)" in row
    assert "nearest point of Table 1: 0.99" in row  # the prediction's label stays
    html = render_section(section, "gap", include_plotly=False, validation=_validation([arm]))
    assert "123 measured at SB3&#39;s own" in html
    # A validation without a default arm for the algorithm (SAC's "auto" is none) says so.
    row = next(r for r in readme_tables(section, "gap", _validation([])) if r.startswith("| A2C |"))
    assert "validate trained no SB3-default arm for A2C" in row
    row = next(r for r in readme_tables(section, "gap") if r.startswith("| A2C |"))
    assert row.startswith(f"| A2C | {g(overall.default_prediction)} |")


# --- the stage inside run_analysis ---------------------------------------------------------------
@pytest.fixture(scope="module")
def analysed(tmp_path_factory) -> tuple[Path, Summary]:
    """A fast analysis of two algorithms in two tasks x two directions with the known gap."""
    tmp = tmp_path_factory.mktemp("practice-analysis")
    data = write_synthetic(tmp / "data", configs=20, seeds=2, algorithms=("A2C", "DDPG"), contexts=CONTEXTS)
    summary = run_analysis(data, tmp / "a", fast())
    return tmp / "a", summary


def test_run_analysis_fills_the_practice_section(analysed: tuple[Path, Summary]) -> None:
    out, summary = analysed
    practice = summary.practice
    assert practice is not None
    assert read_summary(out).practice == practice  # through summary.json and its schema
    assert list(practice.defaults) == ["A2C", "DDPG"]
    contexts = [*(f"{t}/{d}" for t, d in CONTEXTS), "all"]
    assert [(t.algorithm, t.context) for t in practice.tunability] == [
        (a, c) for a in ("A2C", "DDPG") for c in contexts
    ]
    assert practice.settings.model_dump() == {k: v for k, v in asdict(fast().practice).items() if k != "enabled"}
    # The intervals come from the first repeat's fold models: one per fold, so every estimate has one.
    for t in practice.tunability:
        for e in [t.gain, *t.single.values(), *t.shapley.values()]:
            assert e.low is not None and e.high is not None and e.low <= _n(e.value) <= e.high
    assert "cpu: practitioner's stage" in summary.timing and not any("practitioner" in s.what for s in summary.skipped)
    assert [x.held_out for x in practice.loto if x.algorithm == "A2C"] == ["task=Hopper"] * 2 + ["task=Walker2d"] * 2
    assert {w.algorithm for w in practice.concordance} == {"A2C", "DDPG"}
    # The other targets' surrogates: the selections' return models and a fitted transfer ratio.
    assert {t.algorithm: t.targets for t in practice.targets} == {
        a: ["gap", "j_source", "j_target", "transfer_ratio", "gap_from_returns"] for a in ("A2C", "DDPG")
    }


def test_the_known_effect_is_the_tunable_one_in_the_analysis(analysed: tuple[Path, Summary]) -> None:
    """The gap rises 300 per decade of learning rate and falls 100 over gamma's range; nothing else moves it."""
    practice = analysed[1].practice
    assert practice is not None
    assert worth_tuning(practice) == {"A2C": "learning_rate", "DDPG": "learning_rate"}
    for t in (t for t in practice.tunability if t.context == "all"):
        lr = t.single["learning_rate"]
        # Its interval lies above every hyperparameter the gap does not depend on.
        for h in t.single:
            if h not in ("learning_rate", "gamma"):
                assert _n(t.single[h].value) < _n(lr.low), (t.algorithm, h)
        assert t.incumbent["learning_rate"] < 3e-4  # the low end of Table 1's range
    assert min(_n(x.spearman) for x in practice.loto) > 0.5  # the effect is the same in every task


def test_conformal_intervals_are_no_narrower_than_the_noise(analysed: tuple[Path, Summary]) -> None:
    practice = analysed[1].practice
    assert practice is not None
    assert [(c.scope, c.unit) for c in practice.conformal] == [
        (a, u) for a in ("A2C", "DDPG") for u in ("config", "row")
    ]
    for c in practice.conformal:
        assert c.level == 0.9 and c.configs == {f"{t}/{d}": 20 for t, d in CONTEXTS}
        # The noise is 10 per seed: an interval of a mean of two seeds is no narrower than that noise's quantile.
        assert np.median([_n(w) for w in c.half_width.values()]) > 10 * 1.64 / np.sqrt(2)


def test_render_practice_gives_the_fragment_and_the_markdown(analysed: tuple[Path, Summary], tmp_path: Path) -> None:
    _, summary = analysed
    fragment = render_practice(summary, tmp_path)
    assert fragment.count("plotly.js v") == 1
    assert '<section id="practice-tunability" data-filtered>' in fragment and "<html" not in fragment
    markdown = (tmp_path / PRACTICE_MARKDOWN).read_text()
    assert "| A2C |" in markdown and "random-control arms" in markdown
    assert render_practice(summary.model_copy(update={"practice": None}), tmp_path) == ""


def test_the_stage_is_optional_and_its_flags_come_from_its_options(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    options = from_args(parser.parse_args(["--practice-candidates", "50", "--conformal-level", "0.8"]))
    assert options.practice == replace(PracticeOptions(), candidates=50, level=0.8)
    assert from_args(parser.parse_args(["--no-practice"])).practice.enabled is False
    with pytest.raises(ShaprlError, match="conformal level"):
        PracticeOptions(level=1.5)
    data = write_synthetic(tmp_path / "data", configs=6, algorithms=("A2C",))
    off = fast(practice=replace(fast().practice, enabled=False))
    assert run_analysis(data, tmp_path / "off", off).practice is None
    only_contexts = run_analysis(data, tmp_path / "contexts", fast(scopes=("task_direction",)))
    assert only_contexts.practice is None
    assert any(s.what == "practitioner's stage" for s in only_contexts.skipped)


def test_a_held_out_task_whose_training_target_is_constant_gets_the_constant(tmp_path: Path) -> None:
    # The demo's shape: one configuration per context, so every within-context rank is 1 and the
    # leave-one-task-out fits see a constant target, which CatBoost refuses to fit.
    contexts = (("Hopper", "mj2pb"), ("Hopper", "pb2mj"), ("Walker2d", "mj2pb"), ("Walker2d", "pb2mj"))
    data = write_synthetic(tmp_path / "d", algorithms=("PPO",), configs=1, contexts=contexts)
    summary = run_analysis(data, tmp_path / "a", replace(fast(), scopes=("algorithm",)))
    assert summary.practice is not None
    loto = [t for t in summary.practice.loto if t.algorithm == "PPO"]
    assert loto and all(t.spearman is None or np.isnan(t.spearman) for t in loto)  # a constant ranks nothing
