"""The report's first screen: each sentence checked against the numbers of the summary it came from."""

from __future__ import annotations

import math
from typing import Any

import pytest
from scipy import stats
from synthetic_results import synthetic_summary, synthetic_validation

from shaprl_ray.analysis.summary import (
    ComparisonRecord,
    RankingEntry,
    RegionRange,
    Selection,
    Skipped,
    Summary,
    SurrogateScore,
    TargetInfo,
    ValidatedSelection,
    ValidationVerdict,
)
from shaprl_ray.report.findings import (
    QUESTIONS,
    findings,
    fmt,
    hp_gain,
    hp_value,
    recommendation,
    trust,
    untrusted,
    what_matters,
)
from shaprl_ray.vocab import ALGORITHMS

ALPHA = 0.05


def score(scope: str, **changes: Any) -> SurrogateScore:
    """A surrogate that passes every test unless ``changes`` say otherwise."""
    fields: dict[str, Any] = {
        "scope": scope,
        "scope_type": "pooled" if scope == "pooled" else "algorithm",
        "target": "gap",
        "n_rows": 200,
        "n_configs": 100,
        "folds": 5,
        "repeats": 2,
        "cv_r2": 0.61234,
        "cv_r2_low": 0.50111,
        "cv_r2_high": 0.72345,
        "cv_mae": 10.0,
        "constant_cv_r2": -0.01,
        "context_cv_r2": 0.20456,
        "hp_gain_r2": 0.40778,
        "comparisons": {
            "context": ComparisonRecord(diff=0.41, se=0.05, p=0.0012, verdict="better", folds=10),
            "paper_rf": ComparisonRecord(diff=0.02, se=0.03, p=0.5, verdict="comparable", folds=10),
        },
        "p_permutation": 0.05,
        "permutation_exceed": 0,
        "permutations": 19,
        "informative": True,
        "seed_variance_fraction": 0.2,
        "r2_ceiling": 0.8,
        "ceiling_share": 0.7654,
        "seeds_per_config": 2.0,
        "features": ["learning_rate", "gamma"],
        "expected_value": 100.0,
    }
    return SurrogateScore(**{**fields, **changes})


def entry(feature: str, rank: int, value: float, significant: bool | None) -> RankingEntry:
    return RankingEntry(
        feature=feature,
        mean_abs_shap=value,
        ci_low=value * 0.8,
        ci_high=value * 1.2,
        rank=rank,
        rank_ci_low=rank,
        rank_ci_high=rank + 1,
        p_null=0.001 if significant else 0.4,
        significant=significant,
    )


def selection(scope: str, algorithm: str, **changes: Any) -> Selection:
    fields: dict[str, Any] = {
        "scope": scope,
        "goal": "best",
        "algorithm": algorithm,
        "config": {"learning_rate": 2e-4, "gamma": 0.99, "n_steps": 1024},
        "predicted": 40.0,
        "by_context": {"Hopper/mj2pb": 40.0},
        "expected_value": 100.0,
        "shap": {},
        "closest": [],
        "fold_predictions": [30.0, None, 52.5, 41.0],
        "region": [
            RegionRange(hyperparameter="learning_rate", low=1.23e-4, high=3.456e-4, width=0.1, constrained=True),
            RegionRange(hyperparameter="gamma", low=0.9, high=0.999, width=0.9, constrained=False),
            RegionRange(hyperparameter="n_steps", low=1024.0, high=2048.0, width=0.4, constrained=True),
        ],
        "j_source_percentile": 0.6,
    }
    return Selection(**{**fields, **changes})


def summary(
    surrogates: list[SurrogateScore],
    rankings: dict[str, list[RankingEntry]] | None = None,
    selections: list[Selection] | None = None,
    skipped: list[Skipped] | None = None,
) -> Summary:
    return synthetic_summary(
        study={
            "studies": ["s"],
            "n_rows": 200,
            "n_configs": 100,
            # the algorithms a real summary's study names: those it has a scope of
            "algorithms": [a for a in ALGORITHMS if any(x.scope == a for x in surrogates)] or ["PPO"],
            "seeds_per_config": 2.0,
        },
        options={"scopes": ["pooled"], "alpha": ALPHA},
        target=TargetInfo(name="gap", label="gap (return)", lower_is_better=True),
        surrogates=surrogates,
        rankings=rankings or {},
        selections=selections or [],
        skipped=skipped or [],
    )


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (0.0123456, "0.0123"),
        (144.4, "144"),
        (9.996, "10.0"),
        (1.0, "1.00"),
        (-3.3, "-3.30"),
        (0.00012, "1.20e-04"),
        (123456.0, "1.23e+05"),
        (0.0, "0"),
        (1024, "1024"),
        (True, "yes"),
        (None, "n/a"),
        (math.nan, "n/a"),
        ([0.5, 2.0], "0.500, 2.00"),
    ],
)
def test_every_number_has_three_significant_digits(value: Any, text: str) -> None:
    assert fmt(value) == text


def test_integer_hyperparameters_are_whole() -> None:
    assert hp_value("n_steps", 2048.0) == "2048" and hp_value("gamma", 0.98765) == "0.988"


def test_trust_labels_follow_the_tests_and_say_why() -> None:
    good = trust(score("pooled"), ALPHA)
    # a permutation p says how many draws it rests on, and claims nothing below what they resolve
    assert good.label == "trusted" and "0.612 [0.501, 0.723]" in good.reason and "p: <= 0.050 (0 of 19)" in good.reason
    noise = score("pooled", informative=False, p_permutation=0.3, permutation_exceed=5, cv_r2_low=-0.1)
    assert trust(noise, ALPHA).label == "not trusted"
    assert "permutation p: 0.30 (5 of 19) > α = 0.05" in trust(noise, ALPHA).reason
    assert "reaches zero" in trust(noise, ALPHA).reason
    low = trust(score("pooled", ceiling_share=0.31), ALPHA)
    assert low.label == "weak" and "only 0.310 of the R²" in low.reason
    beaten = score(
        "pooled", comparisons={"rf_same": ComparisonRecord(diff=-0.1, se=0.02, p=0.01, verdict="worse", folds=10)}
    )
    assert (
        trust(beaten, ALPHA).label == "weak" and "a random forest on the same features" in trust(beaten, ALPHA).reason
    )
    assert trust(score("pooled", cv_r2=None), ALPHA).label == "not trusted"


def test_what_matters_names_only_the_features_that_beat_their_null() -> None:
    ranking = [
        entry("learning_rate", 1, 150.0, True),
        entry("algorithm", 2, 60.0, False),
        entry("gamma", 3, 20.0, True),
    ]
    f = what_matters(summary([score("pooled")], {"pooled": ranking}), "pooled")
    assert f.question == "matters" and f.trust.label == "trusted"
    assert "2 of 3 features lose accuracy on held-out configurations when permuted (Holm, α = 0.05)" in f.text
    assert "mean |SHAP| (return, 95% interval): learning_rate 150 [120, 180], gamma 20.0 [16.0, 24.0];" in f.text
    assert "algorithm 60" not in f.text and "the other one does not" in f.text
    assert f.interval == (120.0, 180.0)


def test_what_matters_says_so_when_nothing_beats_its_null() -> None:
    ranking = [entry("learning_rate", 1, 150.0, False), entry("gamma", 2, 20.0, False)]
    f = what_matters(summary([score("PPO")], {"PPO": ranking}), "PPO")
    no_feature = "For PPO, no feature's permutation loses accuracy on held-out"
    assert f.text.startswith(no_feature) and "learning_rate" not in f.text
    assert f.interval is None
    untested = what_matters(summary([score("PPO")], {"PPO": [entry("learning_rate", 1, 150.0, None)]}), "PPO")
    assert untested.trust.label == "weak" and "no feature was tested against a null" in untested.text


def test_an_untrusted_surrogates_ranking_is_no_evidence() -> None:
    s = score("pooled", informative=False, p_permutation=0.4)
    f = what_matters(summary([s], {"pooled": [entry("learning_rate", 1, 150.0, True)]}), "pooled")
    assert f.trust.label == "not trusted" and f.text.endswith("Its surrogate is not trusted, so this is no evidence.")


def test_hp_gain_is_cv_r2_minus_the_context_with_the_paired_tests_interval() -> None:
    s = score("pooled")
    f = hp_gain(summary([s]), "pooled")
    half = stats.t.ppf(0.975, 9) * 0.05
    assert f.interval == pytest.approx((0.41 - half, 0.41 + half))
    assert f"add {fmt(s.hp_gain_r2)} R²" in f.text and "0.408" in f.text
    assert "CV R² 0.612 against 0.205 for the context mean" in f.text
    assert f"[{fmt(0.41 - half)}, {fmt(0.41 + half)}]" in f.text and "p = 0.00120" in f.text
    flat = score(
        "pooled",
        hp_gain_r2=0.01,
        comparisons={"context": ComparisonRecord(diff=0.01, se=0.02, p=0.6, verdict="comparable", folds=10)},
    )
    g = hp_gain(summary([flat]), "pooled")
    assert "are not shown to add to the context" in g.text and "comparable" in g.text and g.trust.label == "weak"


def test_a_recommendation_gives_its_region_prediction_and_fold_range() -> None:
    sel = selection("PPO", "PPO")
    f = recommendation(summary([score("PPO")], selections=[sel]), sel)
    assert f.trust.label == "trusted" and f.interval == (30.0, 52.5)
    assert "learning_rate 1.23e-04 to 3.46e-04, n_steps 1024 to 2048 (gamma free)" in f.text
    assert "predicted gap 40.0 return, 60.0 below the surrogate's mean of 100" in f.text
    assert "fold models 30.0 to 52.5" in f.text and "validation" not in f.text
    lazy = selection("PPO", "PPO", j_source_percentile=0.1)
    assert recommendation(summary([score("PPO")], selections=[lazy]), lazy).trust.label == "weak"


def test_a_recommendation_after_validate_gives_what_was_measured() -> None:
    sel = selection("PPO", "PPO")
    measured = [
        ValidatedSelection(
            scope="PPO",
            goal="best",
            algorithm="PPO",
            context=context,
            config_id="c",
            config=sel.config,
            predicted=40.0,
            measured_mean=mean,
            ci95=(mean - 5, mean + 5),
            scored_mean=mean,
            n_ok=3,
            n_failed=0,
            n_controls=8,
            control_mean=90.0,
            share_of_random_beaten=0.9,
            rank=1.0,
        )
        for context, mean in (("Hopper/mj2pb", 44.0), ("Hopper/pb2mj", 50.0))
    ]
    verdict = ValidationVerdict(
        scope="PPO",
        goal="best",
        algorithm="PPO",
        comparison="random",
        hypothesis="lower",
        test="stratified rank",
        contexts=2,
        statistic=1.0,
        p_value=0.01,
        p_holm=0.02,
        null="exact",
        permutations=100,
        permutation_seed=None,
        alpha=ALPHA,
        as_predicted=True,
        failure_rate_selection=0.0,
        failure_rate_comparison=0.0,
    )
    report = synthetic_validation(selections=measured, verdicts=[verdict])
    f = recommendation(summary([score("PPO")], selections=[sel]), sel, report)
    assert "Measured by the validation: 47.0 over 2 context(s)" in f.text
    assert "Hopper/mj2pb 44.0 [39.0, 49.0]" in f.text and "as predicted (Holm p = 0.0200)" in f.text
    other = selection("SAC", "SAC")
    assert "not measured by the validation" in recommendation(summary([score("SAC")]), other, report).text


def test_what_could_not_be_trusted_names_each_with_why() -> None:
    bad = score("A2C", informative=False, p_permutation=0.2, permutation_exceed=3)
    weak = score("SAC", ceiling_share=0.2)
    out = untrusted(summary([score("pooled"), bad, weak], skipped=[Skipped(what="scope pooled", why="one algorithm")]))
    texts = [f.text for f in out]
    assert texts[0].startswith("The A2C surrogate is not trusted: the hyperparameters predict no better")
    assert "permutation p: 0.20 (3 of 19)" in texts[0]
    assert texts[1].startswith("The SAC surrogate is only weak: it reaches only 0.200")
    assert texts[2] == "Left out: scope pooled (one algorithm)."
    assert not any("pooled surrogate" in t for t in texts)
    clean = untrusted(summary([score("pooled"), score("PPO")]))
    assert [f.text for f in clean] == ["Every one of the 2 surrogates passed its permutation test and R² interval."]
    assert clean[0].trust.label == "trusted"


def test_the_first_screen_answers_every_question_in_order() -> None:
    ranking = {s: [entry("learning_rate", 1, 100.0, True)] for s in ("pooled", "PPO")}
    sels = [selection("PPO", "PPO"), selection("PPO", "PPO", goal="worst"), selection("pooled", "PPO")]
    out = findings(summary([score("pooled"), score("PPO")], ranking, sels))
    assert [f.question for f in out] == ["matters", "matters", "hp_gain", "recommend", "untrusted"]
    assert list(dict.fromkeys(f.question for f in out)) == list(QUESTIONS)
    assert out[3].text.startswith("PPO (best)")
    # Without a pooled surrogate, each algorithm says what its hyperparameters add.
    alone = findings(summary([score("PPO"), score("SAC")], {"PPO": ranking["PPO"]}))
    assert [f.text.split(",")[0] for f in alone if f.question == "hp_gain"] == [
        "In the PPO surrogate",
        "In the SAC surrogate",
    ]
