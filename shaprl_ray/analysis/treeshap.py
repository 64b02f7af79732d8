"""Exact Shapley values of CatBoost's oblivious trees, fast enough to recompute after every refit.

CatBoost's own ``ShapValues`` costs a fixed ~0.1-0.3 s a call whatever the number of rows, and its
interventional mode (``reference_data``) ~0.5 s; the permutation nulls and the fold-model intervals
of the analysis need thousands of them. An oblivious tree of depth ``d`` sends every row to one of
``2^d`` leaves, and the bits of the leaf index are the outcomes of the tree's ``d`` splits, so a
tree's Shapley values depend on a row only through its leaf. They are computed here once per
(tree, leaf) by enumerating the coalitions of the tree's (at most ``d``) features, a linear map
of the coalitions' values the same for every leaf (:func:`_shapley`), then gathered per row: exact,
with no sampling or approximation. ``only`` computes one feature's values, all a null refit needs
(it passes only the trees that split on that feature: :meth:`Trees.using`). Two value functions:

- **path-dependent** (:func:`shap_path_dependent`): ``v(S)`` follows the row on the splits of the
  features in ``S`` and weighs both branches by the training cover elsewhere, walking from the
  root (the tree's last split) to the leaves. It is CatBoost's default ``ShapValues`` and the
  paper's ``shap.TreeExplainer`` value function; ``tests/test_treeshap.py`` checks both against a
  brute-force enumeration to 1e-9.
- **interventional** (:func:`shap_interventional`): ``v(S) = mean_b f(x_S, b_-S)`` over a
  background of rows ``b`` (Janzing et al. 2020), which may differ per explained row: with
  ``groups``, a row is explained against the background rows of its own group (its algorithm), so
  an algorithm-specific hyperparameter is compared with values of its own algorithm only. The
  hyperparameters of a random search are independent by design, so this marginal value function
  is also the conditional one. It equals CatBoost's ``reference_data`` mode (tested).

A split must read one feature (float borders and one-hot categories, which is all a surrogate with
``one_hot_max_size`` above its category counts has); a model with CTR splits is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pandas as pd
from catboost import CatBoostRegressor, Pool

from shaprl_ray.errors import DatasetError


@dataclass(frozen=True)
class Trees:
    """An oblivious-tree ensemble as arrays, every tree padded to the deepest one's depth."""

    n_features: int
    """Features of the model's input (flat indices)."""
    level_feature: np.ndarray
    """(trees, depth) flat feature index of each level's split; -1 for a padding level."""
    values: np.ndarray
    """(trees, 2^depth) leaf values, times the model's scale (padding leaves: 0)."""
    weights: np.ndarray
    """(trees, 2^depth) training weight (cover) of each leaf."""
    bias: float
    """The model's bias: its prediction is bias + the sum of the trees' leaf values."""

    @property
    def depth(self) -> int:
        return int(self.level_feature.shape[1])

    def using(self, feature: int) -> Trees:
        """Only the trees that split on ``feature``: the others give it no credit, in either value
        function, so its Shapley values come out the same at a fraction of the cost (the expected
        value and the other features' values do not)."""
        keep = (self.level_feature == feature).any(axis=1)
        return Trees(self.n_features, self.level_feature[keep], self.values[keep], self.weights[keep], 0.0)


def trees_of(model: CatBoostRegressor, data: Pool) -> Trees:
    """The trees of a fitted CatBoost regressor.

    :param data: rows with the model's features (one is enough): CatBoost names a split's feature
        only with a pool that says which columns are categorical. The splits are read through
        ``_get_tree_splits``, the call behind CatBoost's own ``plot_tree``, at a tenth of the cost of
        a JSON export (the analysis reads the trees of every one of its thousands of refits);
        ``tests/test_treeshap.py`` checks the reading against the JSON export.
    """
    names = {name: i for i, name in enumerate(model.feature_names_)}
    leaf_counts = np.asarray(model.get_tree_leaf_counts(), dtype=np.int64)
    depth = int(leaf_counts.max()).bit_length() - 1
    level_feature = np.full((len(leaf_counts), depth), -1, dtype=np.int64)
    values = np.zeros((len(leaf_counts), 2**depth))
    weights = np.zeros((len(leaf_counts), 2**depth))
    ends = np.cumsum(leaf_counts)
    flat_values, flat_weights = model.get_leaf_values(), model.get_leaf_weights()
    for t, (leaves, end) in enumerate(zip(leaf_counts, ends, strict=True)):
        for level, split in enumerate(model._object._get_tree_splits(t, data)):
            name = split.split(", ")[0]  # "gamma, bin=0.95" or "algorithm, value=SAC"; a CTR: "{algorithm} ..."
            if name not in names:
                raise DatasetError(f"tree {t} splits on {name!r}; exact SHAP here needs one-feature splits")
            level_feature[t, level] = names[name]
        values[t, :leaves] = flat_values[end - leaves : end]
        weights[t, :leaves] = flat_weights[end - leaves : end]
    scale, bias = model.get_scale_and_bias()
    return Trees(len(names), level_feature, values * scale, weights, float(np.ravel(bias)[0]))


def leaf_index(model: CatBoostRegressor, data: Pool) -> np.ndarray:
    """(rows, trees) leaf of every row in every tree (bit ``l`` = the outcome of split ``l``)."""
    return np.asarray(model.calc_leaf_indexes(data, thread_count=1), dtype=np.int64)


def _players(trees: Trees, first: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Each tree's distinct features as players: (trees, depth) flat index (-1: none) and level mask.

    Players are in the order of their first split, except that feature ``first`` (where a tree
    splits on it) is player 0, so that :func:`_shapley` can stop after it.
    """
    level_feature = trees.level_feature
    depth = level_feature.shape[1]
    same = level_feature[:, :, None] == level_feature[:, None, :]  # (trees, level, level)
    opens = (level_feature >= 0) & ~np.tril(same, -1).any(axis=2)  # the feature's first level
    level_mask = (same * (1 << np.arange(depth))).sum(axis=2)  # the levels splitting on each level's feature
    leads = np.zeros_like(opens) if first is None else level_feature == first
    key = np.where(opens, np.where(leads, 0, 1), 2)
    order = np.argsort(key, axis=1, kind="stable")
    is_player = np.take_along_axis(opens, order, axis=1)
    feature = np.where(is_player, np.take_along_axis(level_feature, order, axis=1), -1)
    mask = np.where(is_player, np.take_along_axis(level_mask, order, axis=1), 0)
    return feature, mask


def _game(trees: Trees, only: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Each tree's players (:func:`_players`) and the map from its coalition values to their Shapley
    values (:func:`_shapley`): every player's, or only feature ``only``'s (player 0 where present)."""
    feature, mask = _players(trees, only)
    return feature, _shapley(mask, None if only is None else 1)


def _shapley(mask: np.ndarray, n_out: int | None = None) -> np.ndarray:
    """The linear map from a game over level masks to the Shapley values of its first ``n_out``
    players (default all): ``phi[t, i, p] = sum_M C[t, i, M] * v[t, M, p]``.

    With ``w(s) = s! (n - s - 1)! / n!``, player i's value is ``sum_S w(|S| - 1) v(S)`` over the
    coalitions S that hold it minus ``sum_S w(|S|) v(S)`` over those that do not; a coalition's
    value is that of the union of its players' level masks, so each coalition's weight lands on its
    mask (a null player, mask 0, lands on the same mask either way and gets 0).

    :param mask: (trees, players) level mask of each player (0: a null player).
    :return: C, (trees, n_out, 2^depth masks), for ``np.matmul(C, values)`` with ``values[t, M, p]``.
    """
    n_trees, n_players = mask.shape
    n_out = n_players if n_out is None else n_out
    # _players gives every tree ``depth`` player slots, so the 2^players coalitions are as many as
    # the 2^depth level masks they map onto.
    n_masks = 1 << n_players
    subsets = np.arange(1 << n_players)
    members = (subsets[:, None] >> np.arange(n_players)[None, :]) & 1  # (subsets, players)
    # The level mask of every coalition of players, per tree.
    coalition_mask = np.bitwise_or.reduce(np.where(members[None, :, :] == 1, mask[:, None, :], 0), axis=2)
    size = members.sum(axis=1)
    w = np.array([math.factorial(k) * math.factorial(n_players - k - 1) for k in range(n_players)], float)
    w /= math.factorial(n_players)
    coef = np.where(
        members.T[:n_out] == 1, w[np.clip(size - 1, 0, None)], -w[np.clip(size, None, n_players - 1)]
    )  # (n_out, subsets)
    index = (np.arange(n_trees)[:, None, None] * n_out + np.arange(n_out)[None, :, None]) * n_masks
    index = index + coalition_mask[:, None, :]
    weights = np.broadcast_to(coef[None, :, :], index.shape)
    flat = np.bincount(index.ravel(), weights=weights.ravel(), minlength=n_trees * n_out * n_masks)
    return flat.reshape(n_trees, n_out, n_masks)


def _gather(phi: np.ndarray, feature: np.ndarray, leaves: np.ndarray, n_features: int) -> np.ndarray:
    """Per row, the sum over trees of its leaf's player values, by flat feature: (rows, n_features).

    :param phi: (trees, players, patterns) Shapley values of each tree's players per leaf pattern.
    :param feature: (trees, >= players) flat feature index of each player.
    """
    _, n_players, n_patterns = phi.shape
    feature = feature[:, :n_players]
    flat = phi.reshape(-1)
    out = np.zeros((leaves.shape[0], n_features))
    for f in np.unique(feature[feature >= 0]):
        t, k = np.nonzero(feature == f)  # a feature is one player of a tree at most
        out[:, f] = flat[((t * n_players + k) * n_patterns)[None, :] + leaves[:, t]].sum(axis=1)
    return out


def _node_cover(weights: np.ndarray, node: np.ndarray) -> np.ndarray:
    """(trees, nodes) summed leaf weights of every node, ``node[L]`` naming leaf L's node."""
    n_trees, size = weights.shape
    flat = np.bincount((node[None, :] + size * np.arange(n_trees)[:, None]).ravel(), weights=weights.ravel())
    return np.pad(flat, (0, n_trees * size - len(flat))).reshape(n_trees, size)


def shap_path_dependent(trees: Trees, leaves: np.ndarray, only: int | None = None) -> tuple[np.ndarray, float]:
    """Path-dependent TreeSHAP values of the rows whose leaves are ``leaves``.

    :param leaves: (rows, trees) from :func:`leaf_index`.
    :param only: compute the values of this feature only (the other columns stay 0).
    :return: ((rows, n_features) SHAP values, the expected value) with efficiency: a row's values
        plus the expected value are the model's prediction.
    """
    n_trees, depth = trees.level_feature.shape
    masks = leaf = patterns = np.arange(2**depth)
    # ratio[t, level, L]: cover of L's node below ``level`` over the cover of its node above it,
    # walking from the root (the last level) down; 0 where the node above holds no training rows.
    ratio = np.ones((n_trees, depth, 2**depth))
    for level in range(depth):
        below = leaf >> level  # L's node just below this level (its bits from ``level`` up)
        above = below >> 1
        num = _node_cover(trees.weights, below)[:, below]
        den = _node_cover(trees.weights, above)[:, above]
        ratio[:, level, :] = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    # weight[t, M, L]: product of the ratios over the levels outside M (the branches not followed).
    outside = ((masks[:, None] >> np.arange(depth)[None, :]) & 1) == 0  # (masks, levels)
    weight = np.prod(np.where(outside[None, :, :, None], ratio[:, None, :, :], 1.0), axis=2)
    # v[t, M, p] = sum over the leaves L that agree with pattern p on the levels of M.
    agree = ((leaf[None, None, :] ^ patterns[None, :, None]) & masks[:, None, None]) == 0  # (M, p, L)
    values = np.einsum("tml,mpl->tmp", weight * trees.values[:, None, :], agree.astype(float))
    feature, shapley = _game(trees, only)
    phi = np.matmul(shapley, values)
    expected = trees.bias + float(values[:, 0, 0].sum())
    return _gather(phi, feature, leaves, trees.n_features), expected


@lru_cache(maxsize=8)
def _interventional_index(depth: int) -> tuple[np.ndarray, ...]:
    """Index arrays of :func:`shap_interventional` for trees of ``depth``.

    v(M) at pattern p depends on p only through s = p & M, and on a background leaf q only through
    r = q & ~M: summing over the 3^depth triples (M, s, r) instead of all (M, p, q) is the saving.
    Returns the map q -> (M, r) as a 0/1 matrix, each triple's (M, r) and hybrid leaf s | r, the
    first triple of each (M, s), and each (M, p)'s position among the (M, s).
    """
    size = 2**depth
    m_all, q_all = np.divmod(np.arange(size * size), size)
    to_mr = np.zeros((size, size * size))  # background leaf q -> (M, r = q & ~M)
    to_mr[q_all, m_all * size + (q_all & ~m_all & (size - 1))] = 1.0
    # In (M, s) order, so the terms of one (M, s) are adjacent: np.add.reduceat sums them.
    triples = [(m, s, r) for m in range(size) for s in range(size) for r in range(size) if not (s & ~m or r & m)]
    tm, ts, tr = (np.array(c) for c in zip(*triples, strict=True))
    target = tm * size + ts
    starts = np.flatnonzero(np.r_[True, target[1:] != target[:-1]])
    at_mp = m_all * size + (q_all & m_all)  # (M, p) -> (M, s = p & M)
    # (M, p) -> position of (M, p & M) among the reduced sums
    where = np.searchsorted(target[starts], at_mp)
    return to_mr, tm * size + tr, ts | tr, starts, where


def shap_interventional(
    trees: Trees,
    leaves: np.ndarray,
    background: np.ndarray,
    groups: np.ndarray | None = None,
    background_groups: np.ndarray | None = None,
    background_weights: np.ndarray | None = None,
    only: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Interventional SHAP values against a background, matched by group when ``groups`` is given.

    :param leaves: (rows, trees) leaves of the explained rows.
    :param background: (background rows, trees) leaves of the background rows.
    :param groups: group label of each explained row; a row is explained against the background
        rows with the same label in ``background_groups``. None: one background for all.
    :param background_weights: how many rows each background row stands for (default 1 each): a
        configuration's seeds share one design row, so a background of distinct rows weighted by
        their counts is the full one.
    :param only: compute the values of this feature only (the other columns stay 0).
    :return: ((rows, n_features) SHAP values, (rows,) base value of each row: the mean prediction
        over its background), with efficiency: values plus base value = prediction.
    """
    n_trees, depth = trees.level_feature.shape
    size = 2**depth
    feature, shapley = _game(trees, only)
    if groups is None or background_groups is None:
        groups = np.zeros(len(leaves), dtype=np.int64)
        background_groups = np.zeros(len(background), dtype=np.int64)
    weights = np.ones(len(background)) if background_weights is None else np.asarray(background_weights, float)
    codes, labels = pd.factorize(np.concatenate([groups, background_groups]))
    row_group, ref_group = codes[: len(groups)], codes[len(groups) :]
    to_mr, at_mr, leaf_of, starts, where = _interventional_index(depth)
    leaf_values = trees.values[:, leaf_of]  # (trees, triples): the hybrid leaf of each (M, s, r)
    out = np.zeros((len(leaves), trees.n_features))
    base = np.zeros(len(leaves))
    offset = size * np.arange(n_trees)
    for g in np.unique(row_group):
        rows = np.flatnonzero(row_group == g)
        in_group = ref_group == g
        if not in_group.any():
            raise DatasetError(f"no background rows for group {labels[g]!r}")
        ref, w = background[in_group], weights[in_group]
        # hist[t, q]: share of the background in leaf q of tree t.
        counts = np.bincount((ref + offset).ravel(), weights=np.repeat(w, n_trees), minlength=n_trees * size)
        hist = counts.reshape(n_trees, size) / w.sum()
        by_mr = hist @ to_mr  # (trees, M * size + r): background share with bits r off M
        w_ms = np.add.reduceat(by_mr[:, at_mr] * leaf_values, starts, axis=1)  # (trees, (M, s) pairs)
        values = w_ms[:, where].reshape(n_trees, size, size)  # (trees, M, p)
        phi = np.matmul(shapley, values)
        out[rows] = _gather(phi, feature, leaves[rows], trees.n_features)
        base[rows] = trees.bias + float((hist * trees.values).sum())
    return out, base
