"""What tuning buys, starting from SB3's defaults: HyperSHAP's tunability and ablation games.

A practitioner about to run a sim-to-sim study keeps SB3's defaults unless tuning pays. These
games answer how much it pays, per algorithm and task x direction context, on a surrogate ``f``
(:data:`~shaprl_ray.analysis.surface.Predict`) of the target, in the target's own units and
oriented so that a positive *gain* is an improvement (a lower gap, a higher J_target):

- **tunability** (Probst et al. 2019; HyperSHAP's tunability game, Wever et al. 2025):
  ``v(S)`` = the best gain over the space when the hyperparameters in ``S`` are tuned and the rest
  stay at the default. ``v({gamma})`` is "tune gamma alone", ``v({gamma, lr})`` the pair, ``v(N)``
  "tune everything"; its Shapley values split ``v(N)`` over the hyperparameters.
- **ablation** (Fawcett & Hoos 2016, DeepCAVE's ablation path; HyperSHAP's ablation game):
  ``v(S)`` = the gain of the default with the hyperparameters in ``S`` switched to the incumbent's
  values (the best configuration of ``v(N)``); the greedy path switches the most rewarding one first.
- **local importance** (DeepCAVE's LPI, Biedenkapp et al. 2018): around the incumbent, each
  hyperparameter's share of the variance of ``f`` when it alone moves over its range.

With four hyperparameters per algorithm a game has 16 coalitions, so every Shapley value here is
exact (the subset formula; a test checks it against the n! orderings). hypershap 0.0.6 implements
the same games but pins ``shapiq==1.4.1`` and brings ConfigSpace; 16 coalitions do not need them.
``v(S)`` is a random search with common random numbers (one draw of the space, blended with the
default per coalition), made monotone in ``S`` (a coalition may always leave a member at its
default), so ``v(S) >= 0``. A maximum over candidates is optimistic for a noisy surrogate (the
winner's curse), so the practitioner's stage cross-fits the games: each fold model picks, another
scores (``tunability(..., score=)``), and a cross-fitted gain may be negative.

**Defaults outside the space** (:func:`defaults_of`): a default the space does not hold is
replaced by the *nearest point of the space* and labelled so (A2C's ``gae_lambda`` 1.0 -> 0.99 on
Table 1: the surrogate has seen nothing beyond 0.99, so this is the closest it can speak to). A
default that is no number (SAC's ``ent_coef="auto"``, learned while training) starts from its
initial value (1.0 for ``"auto"``, ``x`` for ``"auto_x"``), and that is projected the same way:
the games never start from an average over a range, which would be no configuration SB3 trains.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from shaprl_ray.analysis.selection import draw
from shaprl_ray.analysis.surface import ALL_CONTEXTS, Predict, by_context, context_names, orientation, quantile_grid
from shaprl_ray.common import seeded_rng
from shaprl_ray.vocab import TABLE1, Range, library_defaults, python_config

#: How a default enters the games: SB3's own value, or the nearest point of the space to it.
TREATMENTS = ("sb3", "nearest")


@dataclass(frozen=True)
class Default:
    """The value a game starts from for one hyperparameter."""

    hyperparameter: str
    sb3: float | int | str
    """SB3's constructor default."""
    values: tuple[float, ...]
    """The value used (one)."""
    treatment: str
    """One of :data:`TREATMENTS`."""
    note: str = ""
    """Why, where the value is not SB3's own."""


def _initial(value: str) -> float:
    """The value a learned coefficient starts from: ``"auto"`` 1.0, ``"auto_0.1"`` 0.1 (SB3's SAC)."""
    return float(value.split("_", 1)[1]) if "_" in value else 1.0


def defaults_of(
    algorithm: str,
    space: Mapping[str, Range],
    sb3: Mapping[str, Any] | None = None,
) -> dict[str, Default]:
    """The constructor's defaults of ``algorithm``'s hyperparameters in ``space``, each outside it
    replaced by the space's nearest point (see the module docstring); the note names Table 1 where
    ``space`` is it.

    :param sb3: hyperparameter -> the constructor's default (None:
        :func:`~shaprl_ray.vocab.library_defaults`, which reads the class of an algorithm beyond
        Table 1)
    """
    sb3 = library_defaults(algorithm) if sb3 is None else sb3
    where = "Table 1" if dict(space) == dict(TABLE1.get(algorithm, {})) else "the study's space"
    out = {}
    for name, r in space.items():
        value = sb3[name]
        numeric = isinstance(value, (int, float)) and not isinstance(value, bool)
        if isinstance(value, str) and value.startswith("auto"):
            start = _initial(value)
        elif numeric:
            start = float(value)
        else:  # no number, nor learned from one (None, a schedule): the space's middle point
            grid = quantile_grid(r, 1)
            start = float(grid[len(grid) // 2])
        if numeric and r.contains(start):
            out[name] = Default(name, value, (start,), "sb3")
            continue
        near = min(r.values, key=lambda v: abs(v - start)) if r.kind == "choice" else min(max(start, r.low), r.high)
        if isinstance(value, str) and value.startswith("auto"):
            what = f"SB3's {value!r} is learned while training, from {start:g}"
        elif numeric:
            what = f"SB3's {value:g} lies outside {r.describe(3)}"
        else:
            what = f"SB3's {value!r} is no number"
        out[name] = Default(name, value, (float(near),), "nearest", f"{what}; nearest point of {where}: {near:.3g}")
    return out


def start_point(defaults: Mapping[str, Default]) -> dict[str, float]:
    """The configuration every game starts from: each default's one value."""
    return {name: d.values[0] for name, d in defaults.items()}


@dataclass(frozen=True)
class Game:
    """A cooperative game: the value of every coalition of ``players``, coalition = bit mask."""

    players: tuple[str, ...]
    values: tuple[float, ...]
    """``values[mask]``: bit ``i`` of ``mask`` set when ``players[i]`` is in the coalition."""

    def mask(self, coalition: Iterable[str]) -> int:
        return sum(1 << self.players.index(p) for p in coalition)

    def value(self, coalition: Iterable[str]) -> float:
        return self.values[self.mask(coalition)]

    def shapley(self) -> dict[str, float]:
        """Exact Shapley values: ``sum over S not holding i of |S|!(n-|S|-1)!/n! (v(S+i) - v(S))``."""
        n = len(self.players)
        weight = [math.factorial(k) * math.factorial(n - k - 1) / math.factorial(n) for k in range(n)]
        phi = dict.fromkeys(self.players, 0.0)
        for mask in range(1 << n):
            size = mask.bit_count()
            for i, p in enumerate(self.players):
                if not mask >> i & 1:
                    phi[p] += weight[size] * (self.values[mask | 1 << i] - self.values[mask])
        return phi

    def synergy(self, a: str, b: str) -> float:
        """``v({a, b}) - v({a}) - v({b}) + v({})``: what the pair gains beyond its members apart."""
        return self.value([a, b]) - self.value([a]) - self.value([b]) + self.values[0]


@dataclass(frozen=True)
class Tunability:
    """The tunability game of one algorithm in one context (or the mean over contexts)."""

    algorithm: str
    context: str
    """``task/direction``, or :data:`~shaprl_ray.analysis.surface.ALL_CONTEXTS` for the mean over them."""
    default_prediction: float
    """``f`` at the defaults (target units)."""
    incumbent: dict[str, float | int]
    """The best configuration found with everything tuned."""
    incumbent_prediction: float
    game: Game
    """``v(S)``: the gain of tuning ``S`` (target units, positive = better)."""
    candidates: int
    """Random-search candidates per coalition."""

    @property
    def gain(self) -> float:
        """``v(N)``: what tuning everything buys."""
        return self.game.values[-1]


def tunability(
    predict: Predict,
    algorithm: str,
    space: Mapping[str, Range],
    defaults: Mapping[str, Default],
    contexts: pd.DataFrame,
    lower_is_better: bool,
    n_candidates: int = 1000,
    seed: int = 0,
    score: Predict | None = None,
) -> list[Tunability]:
    """The tunability game of ``algorithm`` in every context of ``contexts``, then over their mean.

    :param predict: the surrogate that picks each coalition's best candidate
        (:data:`~shaprl_ray.analysis.surface.Predict`).
    :param space: the hyperparameters and their ranges (Table 1 or the effective space).
    :param defaults: where the games start (:func:`defaults_of`).
    :param contexts: the (task, direction) pairs to predict in.
    :param lower_is_better: the target's orientation.
    :param n_candidates: random-search candidates per coalition (the same draws for every coalition).
    :param seed: seed of the draws.
    :param score: the surrogate that scores the picks (default: ``predict``). Another fold model
        cross-fits the game: the best of ``n_candidates`` under one model's noise is an optimistic
        gain under that model (the winner's curse), not under an independent one. The coalition a
        value comes from is still chosen by ``predict``, so a cross-fitted game may lose: v(S) < 0.
    :return: one :class:`Tunability` per context, then the mean over them (``context="all"``).
    """
    players = tuple(space)
    n = len(players)
    sign = orientation(lower_is_better)
    sample = draw(space, n_candidates, seeded_rng(seed, "tunability", algorithm))
    point = start_point({p: defaults[p] for p in players})
    names = [*context_names(contexts), ALL_CONTEXTS]
    scorer = predict if score is None else score

    def predictions(f: Predict, free: list[str], rows: pd.DataFrame) -> np.ndarray:
        # (rows, contexts + mean): the free hyperparameters from ``rows``, the rest at the defaults.
        frame = rows[free].reset_index(drop=True).assign(**{p: point[p] for p in players if p not in free})
        pred = by_context(f, frame[list(players)], algorithm, contexts)
        return np.concatenate([pred, pred.mean(axis=1, keepdims=True)], axis=1)

    start = sample.iloc[:1]
    default, default_scored = predictions(predict, [], start)[0], predictions(scorer, [], start)[0]
    picked = np.zeros((1 << n, len(names)))
    scored = np.zeros((1 << n, len(names)))
    chosen = np.zeros((1 << n, len(names)), int)
    for mask in range(1, 1 << n):
        free = [p for i, p in enumerate(players) if mask >> i & 1]
        gain = sign * (default - predictions(predict, free, sample))  # (candidates, contexts + mean)
        chosen[mask] = gain.argmax(axis=0)
        picked[mask] = gain[chosen[mask], np.arange(len(names))]
        if score is None:
            scored[mask] = picked[mask]
        else:  # each context's pick, scored in its own context
            scored[mask] = sign * (default_scored - np.diag(predictions(scorer, free, sample.iloc[chosen[mask]])))
    source = np.tile(np.arange(1 << n)[:, None], (1, len(names)))  # the coalition whose pick holds the value
    for mask in sorted(range(1, 1 << n), key=int.bit_count):  # monotone: a member may stay at its default
        for i in range(n):
            sub = mask & ~(1 << i)
            if mask >> i & 1 and sub:
                better = picked[sub] > picked[mask]
                picked[mask] = np.where(better, picked[sub], picked[mask])
                source[mask] = np.where(better, source[sub], source[mask])
    columns = np.arange(len(names))
    values = scored[source, columns]  # (coalitions, contexts + mean)
    values[0] = 0.0
    full = (1 << n) - 1
    out = []
    for k, name in enumerate(names):
        m = int(source[full, k])
        config = {p: sample[p].iloc[chosen[m, k]] if m >> i & 1 else point[p] for i, p in enumerate(players)}
        game = Game(players, tuple(float(v) for v in values[:, k]))
        out.append(
            Tunability(
                algorithm=algorithm,
                context=name,
                default_prediction=float(default_scored[k]),
                incumbent=python_config(config),
                incumbent_prediction=float(default_scored[k] - sign * game.values[-1]),
                game=game,
                candidates=n_candidates,
            )
        )
    return out


@dataclass(frozen=True)
class AblationStep:
    hyperparameter: str
    value: float | int
    """The incumbent's value it is switched to."""
    gain: float
    """The gain after this step (cumulative, target units)."""


@dataclass(frozen=True)
class Ablation:
    """The ablation game from the defaults to an incumbent, and its greedy path."""

    algorithm: str
    context: str
    incumbent: dict[str, float | int]
    game: Game
    """``v(S)``: the gain of the defaults with ``S`` switched to the incumbent's values."""
    path: list[AblationStep] = field(default_factory=list)


def ablation(
    predict: Predict,
    algorithm: str,
    defaults: Mapping[str, Default],
    incumbent: Mapping[str, float | int],
    contexts: pd.DataFrame,
    lower_is_better: bool,
    context: str | None = None,
) -> Ablation:
    """The ablation game of ``incumbent`` against the defaults, on the mean over ``contexts``.

    :param context: the name recorded (default: the one context's ``task/direction``, or ``all``).
    """
    players = tuple(incumbent)
    n = len(players)
    point = start_point({p: defaults[p] for p in players})
    rows = pd.DataFrame(
        [{p: incumbent[p] if mask >> i & 1 else point[p] for i, p in enumerate(players)} for mask in range(1 << n)]
    )
    per_mask = by_context(predict, rows[list(players)], algorithm, contexts).mean(axis=1)
    values = orientation(lower_is_better) * (per_mask[0] - per_mask)
    game = Game(players, tuple(float(v) for v in values))
    path, mask = [], 0
    while mask != (1 << n) - 1:
        i = max((i for i in range(n) if not mask >> i & 1), key=lambda i: values[mask | 1 << i])
        mask |= 1 << i
        path.append(AblationStep(players[i], incumbent[players[i]], float(values[mask])))
    name = context or (context_names(contexts)[0] if len(contexts) == 1 else ALL_CONTEXTS)
    return Ablation(algorithm, name, dict(incumbent), game, path)


def local_importance(
    predict: Predict,
    algorithm: str,
    space: Mapping[str, Range],
    incumbent: Mapping[str, float | int],
    contexts: pd.DataFrame,
    points: int = 16,
) -> dict[str, float]:
    """Each hyperparameter's share of the variance of ``f`` (mean over ``contexts``) when it alone
    moves over ``space`` (``points`` quantile midpoints) with the rest at ``incumbent`` (DeepCAVE's
    LPI). Shares sum to 1; all zero where ``f`` is flat around the incumbent."""
    variances = {}
    for name, r in space.items():
        grid = quantile_grid(r, points)
        configs = pd.DataFrame([dict(incumbent)] * len(grid)).assign(**{name: grid})
        variances[name] = float(np.var(by_context(predict, configs[list(space)], algorithm, contexts).mean(axis=1)))
    total = sum(variances.values())
    return {k: v / total if total > 0 else 0.0 for k, v in variances.items()}
