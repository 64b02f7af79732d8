"""The report's learning section: learning curves and the importance over budgets, drawn from
``summary.json``'s ``learning`` (:class:`~shaprl_ray.analysis.summary.LearningSection`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from shaprl_ray.analysis.summary import LearningSection, Summary
from shaprl_ray.report.figures import PALETTE, Figure, _Figures, _matplotlib, algorithm_colours
from shaprl_ray.vocab import HYPERPARAMETERS, ordered_algorithms

#: The curves' panels, left to right: what each row of the figure shows.
QUANTITY_LABELS = {"j_source": "J_source (source engine)", "j_target": "J_target (target engine)", "gap": "gap"}


def curves_frame(learning: LearningSection) -> pd.DataFrame:
    """The learning curves as one table: algorithm, context, budget, quantity, median, q25, q75."""
    return pd.DataFrame([p.model_dump() for p in learning.curves])


def fig_learning_curves(learning: LearningSection) -> Any:
    """Median and interquartile band over configurations of J_source, J_target and the gap against the
    budget: one column per quantity, one row per context, one colour per algorithm."""
    import matplotlib.pyplot as plt

    frame = curves_frame(learning)
    quantities = [q for q in QUANTITY_LABELS if q in set(frame["quantity"])]
    contexts = sorted(set(frame["context"]))
    fig, axes = plt.subplots(
        len(contexts), len(quantities), figsize=(3.6 * len(quantities), 2.6 * len(contexts)), squeeze=False
    )
    for i, context in enumerate(contexts):
        for j, q in enumerate(quantities):
            ax = axes[i][j]
            for algorithm, colour in algorithm_colours(frame["algorithm"]).items():
                part = frame[
                    (frame["context"] == context) & (frame["quantity"] == q) & (frame["algorithm"] == algorithm)
                ]
                if part.empty:
                    continue
                part = part.sort_values("budget")
                ax.plot(part["budget"], part["median"], marker="o", color=colour, label=algorithm)
                ax.fill_between(part["budget"], part["q25"], part["q75"], color=colour, alpha=0.2, linewidth=0)
            if q == "gap":
                ax.axhline(0, color="#888888", linewidth=0.8, linestyle=":")
            ax.set_title(f"{context}: {QUANTITY_LABELS[q]}", fontsize=9)
            ax.set_xlabel("training steps")
            ax.ticklabel_format(axis="x", style="sci", scilimits=(3, 3))
    axes[0][-1].legend(fontsize=8, loc="best")
    fig.tight_layout()
    return fig


def fig_importance_by_budget(learning: LearningSection) -> Any:
    """Each algorithm's hyperparameters' mean |SHAP| against the budget, with 95% jackknife intervals;
    filled markers are significant on held-out configurations (Holm), hollow ones are not."""
    import matplotlib.pyplot as plt

    algorithms = ordered_algorithms({r.scope for r in learning.rankings})
    fig, axes = plt.subplots(1, len(algorithms), figsize=(4.2 * len(algorithms), 3.2), squeeze=False)
    for ax, algorithm in zip(axes[0], algorithms, strict=True):
        rows = sorted((r for r in learning.rankings if r.scope == algorithm), key=lambda r: r.budget)
        ranked = {e.feature for r in rows for e in r.ranking}  # the algorithm's own hyperparameters and context
        for k, h in enumerate(h for h in HYPERPARAMETERS if h in ranked):
            points = [(r.budget, e) for r in rows for e in r.ranking if e.feature == h]
            if not points:
                continue
            budgets = np.array([b for b, _ in points], dtype=float)
            mean = np.array([e.mean_abs_shap or 0.0 for _, e in points])
            low = np.array([e.ci_low if e.ci_low is not None else m for (_, e), m in zip(points, mean, strict=True)])
            high = np.array([e.ci_high if e.ci_high is not None else m for (_, e), m in zip(points, mean, strict=True)])
            colour = PALETTE[k % len(PALETTE)]
            ax.errorbar(budgets, mean, yerr=[mean - low, high - mean], color=colour, capsize=3, label=h)
            significant = np.array([bool(e.significant) for _, e in points])
            ax.scatter(budgets[significant], mean[significant], color=colour, zorder=3)
            ax.scatter(budgets[~significant], mean[~significant], facecolor="white", edgecolor=colour, zorder=3)
        ax.set_title(algorithm, fontsize=10)
        ax.set_xlabel("training steps")
        ax.set_ylabel("mean |SHAP|")
        ax.ticklabel_format(axis="x", style="sci", scilimits=(3, 3))
        ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return fig


def draw_learning(summary: Summary, out: Path) -> dict[str, Figure]:
    """The learning section's figures, into ``<out>/figures/`` (none where the summary has no
    ``learning``): name -> figure."""
    learning = summary.learning
    if learning is None:
        return {}
    with _matplotlib():
        figs = _Figures(out, summary)
        figs.make(
            "learning_curves",
            lambda: fig_learning_curves(learning),
            "learning curves of J_source, J_target and the gap per algorithm and context",
            "Lines: median over configurations (each its seeds' mean) at each budget; bands: the interquartile "
            "range. A gap that grows with training is one the longer budget adds.",
        )
        if learning.rankings:
            figs.make(
                "importance_by_budget",
                lambda: fig_importance_by_budget(learning),
                "mean absolute SHAP of each hyperparameter against the training budget",
                "Points: mean |SHAP| of each hyperparameter in its algorithm's surrogate fitted at that budget; "
                "whiskers: 95% jackknife interval; filled: significant on held-out configurations (Holm), hollow: not.",
            )
        return figs.made
