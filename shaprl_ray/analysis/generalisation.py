"""Does it hold across tasks? Leave-one-task-out and leave-one-direction-out surrogates, and the
agreement of the contexts' rankings (Kendall's W).

The paper reads "consistent configuration impacts across tasks" off SHAP plots. Two tests of it:

- :func:`leave_one_out`: fit a surrogate on every task but one (or one direction) and ask it to
  *rank* the held-out task's configurations. Returns are on different scales in different tasks,
  so the surrogate learns the target's within-context rank (0 = lowest, 1 = highest: ``rank``
  transform), and each held-out context is scored by Spearman's rho between its configurations'
  predicted and measured means (one-sided p, H1: rho > 0), beside the rho of the in-context
  surrogate's out-of-fold predictions on the same configurations (what seeing the task buys), and
  by where the held-out configuration the surrogate ranks best lands among the measured ones
  (``top_percentile``: 1 = the measured best, 0.5 = what a random pick gets on average).
- :func:`kendall_w` / :func:`concordance`: Kendall's coefficient of concordance of the contexts'
  rankings of the same items (1 = identical rankings, 0 = no agreement), with the textbook
  permutation null that shuffles each context's ranking independently. The items are the
  algorithm's hyperparameters ranked by importance in each context, by a surrogate fitted on that
  context's rows alone (:func:`per_context_models`; a model shared across contexts would agree
  with itself): "the same hyperparameters matter everywhere".
- :func:`cross_context`: the same per-context surrogates, each asked to rank every *other*
  context's measured configurations (Spearman's rho), and the mean over the pairs: "a
  configuration good in one task is good in another". No configuration was measured in two
  contexts; ranking one common set of candidates by each context's surrogate and testing W with
  the textbook null is not an option, since the surrogates' smoothness leaves far fewer
  independent items than candidates (under pure noise such a test rejected at 5% in 9 of 30
  synthetic runs); measured configurations are independent draws, so their means may be shuffled.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import stats

from shaprl_ray.analysis.surface import Predict
from shaprl_ray.common import seeded_rng
from shaprl_ray.vocab import CONTEXT

#: A surrogate fitted on (rows, target): the pipeline's CatBoost without the held-out column.
Fit = Callable[[pd.DataFrame, np.ndarray], Predict]
TRANSFORMS = ("rank", "none")


def within_context_rank(rows: pd.DataFrame, y: np.ndarray) -> np.ndarray:
    """The target's rank within its (task, direction) context, scaled to [0, 1] (ties: mean rank)."""
    ranks = pd.Series(np.asarray(y, dtype=float)).groupby([rows[c].to_numpy() for c in CONTEXT]).rank(method="average")
    sizes = pd.Series(1, index=ranks.index).groupby([rows[c].to_numpy() for c in CONTEXT]).transform("size")
    return ((ranks - 1) / (sizes - 1).clip(lower=1)).to_numpy()


@dataclass(frozen=True)
class TransferScore:
    """How well a surrogate that never saw ``held_out`` ranks one of its contexts' configurations."""

    held_out: str
    """``task=Hopper`` or ``direction=pb2mj``."""
    context: str
    """The ``task/direction`` scored."""
    configs: int
    spearman: float
    """Spearman's rho between the configurations' predicted and measured means."""
    p: float
    """One-sided p-value of rho > 0."""
    reference_spearman: float | None
    """The same rho for the in-context surrogate's out-of-fold predictions (None: not given)."""
    top_percentile: float
    """Share of the context's configurations that the surrogate's top pick measured at least as good as."""


def leave_one_out(
    rows: pd.DataFrame,
    y: np.ndarray,
    fit: Fit,
    by: str,
    lower_is_better: bool,
    reference: np.ndarray | None = None,
    transform: str = "rank",
) -> list[TransferScore]:
    """Leave each value of column ``by`` out in turn: fit on the rest, score the held-out contexts.

    :param rows: one algorithm's rows (the dataset's columns, ``config_id`` included).
    :param y: the target per row.
    :param fit: fits a surrogate on (rows, target); it must not use column ``by``.
    :param by: ``task`` or ``direction``.
    :param reference: out-of-fold predictions per row by a surrogate that saw every context.
    :param transform: ``rank`` (fit the within-context rank, see the module docstring) or ``none``.
    """
    y = np.asarray(y, dtype=float)
    target = within_context_rank(rows, y) if transform == "rank" else y
    out = []
    for value in sorted(rows[by].unique()):
        train = (rows[by] != value).to_numpy()
        if not train.any():
            continue
        predict = fit(rows[train].reset_index(drop=True), target[train])
        held = rows[~train].reset_index(drop=True)
        scored = held[["config_id", *CONTEXT]].assign(
            _pred=np.asarray(predict(held), dtype=float),
            _y=y[~train],
            _ref=np.nan if reference is None else np.asarray(reference, dtype=float)[~train],
        )
        for (task, direction), g in scored.groupby(list(CONTEXT), sort=True):
            per_config = g.groupby("config_id")[["_pred", "_y", "_ref"]].mean()
            out.append(
                _score(f"{by}={value}", f"{task}/{direction}", per_config, lower_is_better, reference is not None)
            )
    return out


def _score(
    held_out: str, context: str, per_config: pd.DataFrame, lower_is_better: bool, has_ref: bool
) -> TransferScore:
    pred, measured = per_config["_pred"].to_numpy(), per_config["_y"].to_numpy()
    rho, p = _spearman(pred, measured)
    ref = _spearman(per_config["_ref"].to_numpy(), measured)[0] if has_ref else None
    sign = 1.0 if lower_is_better else -1.0
    pick = int(np.argmin(sign * pred))
    top = float(np.mean(sign * measured >= sign * measured[pick]))
    return TransferScore(held_out, context, len(per_config), rho, p, ref, top)


def _spearman(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    if len(a) < 3 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return float("nan"), float("nan")
    result = stats.spearmanr(a, b, alternative="greater")
    return float(result.statistic), float(result.pvalue)


def kendall_w(scores: np.ndarray) -> float:
    """Kendall's W of ``scores`` (raters, items), each rater's scores ranked with mean ranks for ties
    (tie-corrected); NaN when every rater ties every item."""
    scores = np.asarray(scores, dtype=float)
    m, n = scores.shape
    ranks = stats.rankdata(scores, axis=1)
    s = float(((ranks.sum(axis=0) - m * (n + 1) / 2) ** 2).sum())
    ties = 0.0
    for row in ranks:
        _, counts = np.unique(row, return_counts=True)
        ties += float((counts**3 - counts).sum())
    denominator = m**2 * (n**3 - n) - m * ties
    return 12 * s / denominator if denominator > 0 else float("nan")


@dataclass(frozen=True)
class Concordance:
    """Kendall's W of several contexts' rankings of the same items, against its permutation null."""

    what: str
    """What is ranked: ``configurations`` or ``importance``."""
    algorithm: str
    raters: list[str]
    """The contexts (``task/direction``) whose rankings are compared."""
    items: int
    w: float
    mean_spearman: float
    """The mean Spearman's rho over pairs of raters, ``(m W - 1) / (m - 1)``."""
    p: float
    """``(1 + #null W >= W) / (permutations + 1)``, each context's ranking shuffled independently."""
    permutations: int


def concordance(
    scores: np.ndarray, raters: list[str], what: str, algorithm: str, permutations: int = 999, seed: int = 0
) -> Concordance:
    """Kendall's W of ``scores`` (raters, items) and its permutation p-value."""
    scores = np.asarray(scores, dtype=float)
    m = scores.shape[0]
    w = kendall_w(scores)
    rng = seeded_rng(seed, "kendall", what, algorithm)
    null = np.array([kendall_w(rng.permuted(scores, axis=1)) for _ in range(permutations)])
    p = float((1 + np.sum(null >= w - 1e-12)) / (permutations + 1)) if np.isfinite(w) else float("nan")
    return Concordance(what, algorithm, raters, scores.shape[1], w, (m * w - 1) / (m - 1), p, permutations)


def per_context_models(rows: pd.DataFrame, y: np.ndarray, fit: Fit) -> dict[str, Predict]:
    """A surrogate per (task, direction) context, each fitted on that context's rows alone."""
    y = np.asarray(y, dtype=float)
    models = {}
    for (task, direction), idx in rows.groupby(list(CONTEXT), sort=True).indices.items():
        models[f"{task}/{direction}"] = fit(rows.iloc[idx].reset_index(drop=True), y[idx])
    return models


@dataclass(frozen=True)
class CrossContext:
    """How well each context's own surrogate ranks every other context's measured configurations."""

    algorithm: str
    contexts: list[str]
    spearman: list[list[float | None]]
    """``spearman[a][b]``: rho between context a's surrogate's predictions for context b's
    configurations and their measured means (None on the diagonal)."""
    mean_spearman: float
    """The mean over ordered pairs a != b."""
    p: float
    """Permutation p of ``mean_spearman``: each context's measured means shuffled across its
    configurations independently, ``(1 + #null >= observed) / (permutations + 1)``."""
    permutations: int


def cross_context(
    rows: pd.DataFrame,
    y: np.ndarray,
    models: Mapping[str, Predict],
    algorithm: str,
    permutations: int = 999,
    seed: int = 0,
) -> CrossContext:
    """Score every context's surrogate (:func:`per_context_models`) on every other context's data.

    The held-out configurations are independent draws, unseen by the scoring surrogate, so their
    measured means may be shuffled for the null (unlike a common set of candidates ranked by
    several surrogates, whose smoothness makes the textbook null of Kendall's W far too liberal).
    """
    y = np.asarray(y, dtype=float)
    names = list(models)
    data = {}
    for (task, direction), idx in rows.groupby(list(CONTEXT), sort=True).indices.items():
        g = rows.iloc[idx].reset_index(drop=True).assign(_y=y[idx])
        first = g.drop_duplicates("config_id").sort_values("config_id", kind="stable").reset_index(drop=True)
        data[f"{task}/{direction}"] = (first.drop(columns="_y"), g.groupby("config_id", sort=True)["_y"].mean())
    # Rank-transformed predictions and measurements: Spearman's rho is Pearson's r of ranks.
    pred_ranks = {}
    for a in names:
        for b in names:
            if a != b:
                configs, _ = data[b]
                pred_ranks[a, b] = _standard(stats.rankdata(models[a](configs)))
    measured = {b: _standard(stats.rankdata(data[b][1].to_numpy())) for b in names}

    def mean_rho(meas: Mapping[str, np.ndarray]) -> tuple[float, dict[tuple[str, str], float]]:
        rho = {k: float(np.mean(v * meas[k[1]])) for k, v in pred_ranks.items()}
        return float(np.mean(list(rho.values()))), rho

    observed, rho = mean_rho(measured)
    rng = seeded_rng(seed, "cross-context", algorithm)
    null = np.array([mean_rho({b: rng.permutation(v) for b, v in measured.items()})[0] for _ in range(permutations)])
    return CrossContext(
        algorithm=algorithm,
        contexts=names,
        spearman=[[None if a == b else rho[a, b] for b in names] for a in names],
        mean_spearman=observed,
        p=float((1 + np.sum(null >= observed - 1e-12)) / (permutations + 1)),
        permutations=permutations,
    )


def _standard(ranks: np.ndarray) -> np.ndarray:
    sd = ranks.std()
    return (ranks - ranks.mean()) / sd if sd > 0 else np.zeros_like(ranks, dtype=float)
