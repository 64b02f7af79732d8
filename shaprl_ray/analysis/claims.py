"""Claims about a study's patterns, each judged with its uncertainty and read together.

A claim is a statement about an analysis's numbers: the sign of a hyperparameter's effect
(:class:`Direction`), its place in a ranking of mean |SHAP| (:class:`Rank`) or of a pair among
the interactions (:class:`InteractionRank`), which group of scopes the hyperparameters explain
most or least (:class:`Sensitivity`), whether two scopes agree on a sign (:class:`Agreement`),
whether a hyperparameter matters at all (:class:`Effect`) and which algorithm the selections
favour (:class:`Selected`). :func:`judge_claims` gives each a statistic that is positive when the
claim holds, its 95% interval, a one-sided p that it is not positive, one Holm adjustment across
all the claims and, for a claim it cannot show, the smallest value of the statistic it would have
found (80% power at the family's first Holm threshold).

The bootstrap resamples configurations (all seeds of a configuration together) of the stored
``shap/<scope>.parquet`` files: SHAP values of the full-data surrogate and the out-of-fold squared
errors of the surrogate and of the context means. A resample reweights per-configuration sums,
so no surrogate is refitted or re-explained. Scopes hold disjoint configurations, so a claim over
several scopes resamples each on its own stream. Correlations are Pearson's of the full sample's
ranks under the resample's weights (Spearman's rho at the point estimate). Effects use the
held-out permutation test over the fold models, selections the fold models' jackknife: no
bootstrap reaches them without refits.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from shaprl_ray.analysis.multiple_testing import holm_adjusted
from shaprl_ray.analysis.summary import ClaimRecord, ClaimsSection, RankingEntry, Summary, scope_file
from shaprl_ray.vocab import HYPERPARAMETERS

#: Bootstrap resamples of the configurations: p down to 1 / 2,000, so Holm across 50 claims can reject.
DRAWS = 1999
POWER = 0.8
BOOTSTRAP = "bootstrap over configurations"


@dataclass(frozen=True)
class Direction:
    """``feature``'s effect in ``scope`` has sign ``sign`` (+1: a higher value raises the target):
    ``sign * rho(value, SHAP)``, with the held-out test that the feature matters at all (the larger p)."""

    pattern: str
    claim: str
    scope: str
    feature: str
    sign: int


@dataclass(frozen=True)
class Rank:
    """``feature`` ranks ``best``-th to ``worst``-th among ``scope``'s hyperparameters by mean |SHAP|:
    its margin to the nearest hyperparameter that would put it out of that range."""

    pattern: str
    claim: str
    scope: str
    feature: str
    best: int = 1
    worst: int = 1


@dataclass(frozen=True)
class InteractionRank:
    """The pair ``features`` ranks ``best``-th to ``worst``-th among ``scope``'s hyperparameter pairs by
    mean |SHAP interaction|."""

    pattern: str
    claim: str
    scope: str
    features: tuple[str, str]
    best: int = 1
    worst: int = 1


@dataclass(frozen=True)
class Sensitivity:
    """Group ``claimed`` has the highest (``highest``) or lowest mean R^2 that the hyperparameters add
    (``cv_r2 - context_cv_r2``) among ``groups`` (name -> its scopes): its margin to the runner-up."""

    pattern: str
    claim: str
    groups: Mapping[str, tuple[str, ...]]
    claimed: str
    highest: bool = True


@dataclass(frozen=True)
class Agreement:
    """``feature``'s rho(value, SHAP) has one sign in both ``scopes``: their product."""

    pattern: str
    claim: str
    scopes: tuple[str, str]
    feature: str


@dataclass(frozen=True)
class Effect:
    """``feature`` matters in ``scope``: its held-out permutation importance (held-out t over the fold models)."""

    pattern: str
    claim: str
    scope: str
    feature: str


@dataclass(frozen=True)
class Selected:
    """Of the algorithms' own selections for ``goal``, ``algorithm``'s is the most extreme: its margin
    over the runner-up's prediction (fold-model jackknife)."""

    pattern: str
    claim: str
    goal: str
    algorithm: str


Claim = Direction | Rank | InteractionRank | Sensitivity | Agreement | Effect | Selected


@dataclass
class _Result:
    """A claim's statistic before the family's adjustment: row 0 of ``values`` is the point estimate."""

    statistic: str
    estimate: float
    low: float
    high: float
    p: float
    se: float
    method: str
    draws: int = 0
    exceed: int = 0
    rank: tuple[float, float] | None = None
    parts: dict[str, float | None] | None = None


class _Scope:
    """One scope's stored rows, summed per configuration, and its resample weights."""

    def __init__(self, path: Path, draws: int, seed: int) -> None:
        self.frame = pd.read_parquet(path)
        labels, self.config = np.unique(self.frame["config_id"].to_numpy(), return_inverse=True)
        n = len(labels)
        rng = np.random.default_rng(seed)
        counts = np.zeros((draws + 1, n))
        counts[0] = 1.0
        picks = rng.integers(0, n, (draws, n))
        np.add.at(counts, (np.repeat(np.arange(1, draws + 1), n), picks.ravel()), 1.0)
        self.weights = counts
        self.trial_config = pd.Series(self.config, index=self.frame["trial_id"].to_numpy())

    def sums(self, columns: np.ndarray, config: np.ndarray | None = None) -> np.ndarray:
        """(draws + 1, columns) weighted sums of per-row ``columns`` (rows, columns) over the configurations."""
        config = self.config if config is None else config
        per_config = np.zeros((self.weights.shape[1], columns.shape[1]))
        np.add.at(per_config, config, columns)
        return self.weights @ per_config

    def rho(self, feature: str) -> np.ndarray:
        """rho(value, SHAP) of ``feature`` per draw (row 0: Spearman's rho)."""
        rows = self.frame[[f"x:{feature}", f"shap:{feature}"]].dropna()
        keep = rows.index.to_numpy()
        x, v = stats.rankdata(rows.iloc[:, 0]), stats.rankdata(rows.iloc[:, 1])
        s = self.sums(np.column_stack([np.ones_like(x), x, v, x * x, v * v, x * v]), self.config[keep])
        n, mx, mv = s[:, 0], s[:, 1] / s[:, 0], s[:, 2] / s[:, 0]
        cov = s[:, 5] / n - mx * mv
        var = (s[:, 3] / n - mx**2) * (s[:, 4] / n - mv**2)
        return np.divide(cov, np.sqrt(var), out=np.zeros_like(cov), where=var > 0)

    def mean_abs(self, features: Sequence[str]) -> np.ndarray:
        """(draws + 1, features) mean |SHAP| over the rows where each feature exists."""
        x = self.frame[[f"x:{f}" for f in features]].notna().to_numpy(float)
        a = np.abs(self.frame[[f"shap:{f}" for f in features]].fillna(0.0).to_numpy()) * x
        return self.sums(a) / np.maximum(self.sums(x), 1e-300)

    def hp_gain(self) -> np.ndarray:
        """What the hyperparameters add to the context means' R^2, per draw (row 0: ``hp_gain_r2``)."""
        y = self.frame["target"].to_numpy()
        s = self.sums(
            np.column_stack([np.ones_like(y), y, y * y, self.frame["context_sq_error"], self.frame["cv_sq_error"]])
        )
        total = s[:, 2] - s[:, 1] ** 2 / s[:, 0]
        return (s[:, 3] - s[:, 4]) / total

    def hyperparameters(self) -> list[str]:
        return [f for f in HYPERPARAMETERS if f"shap:{f}" in self.frame and self.frame[f"x:{f}"].notna().any()]


def _bootstrap(statistic: str, values: np.ndarray, **extra: object) -> _Result:
    """A bootstrap result from ``values`` (row 0 the point estimate): percentile interval, one-sided p."""
    draws = values[1:]
    low, high = np.percentile(draws, [2.5, 97.5])
    exceed = int((draws <= 0).sum())
    return _Result(
        statistic,
        float(values[0]),
        float(low),
        float(high),
        (1 + exceed) / (len(draws) + 1),
        float(draws.std(ddof=1)),
        BOOTSTRAP,
        len(draws),
        exceed,
        **extra,  # type: ignore[arg-type]
    )


def _margin(values: np.ndarray, claimed: int, best: int, worst: int) -> tuple[np.ndarray, np.ndarray]:
    """Per draw: the claimed column's margin inside ranks [best, worst] (positive iff its rank lies
    there) and its rank (1 = largest)."""
    v = values[:, claimed]
    others = -np.sort(-np.delete(values, claimed, axis=1), axis=1)
    margin = np.full(len(v), np.inf)
    if best > 1:
        margin = np.minimum(margin, others[:, best - 2] - v)
    if worst <= others.shape[1]:
        margin = np.minimum(margin, v - others[:, worst - 1])
    return margin, 1 + (others > v[:, None]).sum(axis=1)


def _rank_result(statistic: str, values: np.ndarray, names: list[str], claimed: int, best: int, worst: int) -> _Result:
    margin, rank = _margin(values, claimed, best, worst)
    low, high = np.percentile(rank[1:], [2.5, 97.5])
    parts = {n: float(values[0, j]) for j, n in enumerate(names)}
    return _bootstrap(statistic, margin, rank=(float(low), float(high)), parts=parts)


class _Claims:
    """The claims' statistics from one analysis folder, each scope's rows read once."""

    def __init__(self, summary: Summary, analysis_dir: Path, draws: int) -> None:
        self.summary, self.dir, self.draws = summary, analysis_dir, draws
        self.scopes: dict[str, _Scope | None] = {}

    def scope(self, name: str) -> _Scope:
        if name not in self.scopes:
            path = self.dir / "shap" / f"{scope_file(name)}.parquet"
            seed = self.summary.options.seed + len(self.scopes)
            self.scopes[name] = _Scope(path, self.draws, seed) if path.is_file() else None
        found = self.scopes[name]
        if found is None:
            raise LookupError(name)
        return found

    def entry(self, scope: str, feature: str) -> RankingEntry:
        entry = next((r for r in self.summary.rankings.get(scope, []) if r.feature == feature), None)
        if entry is None:
            raise LookupError(f"{scope} {feature}")
        return entry

    def result(self, claim: Claim) -> _Result:
        if isinstance(claim, Direction):
            r = _bootstrap("sign x rho(value, SHAP)", claim.sign * self.scope(claim.scope).rho(claim.feature))
            held = self.entry(claim.scope, claim.feature).p_heldout
            r.parts = {"p_bootstrap": r.p, "p_heldout": held}
            # both must hold (an intersection-union test): the larger p is the claim's
            r.p = max(r.p, held if held is not None else 1.0)
            return r
        if isinstance(claim, Rank):
            s = self.scope(claim.scope)
            names = s.hyperparameters()
            return _rank_result(
                "margin of mean abs SHAP inside the claimed ranks",
                s.mean_abs(names),
                names,
                names.index(claim.feature),
                claim.best,
                claim.worst,
            )
        if isinstance(claim, InteractionRank):
            return self.interaction(claim)
        if isinstance(claim, Sensitivity):
            scopes = {s: self.scope(s).hp_gain() for g in claim.groups.values() for s in g}
            names = list(claim.groups)
            values = np.column_stack([np.mean([scopes[s] for s in claim.groups[g]], axis=0) for g in names])
            if not claim.highest:
                values = -values
            r = _rank_result(
                "margin of the R^2 the hyperparameters add over the runner-up",
                values,
                names,
                names.index(claim.claimed),
                1,
                1,
            )
            r.parts = {**{s: float(v[0]) for s, v in scopes.items()}}
            return r
        if isinstance(claim, Agreement):
            a, b = (self.scope(s).rho(claim.feature) for s in claim.scopes)
            r = _bootstrap("product of the two rho(value, SHAP)", a * b)
            r.parts = {claim.scopes[0]: float(a[0]), claim.scopes[1]: float(b[0])}
            return r
        if isinstance(claim, Effect):
            e = self.entry(claim.scope, claim.feature)
            if e.heldout_increase is None or e.heldout_se is None or e.p_heldout is None:
                raise LookupError(f"{claim.scope} {claim.feature}")
            half = float(stats.t.ppf(0.975, max(e.heldout_folds - 1, 1))) * e.heldout_se
            return _Result(
                "held-out permutation importance (squared error)",
                e.heldout_increase,
                e.heldout_increase - half,
                e.heldout_increase + half,
                e.p_heldout,
                e.heldout_se,
                "held-out t",
                e.heldout_folds,
            )
        return self.selected(claim)

    def interaction(self, claim: InteractionRank) -> _Result:
        s = self.scope(claim.scope)
        path = self.dir / "shap" / f"interactions_{scope_file(claim.scope)}.parquet"
        if not path.is_file():
            raise LookupError(claim.scope)
        long = pd.read_parquet(path)
        hp = s.hyperparameters()
        long = long[long["feature_i"].isin(hp) & long["feature_j"].isin(hp) & (long["feature_i"] < long["feature_j"])]
        wide = long.pivot_table(index="trial_id", columns=["feature_i", "feature_j"], values="value", aggfunc="first")
        names = [f"{i} x {j}" for i, j in wide.columns]
        config = s.trial_config.loc[wide.index].to_numpy()
        ones = np.ones((len(wide), 1))
        values = s.sums(np.abs(wide.to_numpy()), config) / s.sums(ones, config)
        a, b = sorted(claim.features)
        return _rank_result(
            "margin of mean abs interaction inside the claimed ranks",
            values,
            names,
            names.index(f"{a} x {b}"),
            claim.best,
            claim.worst,
        )

    def selected(self, claim: Selected) -> _Result:
        picks = {
            s.scope: s
            for s in self.summary.selections
            if s.goal == claim.goal and s.scope == s.algorithm and len(s.fold_predictions) > 1
        }
        if claim.algorithm not in picks or len(picks) < 2:
            raise LookupError(claim.algorithm)
        sign = -1.0 if (claim.goal == "best") == self.summary.target.lower_is_better else 1.0
        value = {a: sign * float(s.predicted) for a, s in picks.items() if s.predicted is not None}
        runner = max((a for a in value if a != claim.algorithm), key=lambda a: value[a])
        share = 1.0 / self.summary.options.folds
        # each scope's fold models leave out their own configurations: the two jackknife variances add
        var = sum(
            (1 - share) / share * float(np.var(np.asarray(picks[a].fold_predictions, float)))
            for a in (claim.algorithm, runner)
        )
        se = float(np.sqrt(var))
        margin = value[claim.algorithm] - value[runner]
        df = len(picks[claim.algorithm].fold_predictions) - 1
        half = float(stats.t.ppf(0.975, df)) * se
        p = float(stats.t.sf(margin / se, df)) if se > 0 else float(margin <= 0)
        return _Result(
            "margin of the predicted target over the runner-up algorithm's selection",
            margin,
            margin - half,
            margin + half,
            p,
            se,
            "fold-model jackknife",
            df + 1,
            parts={a: float(s.predicted) for a, s in picks.items() if s.predicted is not None},
        )


def _detectable(r: _Result, alpha_first: float) -> float:
    """The smallest positive statistic found with ``POWER`` at one-sided level ``alpha_first``."""
    if r.method == BOOTSTRAP:
        return float((stats.norm.ppf(1 - alpha_first) + stats.norm.ppf(POWER)) * r.se)
    df = max(r.draws - 1, 1)
    return float((stats.t.ppf(1 - alpha_first, df) + stats.t.ppf(POWER, df)) * r.se)


def judge_claims(
    summary: Summary, analysis_dir: str | Path, claims: Sequence[Claim], draws: int = DRAWS
) -> ClaimsSection:
    """Each of ``claims`` judged on the analysis in ``analysis_dir`` (its summary ``summary``), Holm
    across all of them at ``summary.options.alpha``; a claim whose scope or feature the analysis lacks
    is left out."""
    work = _Claims(summary, Path(analysis_dir), draws)
    found: list[tuple[Claim, _Result]] = []
    for claim in claims:
        try:
            found.append((claim, work.result(claim)))
        except (LookupError, ValueError):
            continue
    alpha = summary.options.alpha
    first = alpha / max(len(found), 1)
    adjusted = holm_adjusted([r.p for _, r in found])
    records = []
    for (claim, r), p_adj in zip(found, adjusted, strict=True):
        assert p_adj is not None
        if p_adj <= alpha:
            verdict = "holds"
        elif r.high <= 0:
            verdict = "does not hold"
        else:
            verdict = "not shown"
        records.append(
            ClaimRecord(
                pattern=claim.pattern,
                claim=claim.claim,
                kind=_KIND[type(claim)],
                statistic=r.statistic,
                estimate=r.estimate,
                low=r.low,
                high=r.high,
                method=r.method,
                draws=r.draws,
                exceed=r.exceed,
                p=r.p,
                p_adjusted=p_adj,
                detectable=_detectable(r, first),
                verdict=verdict,
                rank_low=r.rank[0] if r.rank else None,
                rank_high=r.rank[1] if r.rank else None,
                parts=dict(r.parts or {}),
                goal=claim.goal if isinstance(claim, Selected) else "",
            )
        )
    return ClaimsSection(alpha=alpha, draws=draws, claims=records)


_KIND: dict[type, str] = {
    Direction: "direction",
    Rank: "rank",
    InteractionRank: "interaction_rank",
    Sensitivity: "sensitivity",
    Agreement: "agreement",
    Effect: "effect",
    Selected: "selection",
}
