"""The report's figures: PNG and SVG files under ``figures/``, drawn from ``summary.json`` and the saved SHAP values.

Drawn with matplotlib, seaborn and shap's own plots (the beeswarm and the waterfall exist only
there), each saved as a PNG, which the page embeds, and an SVG for papers and print. The
practitioner's sections draw theirs with Plotly instead (:mod:`~shaprl_ray.report.interactive`):
see :mod:`shaprl_ray.report` for why the report keeps both.

The figures are byte-stable: the same summary and SHAP values give the same PNG and SVG bytes.
The module's length is its ten figures', one function each, and :func:`draw`'s list of them with
their alt texts and captions: one concept, the page's static figures.
"""

from __future__ import annotations

import base64
import io
import itertools
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import pandas as pd
from cycler import cycler

from shaprl_ray.analysis.summary import (
    TESTBEDS_FILE,
    ContextCorrelation,
    Selection,
    SideBySideSection,
    Summary,
    SurrogateScore,
    scope_file,
)
from shaprl_ray.report.findings import fmt, hp_value, unit
from shaprl_ray.vocab import ALGORITHMS, HYPERPARAMETERS, ordered_algorithms

# Fixed metadata keeps the SVG and PNG bytes free of dates and versions.
_SVG_META = {"Date": None, "Creator": None}
_PNG_META = {"Software": None}
#: One palette for every figure (Okabe-Ito, safe for colour-blind readers): an algorithm, a
#: direction, and a feature that beats its null, always in the same colour.
PALETTE = ["#0072B2", "#E69F00", "#009E73", "#CC79A7", "#D55E00", "#56B4E9", "#F0E442", "#000000"]
ALGORITHM_COLOURS = dict(zip(ALGORITHMS, PALETTE, strict=False))


def algorithm_colours(algorithms: Iterable[str]) -> dict[str, str]:
    """Each algorithm's colour: the paper's four always their own, a study's own algorithms the
    palette's next colours in :func:`~shaprl_ray.vocab.ordered_algorithms`'s order."""
    ordered = ordered_algorithms(algorithms)
    spare = iter(PALETTE[len(ALGORITHMS) :] * len(ordered))
    return {a: ALGORITHM_COLOURS[a] if a in ALGORITHM_COLOURS else next(spare) for a in ordered}


DIRECTION_COLOURS = {"mj2pb": PALETTE[0], "pb2mj": PALETTE[4]}
SIGNIFICANT, NOT_SIGNIFICANT, NULL_MARK = PALETTE[0], "#c8c8c8", PALETTE[4]


@contextmanager
def _matplotlib() -> Iterator[Any]:
    """pyplot on the Agg backend with byte-stable SVGs, without changing the caller's settings."""
    import matplotlib.pyplot as plt

    backend = matplotlib.get_backend()
    plt.switch_backend("Agg")
    try:
        with matplotlib.rc_context({"svg.hashsalt": "shaprl", "axes.prop_cycle": cycler(color=PALETTE)}):
            yield plt
    finally:
        plt.switch_backend(backend)


@dataclass(frozen=True)
class Figure:
    """One embedded figure: its file stem, PNG bytes, alt text, the one-line reading of it and the
    scores of the surrogate it explains (if any)."""

    name: str
    png: bytes
    alt: str
    caption: str
    scores: SurrogateScore | None

    @property
    def wide(self) -> bool:
        """Wider than 1.8 times its height (from the PNG header): its reading goes below, not beside it."""
        width, height = int.from_bytes(self.png[16:20], "big"), int.from_bytes(self.png[20:24], "big")
        return width > 1.8 * height

    @property
    def data_uri(self) -> str:
        return "data:image/png;base64," + base64.b64encode(self.png).decode()


class _Figures:
    """Saves figures as PNG and SVG under ``figures/`` and keeps them for the page."""

    def __init__(self, out: Path, summary: Summary):
        self.dir = out / "figures"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.summary = summary
        self.made: dict[str, Figure] = {}

    def make(self, name: str, draw: Callable[[], Any], alt: str, caption: str, scope: str | None = None) -> Figure:
        import matplotlib.pyplot as plt

        fig = draw()
        # One tight box for both files: 'tight' lays the figure out again for each save. The SVG gets
        # the PNG's box; Agg's text metrics differ from the SVG renderer's by less than the padding.
        box = fig.get_tightbbox().padded(plt.rcParams["savefig.pad_inches"])
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100, bbox_inches=box, metadata=_PNG_META)
        (self.dir / f"{name}.png").write_bytes(buf.getvalue())
        fig.savefig(self.dir / f"{name}.svg", format="svg", bbox_inches=box, metadata=_SVG_META)
        plt.close(fig)
        scores = self.summary.surrogate(scope) if scope else None
        self.made[name] = Figure(name, buf.getvalue(), alt, caption, scores)
        return self.made[name]


def _load_shap(out: Path, scope: str) -> pd.DataFrame | None:
    path = out / "shap" / f"{scope_file(scope)}.parquet"
    return pd.read_parquet(path) if path.exists() else None


def _matrix(frame: pd.DataFrame) -> tuple[list[str], np.ndarray, np.ndarray]:
    names = [c[5:] for c in frame.columns if c.startswith("shap:")]
    values = frame[[f"shap:{n}" for n in names]].to_numpy(dtype=float)
    data = np.column_stack([_numeric(frame[f"x:{n}"]) for n in names])
    return names, values, data


def _numeric(s: pd.Series) -> np.ndarray:
    # Colour categorical features by their code (the beeswarm colours by value).
    if s.dtype == object or isinstance(s.dtype, pd.StringDtype):
        return pd.Series(pd.factorize(s, sort=True)[0], dtype=float).to_numpy()
    return s.to_numpy(dtype=float)


# --- figures ---------------------------------------------------------------------------------------
def fig_surrogates(summary: Summary) -> Any:
    import matplotlib.pyplot as plt

    s = pd.DataFrame([x.model_dump() for x in summary.surrogates])
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(s)), 3.8))
    x = np.arange(len(s))
    bars = [
        ("cv_r2", "CatBoost"),
        ("context_cv_r2", "context mean"),
        ("rf_same_cv_r2", "RandomForest, same features"),
        ("paper_rf_cv_r2", "the paper's surrogate"),
    ]
    width = 0.8 / len(bars)
    for k, (col, label) in enumerate(bars):
        offset = (k - (len(bars) - 1) / 2) * width
        values = s[col].astype(float)
        if col == "cv_r2":
            low, high = s["cv_r2_low"].astype(float), s["cv_r2_high"].astype(float)
            ax.bar(x + offset, values, width, yerr=np.vstack([values - low, high - values]), capsize=2, label=label)
        else:
            ax.bar(x + offset, values, width, label=label)
    ax.scatter(x, s["r2_ceiling"].astype(float), marker="_", s=400, color="k", label="seed ceiling", zorder=3)
    ax.axhline(0, color="grey", lw=0.8)
    ax.set_xticks(x, s["scope"], rotation=45, ha="right")
    ax.set_xlabel("surrogate (its scope)")
    ax.set_ylabel("cross-validated R² (1: perfect, 0: the mean)")
    ax.legend(fontsize=8, ncol=3, loc="lower center", bbox_to_anchor=(0.5, 1.0))
    return fig


def fig_rankings(summary: Summary, scopes: list[str]) -> Any:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(scopes), figsize=(3.4 * len(scopes), 3.6), squeeze=False)
    for ax, scope in zip(axes[0], scopes, strict=False):
        r = pd.DataFrame([e.model_dump() for e in summary.rankings[scope]]).iloc[::-1]
        err = np.vstack([r["mean_abs_shap"] - r["ci_low"], r["ci_high"] - r["mean_abs_shap"]])
        colours = [SIGNIFICANT if sig else NOT_SIGNIFICANT for sig in r["significant"].fillna(False)]
        ax.barh(r["feature"], r["mean_abs_shap"], xerr=err, color=colours, capsize=2)
        ax.scatter(r["null_mean_abs_shap"].astype(float), r["feature"], marker="|", s=120, color=NULL_MARK, zorder=3)
        ax.set_title(scope)
        ax.set_xlabel(f"mean |SHAP| ({unit(summary)})")
    fig.tight_layout()
    return fig


def fig_beeswarm(frame: pd.DataFrame, title: str, xlim: tuple[float, float], xlabel: str) -> Any:
    import matplotlib.pyplot as plt
    import shap

    names, values, data = _matrix(frame)
    exp = shap.Explanation(
        values=values, base_values=frame["expected_value"].to_numpy(), data=data, feature_names=names
    )
    fig, ax = plt.subplots(figsize=(6.5, 0.45 * len(names) + 1.5))
    np.random.seed(0)  # the beeswarm shuffles its dots with numpy's global generator
    shap.plots.beeswarm(exp, max_display=len(names), ax=ax, show=False, plot_size=None)
    ax.set_xlim(*xlim)
    ax.set_xlabel(xlabel)
    ax.set_title(title)
    return fig


def fig_interactions(summary: Summary, algorithms: list[str]) -> Any:
    import matplotlib.pyplot as plt
    import seaborn as sns

    n = len(algorithms)
    cols = min(n, 2)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.8 * rows), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    for ax, a in zip(axes.ravel(), algorithms, strict=False):
        pairs = pd.DataFrame([p.model_dump() for p in summary.interactions[a].pairs])
        pairs = pairs[pairs["feature_i"].isin(HYPERPARAMETERS) & pairs["feature_j"].isin(HYPERPARAMETERS)]
        hps = [h for h in HYPERPARAMETERS if h in set(pairs["feature_i"]) | set(pairs["feature_j"])]
        m = pd.DataFrame(np.nan, index=hps, columns=hps)
        for p in pairs.itertuples():
            m.loc[p.feature_i, p.feature_j] = m.loc[p.feature_j, p.feature_i] = p.mean
        lim = float(np.nanmax(np.abs(m.to_numpy()))) if m.notna().any().any() else 1.0
        sns.heatmap(
            m,
            ax=ax,
            cmap="RdBu_r",
            center=0,
            vmin=-lim,
            vmax=lim,
            annot=True,
            fmt=".2f",
            cbar_kws={"label": f"mean SHAP interaction ({unit(summary)})"},
        )
        ax.set_title(a)
    fig.tight_layout()
    return fig


def fig_grid(summary: Summary, algorithm: str, label: str) -> Any:
    import matplotlib.pyplot as plt
    import seaborn as sns

    grid = summary.lr_gamma_grid[algorithm]
    lr, g = np.array(grid.learning_rate_edges), np.array(grid.gamma_edges)
    mean = np.array([[np.nan if v is None else v for v in r] for r in grid.mean], dtype=float)
    count = np.array(grid.count)
    index = [f"{a:.2g}-{b:.2g}" for a, b in itertools.pairwise(lr)]
    columns = [f"{a:.3f}-{b:.3f}" for a, b in itertools.pairwise(g)]
    annot = np.array(
        [
            [f"{m:.0f}\nn={n}" if n else "" for m, n in zip(mr, nr, strict=True)]
            for mr, nr in zip(mean, count, strict=True)
        ]
    )
    fig, ax = plt.subplots(figsize=(7, 4.8))
    sns.heatmap(
        pd.DataFrame(mean, index=index, columns=columns),
        annot=annot,
        fmt="",
        annot_kws={"fontsize": 8},
        cmap="RdYlGn_r",
        ax=ax,
        cbar_kws={"label": f"measured {label}"},
    )
    ax.set_xlabel("gamma (log-spaced bins)")
    ax.set_ylabel("learning_rate (log-spaced bins)")
    ax.set_title(f"{algorithm}: measured mean and rows per learning_rate x gamma bin")
    return fig


def dependence_trends(frame: pd.DataFrame, feature: str, degree: int = 2) -> list[float] | None:
    """Polynomial trend of SHAP against the feature (log10 for learning_rate); None if too few points."""
    x, v = frame[f"x:{feature}"].to_numpy(float), frame[f"shap:{feature}"].to_numpy(float)
    ok = np.isfinite(x)
    if ok.sum() <= degree + 1:
        return None
    x = np.log10(x[ok]) if feature == "learning_rate" else x[ok]
    return np.polyfit(x, v[ok], degree).tolist()


def fig_dependence(
    per_context: Mapping[tuple[str, str], pd.DataFrame], tasks: list[str], directions: list[str], units: str
) -> Any:
    import matplotlib.pyplot as plt

    features = ["learning_rate", "gamma"]
    fig, axes = plt.subplots(len(tasks), 2, figsize=(9, 2.6 * len(tasks)), squeeze=False)
    colours = {d: DIRECTION_COLOURS.get(d, PALETTE[k]) for k, d in enumerate(directions)}
    for r, task in enumerate(tasks):
        for c, feature in enumerate(features):
            ax = axes[r, c]
            for d in directions:
                f = per_context.get((task, d))
                if f is None or f"shap:{feature}" not in f:
                    continue
                x, v = f[f"x:{feature}"].to_numpy(float), f[f"shap:{feature}"].to_numpy(float)
                ax.scatter(x, v, s=4, alpha=0.35, color=colours[d], label=d)
                coef = dependence_trends(f, feature)
                if coef is not None:
                    grid = np.linspace(np.nanmin(x), np.nanmax(x), 100)
                    gx = np.log10(grid) if feature == "learning_rate" else grid
                    ax.plot(grid, np.polyval(coef, gx), color=colours[d], lw=2)
            if feature == "learning_rate":
                ax.set_xscale("log")
            ax.axhline(0, color="grey", lw=0.6)
            ax.set_title(f"{task}: {feature}", fontsize=9)
            ax.set_xlabel(f"{feature} (log scale)" if feature == "learning_rate" else f"{feature} (unitless)")
            ax.set_ylabel(f"SHAP value ({units})")
            if r == 0 and c == 0:
                ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def fig_waterfall(sel: Selection, xlabel: str) -> Any:
    import matplotlib.pyplot as plt
    import shap

    # The hyperparameters the selected algorithm lacks carry exactly 0: leave them out.
    names = [n for n in sel.shap if n not in HYPERPARAMETERS or n in sel.config]
    data = [sel.config.get(n, np.nan) for n in names]
    # The labels in the report's digits; the categorical features are averaged over the contexts.
    shown = [
        hp_value(n, sel.config[n]) if n in sel.config else sel.algorithm if n == "algorithm" else "mean" for n in names
    ]
    values = np.array([np.nan if sel.shap[n] is None else sel.shap[n] for n in names], dtype=float)
    exp = shap.Explanation(
        values=values,
        base_values=sel.expected_value,
        data=np.array(data, dtype=float),
        display_data=np.array(shown, dtype=object),
        feature_names=names,
    )
    shap.plots.waterfall(exp, max_display=len(names), show=False)
    fig = plt.gcf()
    fig.axes[0].set_xlabel(xlabel)
    fig.suptitle(f"{sel.scope} surrogate, {sel.goal}: {sel.algorithm} (mean over contexts)", fontsize=9)
    return fig


def fig_sensitivity(pairs: pd.DataFrame, by_context: list[ContextCorrelation]) -> Any:
    import matplotlib.pyplot as plt
    import seaborn as sns

    contexts = sorted(set(zip(pairs["task"], pairs["direction"], strict=True)))
    cols = min(len(contexts), 4)
    rows = int(np.ceil(len(contexts) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 3.0 * rows), squeeze=False)
    for ax in axes.ravel()[len(contexts) :]:
        ax.axis("off")
    stats = {(c.task, c.direction): c for c in by_context}
    for ax, (task, direction) in zip(axes.ravel(), contexts, strict=False):
        g = pairs[(pairs["task"] == task) & (pairs["direction"] == direction)]
        sns.scatterplot(
            data=g,
            x="sensitivity",
            y="gap",
            hue="algorithm",
            hue_order=ordered_algorithms(pairs["algorithm"]),
            palette=algorithm_colours(pairs["algorithm"]),
            ax=ax,
            s=18,
            legend=ax is axes[0, 0],
        )
        c = stats.get((task, direction))
        ax.set_title(f"{task} {direction}\nrho(S,|gap|) = {fmt(c.spearman_abs_gap if c else None)}", fontsize=9)
        ax.set_xlabel("S(θ) (return per unit scale)")
        ax.set_ylabel("gap (return)")
        ax.axhline(0, color="grey", lw=0.6)
    fig.tight_layout()
    return fig


def fig_testbeds(paired: pd.DataFrame, section: SideBySideSection) -> Any:
    """Per pair of arms (:mod:`~shaprl_ray.analysis.testbeds`), each configuration's seed-mean target
    in one arm against the other's, coloured by algorithm; the title gives the paired difference."""
    import matplotlib.pyplot as plt

    pairs = [p for p in section.pairs if p.algorithm == "all"]
    cols = min(len(pairs), 3)
    rows = int(np.ceil(len(pairs) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.ravel()[len(pairs) :]:
        ax.axis("off")
    for ax, pair in zip(axes.ravel(), pairs, strict=False):
        g = paired[(paired["task"] == pair.task) & (paired["arm_a"] == pair.arm_a) & (paired["arm_b"] == pair.arm_b)]
        means = g.groupby(["algorithm", "config_id_a"])[["value_a", "value_b"]].mean().reset_index()
        for algorithm, colour in algorithm_colours(means["algorithm"]).items():
            a = means[means["algorithm"] == algorithm]
            ax.scatter(a["value_b"], a["value_a"], s=22, label=algorithm, color=colour)
        values = pd.concat([means["value_a"], means["value_b"], pd.Series([0.0])])
        lo, hi = float(values.min()), float(values.max())
        ax.plot([lo, hi], [lo, hi], color="grey", lw=0.8, ls="--")
        ax.axhline(0, color="grey", lw=0.6)
        ax.axvline(0, color="grey", lw=0.6)
        ax.set_title(
            f"{pair.task}: {section.target} {pair.arm_a} - {pair.arm_b}\n= {fmt(pair.difference)} "
            f"[{fmt(pair.ci_low)}, {fmt(pair.ci_high)}], p = {fmt(pair.p_sign_flip)}",
            fontsize=8,
        )
        ax.set_xlabel(f"{section.target}, {pair.arm_b} ({pair.change_b})", fontsize=8)
        ax.set_ylabel(f"{section.target}, {pair.arm_a} ({pair.change_a})", fontsize=8)
        if ax is axes[0, 0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def fig_testbed_arms(section: SideBySideSection) -> Any:
    """Per task, each arm's mean target with its 95% bootstrap interval, one line per arm, labelled
    with what its target changes (another environment, or other parameters of the same one)."""
    import matplotlib.pyplot as plt

    arms = sorted(section.arms, key=lambda a: (a.task, a.testbed, a.direction))
    fig, ax = plt.subplots(figsize=(6.4, 0.45 * len(arms) + 1.2))
    ys = np.arange(len(arms))[::-1]
    for y, arm in zip(ys, arms, strict=True):
        colour = PALETTE[0] if arm.change == "environment" else PALETTE[4]
        mean = arm.mean if arm.mean is not None else np.nan
        low = arm.ci_low if arm.ci_low is not None else mean
        high = arm.ci_high if arm.ci_high is not None else mean
        ax.errorbar(mean, y, xerr=[[mean - low], [high - mean]], fmt="o", color=colour)
    ax.set_yticks(ys, [f"{a.task} {a.testbed} {a.direction} ({a.change})" for a in arms], fontsize=8)
    ax.axvline(0, color="grey", lw=0.6)
    ax.set_xlabel(f"mean {section.target} over configurations")
    fig.tight_layout()
    return fig


def draw(summary: Summary, out: Path) -> dict[str, Figure]:
    """Draw every figure the page shows, in the page's order, into ``<out>/figures/``: name -> figure."""
    with _matplotlib():
        return _draw(summary, out).made


def _draw(summary: Summary, out: Path) -> _Figures:
    """Every figure the page shows, in the page's order."""
    figs = _Figures(out, summary)
    target = summary.target
    figs.make(
        "surrogate_scores",
        lambda: fig_surrogates(summary),
        "bar chart of cross-validated R^2 per surrogate",
        "Bars: cross-validated R² per scope (mean over repeats) of CatBoost (whiskers: its 95% interval), the "
        "context mean, a RandomForest on the same features and the paper's own surrogate; the black dash is the "
        "seed ceiling (intraclass correlation).",
    )
    rank_scopes = [s for s in ["pooled", *summary.study.algorithms] if s in summary.rankings]
    if rank_scopes:
        figs.make(
            "rankings",
            lambda: fig_rankings(summary, rank_scopes),
            "mean absolute SHAP per feature with 95% intervals and the permutation null",
            f"Bar length: mean |SHAP| ({unit(summary)}); whiskers: 95% jackknife interval over the cross-validation's "
            "fold models; red tick: the mean of the permutation null. Grey bars are not significant on "
            "held-out configurations (held-out permutation importance, Holm). 'algorithm' is the algorithm's "
            "own effect; a hyperparameter is explained against its own algorithm's rows.",
        )
    algorithms = [a for a in summary.study.algorithms if summary.surrogate(a) is not None]
    frames = {a: f for a in algorithms if (f := _load_shap(out, a)) is not None}
    if frames:
        lo = min(float(np.min(f.filter(like="shap:").to_numpy())) for f in frames.values())
        hi = max(float(np.max(f.filter(like="shap:").to_numpy())) for f in frames.values())
        pad = 0.05 * (hi - lo or 1.0)
        side = "Left" if target.lower_is_better else "Right"
        for a, frame in frames.items():
            figs.make(
                f"beeswarm_{a}",
                partial(fig_beeswarm, frame, a, (lo - pad, hi + pad), f"SHAP value ({unit(summary)})"),
                f"SHAP beeswarm of {a}",
                f"Each dot is one trained policy of {a}; x: its SHAP value (shared axis across algorithms), colour: "
                f"the feature's value. {side} means a better {target.name}.",
                a,
            )
    inter_algs = [a for a in algorithms if a in summary.interactions]
    if inter_algs:
        notes = "; ".join(
            f"{a}: {summary.interactions[a].rows} of {summary.interactions[a].of_rows} rows" for a in inter_algs
        )
        figs.make(
            "interactions",
            lambda: fig_interactions(summary, inter_algs),
            "heatmaps of mean SHAP interaction per hyperparameter pair",
            "Cell: mean SHAP interaction value of a hyperparameter pair; blue lowers the prediction jointly "
            f"({notes}).",
        )
    if "DDPG" in summary.lr_gamma_grid:
        figs.make(
            "grid_DDPG",
            lambda: fig_grid(summary, "DDPG", target.name),
            "measured target per learning rate and gamma bin for DDPG",
            "Cell: measured mean of the target and number of rows over DDPG policies whose learning_rate and gamma "
            "fall in the bin, log-spaced as Table 1 samples them (no model involved).",
        )
    per_context, source = _per_context_shap(summary, out)
    if per_context:
        tasks = sorted({t for t, _ in per_context})
        directions = sorted({d for _, d in per_context})
        figs.make(
            "dependence",
            lambda: fig_dependence(per_context, tasks, directions, unit(summary)),
            "SHAP dependence of learning rate and gamma per task and direction",
            f"Dots: SHAP value of learning_rate (left, log axis) and gamma (right) from {source}; lines: quadratic "
            "trend, one colour per direction.",
        )
    for s in summary.selections:
        figs.make(
            f"waterfall_{scope_file(s.scope)}_{s.goal}",
            partial(fig_waterfall, s, f"predicted {target.name} ({unit(summary)})"),
            f"SHAP waterfall of the {s.goal} configuration of the {s.scope} surrogate",
            "Bars: how each feature moves the prediction from the base value E[f(X)] to this configuration's "
            "prediction.",
            s.scope,
        )
    if summary.testbeds is not None and summary.testbeds.arms:
        section = summary.testbeds
        figs.make(
            "testbed_arms",
            lambda: fig_testbed_arms(section),
            f"mean {target.name} of each testbed and direction with 95% intervals",
            "Dots: each task x testbed x direction's mean over its configurations (each configuration's seed mean "
            "weighing the same); whiskers: 95% percentile bootstrap interval over configurations. Blue: the target "
            "is another environment (an engine or a port); orange: the same environment with other parameters.",
        )
    if summary.testbeds is not None and summary.testbeds.pairs and (out / TESTBEDS_FILE).exists():
        paired, section = pd.read_parquet(out / TESTBEDS_FILE), summary.testbeds
        figs.make(
            "testbeds",
            lambda: fig_testbeds(paired, section),
            f"scatter of each configuration's {target.name} in one testbed against another's",
            "Each dot is one configuration measured in both arms with the same seeds (its seed mean in each; "
            "configurations measured in one only are left out). On the dashed diagonal the two targets change the "
            "same; the title gives the paired difference over configurations with its 95% cluster bootstrap "
            "interval and sign-flip p.",
        )
    if summary.sensitivity is not None and (out / "sensitivity.parquet").exists():
        pairs = pd.read_parquet(out / "sensitivity.parquet")
        by_context = summary.sensitivity.by_context
        figs.make(
            "sensitivity_gap",
            lambda: fig_sensitivity(pairs, by_context),
            "scatter of physics sensitivity against the gap",
            "Each dot is one trained policy: x its S(θ) at the source physics, y its measured gap; titles give "
            "Spearman's rho with |gap|.",
        )
    return figs


def _per_context_shap(summary: Summary, out: Path) -> tuple[dict[tuple[str, str], pd.DataFrame], str]:
    """Each context's SHAP values: from its own surrogate, or the pooled one's restricted to it."""
    per_context: dict[tuple[str, str], pd.DataFrame] = {}
    for s in summary.surrogates:
        if s.scope_type == "task_direction" and (frame := _load_shap(out, s.scope)) is not None:
            task, direction = s.scope.split("/")
            per_context[(task, direction)] = frame
    if per_context:
        return per_context, "its own task x direction surrogate"
    pooled = _load_shap(out, "pooled") if summary.surrogate("pooled") else None
    if pooled is None:
        return {}, ""
    groups = {(str(t), str(d)): g.reset_index(drop=True) for (t, d), g in pooled.groupby(["task", "direction"])}
    return groups, "the pooled surrogate, restricted to that task x direction"
