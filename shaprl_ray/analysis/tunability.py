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
default), so ``v(S) >= 0``. A maximum over candidates is optimistic for a noisy surrogate; the
pipeline's intervals over fold models show how far it moves.

**Defaults outside the space** (:func:`defaults_of`): a numeric SB3 default outside the space is
*projected* to its nearest value there (A2C's ``gae_lambda`` 1.0 -> 0.99 on Table 1: the surrogate
has seen nothing beyond 0.99, so this is the closest it can speak to); a default that is no number
(SAC's ``ent_coef="auto"``, learned while training) is *averaged*: the default coalition holds the
mean of ``f`` over the hyperparameter's range (:data:`AVERAGED_POINTS` quantile midpoints), i.e.
"an ``ent_coef`` one knows nothing about", and tuning it is choosing one value.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from shaprl_ray.analysis.selection import draw
from shaprl_ray.analysis.surface import ALL_CONTEXTS, Predict, by_context, context_names, orientation, quantile_grid
from shaprl_ray.common import seeded_rng
from shaprl_ray.vocab import SB3_DEFAULTS, Range, python_config

#: How a default enters the games: SB3's own value, its projection into the space, or the space's average.
TREATMENTS = ("sb3", "projected", "averaged")
#: Grid points over the range of a default that is no number (see the module docstring).
AVERAGED_POINTS = 8


@dataclass(frozen=True)
class Default:
    """The value a game starts from for one hyperparameter."""

    hyperparameter: str
    sb3: float | int | str
    """SB3's constructor default."""
    values: tuple[float, ...]
    """The value used, or the values averaged over (``treatment == "averaged"``)."""
    treatment: str
    """One of :data:`TREATMENTS`."""
    note: str = ""
    """Why, where the value is not SB3's own."""


def defaults_of(
    algorithm: str,
    space: Mapping[str, Range],
    sb3: Mapping[str, Mapping[str, float | int | str]] = SB3_DEFAULTS,
    points: int = AVERAGED_POINTS,
) -> dict[str, Default]:
    """SB3's defaults of ``algorithm``'s hyperparameters in ``space``, projected or averaged where
    they lie outside it (see the module docstring)."""
    out = {}
    for name, r in space.items():
        value = sb3[algorithm][name]
        if isinstance(value, str):
            grid = tuple(float(v) for v in quantile_grid(r, points))
            note = f"SB3's {value!r} is learned while training, no fixed value; averaged over {r.describe(3)}"
            out[name] = Default(name, value, grid, "averaged", note)
        elif r.contains(float(value)):
            out[name] = Default(name, value, (float(value),), "sb3")
        else:
            if r.kind == "choice":
                near = min(r.values, key=lambda v: abs(v - float(value)))
            else:
                near = min(max(float(value), r.low), r.high)
            note = f"SB3's {value:g} lies outside {r.describe(3)}; projected to {near:.3g}"
            out[name] = Default(name, value, (float(near),), "projected", note)
    return out


def baseline_frame(defaults: Mapping[str, Default]) -> pd.DataFrame:
    """Every combination of the defaults' values (one row unless a default is averaged)."""
    names = list(defaults)
    rows = list(itertools.product(*(defaults[n].values for n in names)))
    return pd.DataFrame(rows, columns=names)


def _one_row() -> pd.DataFrame:
    # The neutral element of a cross join: one row, no column.
    return pd.DataFrame(index=[0])


def _combinations(base: pd.DataFrame, names: list[str]) -> pd.DataFrame:
    """The distinct combinations of ``names``' defaults in ``base`` (one row, no column, for none)."""
    return base[names].drop_duplicates().reset_index(drop=True) if names else _one_row()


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
) -> list[Tunability]:
    """The tunability game of ``algorithm`` in every context of ``contexts``, then over their mean.

    :param predict: the surrogate (:data:`~shaprl_ray.analysis.surface.Predict`).
    :param space: the hyperparameters and their ranges (Table 1 or the effective space).
    :param defaults: where the games start (:func:`defaults_of`).
    :param contexts: the (task, direction) pairs to predict in.
    :param lower_is_better: the target's orientation.
    :param n_candidates: random-search candidates per coalition (the same draws for every coalition).
    :param seed: seed of the draws.
    :return: one :class:`Tunability` per context, then the mean over them (``context="all"``).
    """
    players = tuple(space)
    n = len(players)
    sign = orientation(lower_is_better)
    sample = draw(space, n_candidates, seeded_rng(seed, "tunability", algorithm))
    base = baseline_frame({p: defaults[p] for p in players})
    names = [*context_names(contexts), ALL_CONTEXTS]

    def predictions(free: list[str], rows: pd.DataFrame) -> np.ndarray:
        # (candidates, baseline rows, contexts + mean): the free hyperparameters from ``rows``, the rest
        # at each combination of their defaults.
        left = rows[free].reset_index(drop=True) if free else _one_row()
        fixed = _combinations(base, [p for p in players if p not in free])
        pred = by_context(predict, left.merge(fixed, how="cross")[list(players)], algorithm, contexts)
        pred = pred.reshape(len(left), len(fixed), len(contexts))
        return np.concatenate([pred, pred.mean(axis=2, keepdims=True)], axis=2)

    default = predictions([], sample).mean(axis=1)[0]  # (contexts + mean,)
    values = np.zeros((1 << n, len(names)))
    source = np.zeros((1 << n, len(names)), int)  # the coalition whose candidate holds the value
    pick: dict[int, tuple[np.ndarray, np.ndarray, pd.DataFrame]] = {}
    for mask in range(1, 1 << n):
        free = [p for i, p in enumerate(players) if mask >> i & 1]
        gain = sign * (default - predictions(free, sample))  # (candidates, baseline rows, contexts + mean)
        mean_gain = gain.mean(axis=1)
        best = mean_gain.argmax(axis=0)
        values[mask] = mean_gain[best, np.arange(len(names))]
        # A default left averaged is completed by its best grid value when this candidate wins.
        fixed = _combinations(base, [p for p in players if p not in free])
        pick[mask] = (best, gain[best, :, np.arange(len(names))].argmax(axis=1), fixed)
        source[mask] = mask
    for mask in sorted(range(1, 1 << n), key=int.bit_count):  # monotone: a member may stay at its default
        for i in range(n):
            sub = mask & ~(1 << i)
            if mask >> i & 1 and sub:
                better = values[sub] > values[mask]
                values[mask] = np.where(better, values[sub], values[mask])
                source[mask] = np.where(better, source[sub], source[mask])
    full = (1 << n) - 1
    out = []
    for k, name in enumerate(names):
        m = int(source[full, k])
        best, completion, fixed = pick[m]
        config = {p: sample[p].iloc[best[k]] for i, p in enumerate(players) if m >> i & 1}
        config |= fixed.iloc[completion[k]].to_dict()
        config = python_config({p: config[p] for p in players})
        game = Game(players, tuple(float(v) for v in values[:, k]))
        out.append(
            Tunability(
                algorithm=algorithm,
                context=name,
                default_prediction=float(default[k]),
                incumbent=config,
                incumbent_prediction=float(default[k] - sign * game.values[-1]),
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
    base = baseline_frame({p: defaults[p] for p in players})
    rows, owner = [], []
    for mask in range(1 << n):
        fixed = _combinations(base, [p for i, p in enumerate(players) if not mask >> i & 1])
        block = fixed.assign(**{p: incumbent[p] for i, p in enumerate(players) if mask >> i & 1})
        rows.append(block[list(players)])
        owner += [mask] * len(block)
    pred = by_context(predict, pd.concat(rows, ignore_index=True), algorithm, contexts).mean(axis=1)
    per_mask = pd.Series(pred).groupby(np.asarray(owner)).mean().to_numpy()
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
