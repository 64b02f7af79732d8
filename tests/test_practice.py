"""The practitioner's stage end to end: real CatBoost surrogates of a dataset with a known answer."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from synthetic_results import GAP_LR, synthetic_rows

from shaprl_ray.analysis.explanation import shap_values
from shaprl_ray.analysis.options import SurrogateParams, fast_practice
from shaprl_ray.analysis.practice import FittedScope, assemble, practice_stage, readme_tables
from shaprl_ray.analysis.summary import PracticeSection
from shaprl_ray.analysis.surrogate import FeatureSet, design_matrix, feature_set, fit_catboost, repeated_folds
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
    assert {d.hyperparameter: d.treatment for d in section.defaults["A2C"]}["gae_lambda"] == "projected"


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


def test_conformal_coverage_and_the_target_comparison_are_recorded(section: PracticeSection) -> None:
    assert [c.unit for c in section.conformal] == ["config", "row"]
    for c in section.conformal:
        assert set(c.half_width) == {f"{t}/{d}" for t, d in CONTEXTS}
        assert 0.6 <= _n(c.coverage) <= 1.0  # 24 configurations a cell: held-out coverage near the level
    [targets] = section.targets
    assert targets.targets == ["gap", "j_target"]
    # J_target of the synthetic rows is noise: its best configuration stands anywhere under the gap.
    best_gap = next(b for b in targets.best if b.target == "gap")
    assert best_gap.percentile["gap"] == 1.0 and best_gap.config["learning_rate"] < 2e-4


def test_readme_tables_name_what_is_worth_tuning(section: PracticeSection) -> None:
    text = "\n".join(readme_tables(section, "gap"))
    assert "| A2C |" in text and "learning_rate" in text
    assert "projected to 0.99" in text
    assert "Kendall's W" in text and "held-out coverage" in text
