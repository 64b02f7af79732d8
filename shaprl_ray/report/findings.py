"""The report's first screen: the study's questions answered in sentences, from the typed summary.

Every sentence is a :class:`Finding` made by a small pure function of the
:class:`~shaprl_ray.analysis.summary.Summary` (and of ``shaprl validate``'s
:class:`~shaprl_ray.analysis.summary.ValidationReport`, where there is one): nothing on the first
screen is typed by hand, and each finding carries the trust label of the surrogate it rests on,
the reason for that label and the interval of its headline number.

Trust labels (:func:`trust`):

- ``not trusted``: the surrogate is not ``informative`` (its permutation test or its R^2 interval
  fails), so its SHAP values may explain noise;
- ``weak``: informative, but it reaches less than :data:`WEAK_CEILING_SHARE` of the R^2 that seed
  noise allows, or a baseline predicts better, or it does not beat the context mean;
- ``trusted``: none of these.

:func:`fmt` is the number format of the report's own sections (three significant digits, trailing
zeros kept); :func:`g` that of the practitioner's sections and their Markdown tables (Python's
``.3g``, whole numbers in full).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, Literal

from scipy import stats

from shaprl_ray.analysis.summary import (
    RankingEntry,
    Selection,
    Summary,
    SurrogateScore,
    ValidationReport,
)
from shaprl_ray.vocab import INTEGER_HYPERPARAMETERS

TrustLabel = Literal["trusted", "weak", "not trusted"]
#: Below this share of the seed ceiling a surrogate that passes its tests is only ``weak``.
WEAK_CEILING_SHARE = 0.5
#: A "best" selection whose predicted source return is below this share of the measured
#: configurations' is a small gap that learned little: only ``weak``.
WEAK_SOURCE_PERCENTILE = 0.25
#: Baselines of :attr:`SurrogateScore.comparisons`, in words.
BASELINES = {
    "context": "the context mean",
    "rf_same": "a random forest on the same features",
    "paper_rf": "the paper's surrogate",
}
#: The study's questions, in the order of the first screen.
QUESTIONS = {
    "matters": "What matters for transfer?",
    "hp_gain": "What do the hyperparameters add to the context?",
    "recommend": "Which configuration to use?",
    "untrusted": "What could not be trusted?",
}
#: Units of the targets (:mod:`shaprl_ray.analysis.targets`).
UNITS = {"gap": "return", "j_target": "return", "transfer_ratio": "ratio", "sensitivity": "return per unit scale"}


def permutation_p(p: float | None, exceed: int, draws: int) -> str:
    """A permutation p with its count: ``<= 0.05 (0 of 19)`` where no draw reached the observed
    statistic (the draws resolve no smaller p), ``0.1 (1 of 19)`` otherwise; n/a without draws."""
    if p is None or not draws:
        return "n/a"
    return f"{'<= ' if exceed == 0 else ''}{fmt(p, 2)} ({exceed} of {draws})"


def fmt(value: Any, digits: int = 3) -> str:
    """A number to ``digits`` significant digits (trailing zeros kept; scientific below 1e-3 and
    from 1e5), an int as it is, a bool as yes/no, a list comma-separated, None or NaN as n/a."""
    if value is None:
        return "n/a"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "n/a"
        if value == 0:
            return "0"
        rounded = float(f"{value:.{digits - 1}e}")  # rounds first: 9.996 is 10.0, not 9.996
        magnitude = math.floor(math.log10(abs(rounded)))
        if magnitude < -3 or magnitude >= 5:
            return f"{value:.{digits - 1}e}"
        return f"{rounded:.{max(0, digits - 1 - magnitude)}f}"
    if isinstance(value, list | tuple):
        return ", ".join(fmt(x, digits) for x in value)
    return str(value)


def g(value: float | None) -> str:
    """``value`` in Python's ``.3g``, a whole number in full (n_steps 2048), n/a where not measured (None or NaN)."""
    if value is None or not math.isfinite(value):
        return "n/a"
    return str(int(value)) if float(value).is_integer() else format(value, ".3g")


def hp_value(hyperparameter: str, value: float | int | None) -> str:
    """A hyperparameter's value: an integer one whole (a range's end arrives as a float), any other by :func:`fmt`."""
    if value is not None and hyperparameter in INTEGER_HYPERPARAMETERS:
        return str(round(value))
    return fmt(value)


def interval(low: float | None, high: float | None) -> str:
    """``[low, high]`` in :func:`fmt`'s digits."""
    return f"[{fmt(low)}, {fmt(high)}]"


def unit(summary: Summary) -> str:
    """The target's unit, in words."""
    return UNITS.get(summary.target.name, "target units")


@dataclass(frozen=True)
class Trust:
    """A trust label and the reason for it."""

    label: TrustLabel
    reason: str

    @property
    def css(self) -> str:
        """The badge's class name."""
        return self.label.replace(" ", "-")


@dataclass(frozen=True)
class Finding:
    """One sentence of the first screen, with the trust label of what it rests on and the interval
    of its headline number (None: it has none)."""

    question: str
    """A key of :data:`QUESTIONS`."""
    text: str
    trust: Trust
    interval: tuple[float | None, float | None] | None = None


def trust(s: SurrogateScore, alpha: float) -> Trust:
    """How far to believe a surrogate's SHAP values (see the module docstring)."""
    scores = f"CV R² {fmt(s.cv_r2)} {interval(s.cv_r2_low, s.cv_r2_high)}"
    if s.cv_r2 is None:
        return Trust("not trusted", "its cross-validated R² could not be computed")
    if not s.informative:
        reasons = []
        if s.p_permutation is None:
            reasons.append("no permutation test of its R² ran")
        elif s.p_permutation > alpha:
            reasons.append(
                "the hyperparameters predict no better than permuted ones (permutation p: "
                f"{permutation_p(s.p_permutation, s.permutation_exceed, s.permutations)} > α = {alpha:g})"
            )
        if s.cv_r2_low is None or s.cv_r2_low <= 0:
            reasons.append(f"its {scores} reaches zero")
        return Trust("not trusted", "; ".join(reasons) or f"it is not informative ({scores})")
    weak = []
    if s.ceiling_share is not None and s.ceiling_share < WEAK_CEILING_SHARE:
        weak.append(f"it reaches only {fmt(s.ceiling_share)} of the R² seed noise allows ({fmt(s.r2_ceiling)})")
    for name, c in s.comparisons.items():
        if c.verdict == "worse":
            weak.append(f"{BASELINES.get(name, name)} predicts better (R² difference {fmt(c.diff)}, p = {fmt(c.p)})")
    context = s.comparisons.get("context")
    if context is not None and context.verdict == "comparable":
        weak.append(f"it does not beat the context mean (R² difference {fmt(context.diff)}, p = {fmt(context.p)})")
    if weak:
        return Trust("weak", "; ".join(weak))
    return Trust(
        "trusted",
        f"{scores}, permutation p: {permutation_p(s.p_permutation, s.permutation_exceed, s.permutations)}, "
        f"{fmt(s.ceiling_share)} of the seed ceiling ({fmt(s.hp_ceiling_share)} of what the context leaves)",
    )


def _scope_words(scope: str) -> str:
    if scope == "pooled":
        return "Pooled over algorithms and contexts"
    if "/" in scope:
        return f"In {scope.replace('/', ' ')}"
    return f"For {scope}"


def _shap(r: RankingEntry) -> str:
    return f"{r.feature} {fmt(r.mean_abs_shap)} {interval(r.ci_low, r.ci_high)}"


def what_matters(summary: Summary, scope: str) -> Finding:
    """Which features of ``scope``'s ranking carry signal on held-out configurations (their held-out
    permutation importance's t-test, Holm), with the first one's interval."""
    ranking = summary.rankings[scope]
    score = summary.surrogate(scope)
    label = trust(score, summary.options.alpha) if score else Trust("not trusted", "no surrogate was fitted")
    units = unit(summary)
    alpha = f"{summary.options.alpha:g}"
    if all(r.significant is None for r in ranking):
        top = ranking[0]
        return Finding(
            "matters",
            f"{_scope_words(scope)}, no feature was tested against a null (no null refits ran); the largest "
            f"mean |SHAP| ({units}, 95% interval) is {_shap(top)}, which may be noise.",
            Trust("weak" if label.label == "trusted" else label.label, "no feature was tested against its null"),
            (top.ci_low, top.ci_high),
        )
    hits = [r for r in ranking if r.significant]
    if not hits:
        return Finding(
            "matters",
            f"{_scope_words(scope)}, no feature's permutation loses accuracy on held-out configurations "
            f"significantly (Holm, α = {alpha}): its ranking does not say what matters.",
            label,
        )
    rest = len(ranking) - len(hits)
    verb = (
        "loses accuracy on held-out configurations when permuted"
        if len(hits) == 1
        else "lose accuracy on held-out configurations when permuted"
    )
    text = (
        f"{_scope_words(scope)}, {len(hits)} of {len(ranking)} features {verb} "
        f"(Holm, α = {alpha}); mean |SHAP| ({units}, 95% interval): {', '.join(_shap(r) for r in hits)}"
        f"{'; the other one does not' if rest == 1 else f'; the other {rest} do not' if rest else ''}."
    )
    if label.label == "not trusted":
        text += " Its surrogate is not trusted, so this is no evidence."
    return Finding("matters", text, label, (hits[0].ci_low, hits[0].ci_high))


def _t_interval(diff: float, se: float, folds: int) -> tuple[float, float]:
    half = float(stats.t.ppf(0.975, max(folds - 1, 1))) * se
    return diff - half, diff + half


def hp_gain(summary: Summary, scope: str) -> Finding:
    """What the hyperparameters add to the context mean in ``scope``: ``cv_r2 - context_cv_r2``,
    with the corrected paired test's 95% interval of the per-fold difference."""
    s = summary.surrogate(scope)
    if s is None:
        raise KeyError(scope)
    label = trust(s, summary.options.alpha)
    where = "the pooled surrogate" if scope == "pooled" else f"the {scope} surrogate"
    if s.hp_gain_r2 is None:
        return Finding("hp_gain", f"What the hyperparameters add could not be measured in {where}.", label)
    versus = f"CV R² {fmt(s.cv_r2)} against {fmt(s.context_cv_r2)} for the context mean alone"
    c = s.comparisons.get("context")
    if c is None or c.diff is None or c.se is None:
        return Finding(
            "hp_gain", f"In {where}, the hyperparameters add {fmt(s.hp_gain_r2)} R² to the context ({versus}).", label
        )
    low, high = _t_interval(c.diff, c.se, c.folds)
    test = f"per-fold difference {fmt(c.diff)} {interval(low, high)}, corrected paired t-test p = {fmt(c.p)}"
    if c.verdict == "better":
        text = f"In {where}, the hyperparameters add {fmt(s.hp_gain_r2)} R² to knowing the context ({versus}; {test})."
    else:
        text = (
            f"In {where}, the hyperparameters are not shown to add to the context: {fmt(s.hp_gain_r2)} R² "
            f"({versus}; {test}, {c.verdict})."
        )
    return Finding("hp_gain", text, label, (low, high))


def region_words(sel: Selection) -> str:
    """The near-optimal region's constrained hyperparameters, and the ones it leaves free."""
    pinned, free = [], []
    for r in sel.region:
        if not r.constrained:
            free.append(r.hyperparameter)
        elif r.values:
            pinned.append(f"{r.hyperparameter} in {{{fmt(list(r.values))}}}")
        else:
            pinned.append(
                f"{r.hyperparameter} {hp_value(r.hyperparameter, r.low)} to {hp_value(r.hyperparameter, r.high)}"
            )
    if not pinned:
        return "no hyperparameter pinned down by the near-optimal region"
    return ", ".join(pinned) + (f" ({', '.join(free)} free)" if free else "")


def _measured(validation: ValidationReport, sel: Selection) -> str:
    rows = [
        v
        for v in validation.selections
        if (v.scope, v.goal, v.algorithm) == (sel.scope, sel.goal, sel.algorithm) and v.measured_mean is not None
    ]
    if not rows:
        return " It was not measured by the validation."
    mean = sum(v.measured_mean for v in rows if v.measured_mean is not None) / len(rows)
    contexts = "; ".join(f"{v.context} {fmt(v.measured_mean)} {interval(*v.ci95)}" for v in rows)
    verdict = next(
        (
            v
            for v in validation.verdicts
            if (v.scope, v.goal, v.algorithm, v.comparison) == (sel.scope, sel.goal, sel.algorithm, "random")
        ),
        None,
    )
    tested = ""
    if verdict is not None and verdict.as_predicted is not None:
        outcome = "as predicted" if verdict.as_predicted else "not as predicted"
        tested = f"; against random configurations: {outcome} (Holm p = {fmt(verdict.p_holm)})"
    return f" Measured by the validation: {fmt(mean)} over {len(rows)} context(s) ({contexts}){tested}."


def recommendation(summary: Summary, sel: Selection, validation: ValidationReport | None = None) -> Finding:
    """A selection's region, its predicted effect (against the surrogate's mean prediction, with the
    fold models' range) and, after ``shaprl validate``, its measured value."""
    s = summary.surrogate(sel.scope)
    label = trust(s, summary.options.alpha) if s else Trust("not trusted", "no surrogate was fitted")
    if (
        label.label == "trusted"
        and sel.goal == "best"
        and sel.j_source_percentile is not None
        and sel.j_source_percentile < WEAK_SOURCE_PERCENTILE
    ):
        label = Trust(
            "weak",
            f"its predicted source return beats only {fmt(sel.j_source_percentile)} of the measured configurations: "
            "a small gap that learned little",
        )
    folds = [p for p in sel.fold_predictions if p is not None]
    spread = (min(folds), max(folds)) if folds else None
    effect = ""
    if sel.predicted is not None and sel.expected_value is not None:
        diff = sel.predicted - sel.expected_value
        effect = (
            f", {fmt(abs(diff))} {'below' if diff < 0 else 'above'} the surrogate's mean of {fmt(sel.expected_value)}"
        )
    folds_words = f"; fold models {fmt(spread[0])} to {fmt(spread[1])}" if spread else ""
    name = summary.target.name
    goal = sel.goal
    if sel.source_floor is not None:
        goal = f"best {name} of those reaching source-return percentile {fmt(sel.source_floor, 2)}"
    source = ""
    if sel.j_source_percentile is not None:
        source = f"; its predicted source return beats {fmt(sel.j_source_percentile, 2)} of the measured configurations"
    text = (
        f"{sel.algorithm} ({goal}): {region_words(sel)}; predicted {name} {fmt(sel.predicted)} {unit(summary)}"
        f"{effect}{folds_words}{source}."
    )
    if validation is not None:
        text += _measured(validation, sel)
    return Finding("recommend", text, label, spread)


def untrusted(summary: Summary) -> list[Finding]:
    """Whether every surrogate passed its tests; each that did not, and each only weak, with why;
    what the analysis left out."""
    alpha = summary.options.alpha
    labels = [(s, trust(s, alpha)) for s in summary.surrogates]
    out = [
        Finding("untrusted", f"The {s.scope} surrogate is not trusted: {t.reason}.", t)
        for s, t in labels
        if t.label == "not trusted"
    ]
    if not out:
        out.append(
            Finding(
                "untrusted",
                f"Every one of the {len(labels)} surrogates passed its permutation test and R² interval.",
                Trust("trusted", f"permutation p <= α = {alpha:g} and cv_r2_low > 0 for every surrogate"),
            )
        )
    out += [
        Finding("untrusted", f"The {s.scope} surrogate is only weak: {t.reason}.", t)
        for s, t in labels
        if t.label == "weak"
    ]
    if summary.skipped:
        what = "; ".join(f"{x.what} ({x.why})" for x in summary.skipped)
        out.append(Finding("untrusted", f"Left out: {what}.", Trust("not trusted", "not computed")))
    return out


def _selections(summary: Summary, algorithms: Iterable[str], validated: bool = False) -> list[Selection]:
    """Each algorithm's recommendation: its robust pick (the best of the candidates that learn in the
    source engine), else its best; with a validation, the best too (the validation trains it)."""
    by_key = {(s.scope, s.goal): s for s in summary.selections}
    out = []
    for a in (a for a in algorithms if (a, "best") in by_key):
        robust = by_key.get((a, "robust"))
        out += [robust] if robust is not None else []
        out += [by_key[(a, "best")]] if robust is None or validated else []
    return out


def findings(summary: Summary, validation: ValidationReport | None = None) -> list[Finding]:
    """The first screen: every question of :data:`QUESTIONS` answered, in their order.

    What matters: the pooled ranking and each algorithm's; what the hyperparameters add: the pooled
    surrogate's (each algorithm's without it); the recommended region of each algorithm (its own
    scope's best selection); what could not be trusted.
    """
    algorithms = summary.study.algorithms
    scopes = [s for s in ["pooled", *algorithms] if s in summary.rankings]
    gain_scopes = ["pooled"] if summary.surrogate("pooled") else [a for a in algorithms if summary.surrogate(a)]
    return [
        *(what_matters(summary, s) for s in scopes),
        *(hp_gain(summary, s) for s in gain_scopes),
        *(
            recommendation(summary, sel, validation)
            for sel in _selections(summary, algorithms, validated=validation is not None)
        ),
        *untrusted(summary),
    ]
