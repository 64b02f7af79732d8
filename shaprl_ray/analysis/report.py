"""The report: figures (PNG and SVG) and one self-contained ``report.html`` from an analysis.

The page is the Jinja2 template ``templates/report.html.j2``, fed by the typed summary
(:class:`~shaprl_ray.analysis.summary.Summary`) and the figures drawn here from it and from the
saved SHAP values (``shap/*.parquet``), so ``shaprl report <dir>`` re-renders without refitting.
Every figure is embedded as a base64 PNG with alt text, next to the cross-validated scores of the
surrogate it explains.
"""

from __future__ import annotations

import base64
import io
import itertools
import os
import shlex
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import jinja2
import markupsafe
import matplotlib
import numpy as np
import pandas as pd
from cycler import cycler

from shaprl_ray.analysis.findings import QUESTIONS, findings, fmt, hp_value, interval, trust, unit
from shaprl_ray.analysis.pooling import NOT_A_TWIN, UNKNOWN
from shaprl_ray.analysis.practice import render_practice
from shaprl_ray.analysis.summary import (
    ContextCorrelation,
    Selection,
    Summary,
    SurrogateScore,
    ValidationReport,
    read_summary,
    read_validation,
)
from shaprl_ray.common import TRACKED_LIBRARIES
from shaprl_ray.vocab import ALGORITHMS, HYPERPARAMETERS

# Fixed metadata keeps the SVG and PNG bytes free of dates and versions.
_SVG_META = {"Date": None, "Creator": None}
_PNG_META = {"Software": None}
SENSITIVITY_REPORT = "sensitivity/report.html"
REPORT_FILE = "report.html"
#: One palette for every figure (Okabe-Ito, safe for colour-blind readers): an algorithm, a
#: direction, and a feature that beats its null, always in the same colour.
PALETTE = ["#0072B2", "#E69F00", "#009E73", "#CC79A7", "#D55E00", "#56B4E9", "#F0E442", "#000000"]
ALGORITHM_COLOURS = dict(zip(ALGORITHMS, PALETTE, strict=False))
DIRECTION_COLOURS = {"mj2pb": PALETTE[0], "pb2mj": PALETTE[4]}
SIGNIFICANT, NOT_SIGNIFICANT, NULL_MARK = PALETTE[0], "#c8c8c8", PALETTE[4]


def _scope_file(scope: str) -> str:
    return scope.replace("/", "-")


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
    path = out / "shap" / f"{_scope_file(scope)}.parquet"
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
            hue_order=[a for a in ALGORITHMS if a in set(pairs["algorithm"])],
            palette=ALGORITHM_COLOURS,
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


def fig_testbeds(frame: pd.DataFrame, label: str) -> Any:
    """Per task x direction, each configuration measured in both testbeds: its seed-mean target in
    the paper's testbed (x) against the twin's (y), from the pooled surrogate's rows."""
    import matplotlib.pyplot as plt

    hps = [c for c in frame.columns if c.startswith("x:") and c[2:] in HYPERPARAMETERS]
    key = ["algorithm", "task", "direction", *hps]
    means = (
        frame.assign(**{h: frame[h].round(12) for h in hps})  # one configuration, one key
        .groupby([*key, "x:testbed"], dropna=False)["target"]
        .mean()
        .unstack("x:testbed")
        .dropna(subset=["pybullet-gym", "twin"])
        .reset_index()
    )
    contexts = sorted(set(zip(frame["task"], frame["direction"], strict=True)))
    cols = min(len(contexts), 4)
    rows = int(np.ceil(len(contexts) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 3.2 * rows), squeeze=False)
    for ax in axes.ravel()[len(contexts) :]:
        ax.axis("off")
    for ax, (task, direction) in zip(axes.ravel(), contexts, strict=False):
        g = means[(means["task"] == task) & (means["direction"] == direction)]
        for algorithm in [a for a in ALGORITHMS if a in set(g["algorithm"])]:
            a = g[g["algorithm"] == algorithm]
            ax.scatter(a["pybullet-gym"], a["twin"], s=22, label=algorithm, color=ALGORITHM_COLOURS[algorithm])
        values = pd.concat([g["pybullet-gym"], g["twin"], pd.Series([0.0])])
        lo, hi = float(values.min()), float(values.max())
        ax.plot([lo, hi], [lo, hi], color="grey", lw=0.8, ls="--")
        ax.axhline(0, color="grey", lw=0.6)
        ax.axvline(0, color="grey", lw=0.6)
        ax.set_title(f"{task} {direction} ({len(g)} configurations)", fontsize=9)
        ax.set_xlabel(f"{label}, paper's testbed")
        ax.set_ylabel(f"{label}, twin")
        if len(g) and ax is axes[0, 0]:
            ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


# --- words ------------------------------------------------------------------------------------------
NOT_RECORDED = "not recorded"


def _join(values: list[Any]) -> str:
    return ", ".join(fmt(v) for v in values) if values else NOT_RECORDED


def describe_testbed(summary: Summary) -> tuple[str, str]:
    """The testbed and the twin's physics version, in words (from the pooled ``twin_version`` labels:
    ``n/a`` for rows of the paper's testbed, ``unknown`` for twin rows that do not record one)."""
    labels = summary.study.versions.get("twin_version", [])
    twins = [v for v in labels if v != NOT_A_TWIN]
    version = ", ".join(NOT_RECORDED if v == UNKNOWN else v for v in twins) or "none (no twin rows)"
    if twins and NOT_A_TWIN in labels:
        return "both, pooled with the testbed as a feature: twin and pybullet-gym", version
    if twins:
        return "twin (PyBullet twins of the MuJoCo v5 tasks)", version
    if labels:
        return "pybullet-gym (the paper's PyBullet environments)", "none (this testbed uses no twin)"
    return NOT_RECORDED, NOT_RECORDED


#: Where a twin version's measured fidelity is: the datasheet page and the command that measures it.
TWIN_DATASHEET = "its datasheet: docs/twins.md of shaprl-ray, or `shaprl twins` to measure it again"


def provenance_rows(summary: Summary) -> list[tuple[str, str]]:
    """What was run, how and when, as (item, value) rows in words."""
    study = summary.study
    testbed, twin = describe_testbed(summary)
    command = shlex.join(summary.provenance.command) if summary.provenance.command else NOT_RECORDED
    return [
        ("Study", _join(study.studies)),
        ("Dataset", summary.dataset),
        ("Row provenance", _join(study.provenance)),
        ("Testbed", testbed),
        ("Twin physics version", twin if twin.startswith("none") else f"{twin} ({TWIN_DATASHEET})"),
        ("Algorithms", _join(study.algorithms)),
        ("Tasks × directions", f"{_join(study.tasks)} × {_join(study.directions)}"),
        ("Rows (trained policies)", str(study.n_rows)),
        ("Configurations", str(study.n_configs)),
        ("Seeds per configuration (mean)", fmt(study.seeds_per_config)),
        ("Training budget (environment steps)", _join(study.train_steps)),
        ("Evaluation episodes per policy", _join(study.eval_episodes)),
        ("Analysed by shaprl-ray", summary.provenance.shaprl_version or NOT_RECORDED),
        ("Command", command),
        ("When", summary.provenance.created),
    ]


def library_rows(summary: Summary) -> list[tuple[str, str]]:
    """The library versions the rows record, per library (``not recorded`` where none does: imported rows)."""
    return [(dist, _join(summary.study.versions.get(column, []))) for column, dist in TRACKED_LIBRARIES.items()]


def config_words(config: Mapping[str, float | int]) -> str:
    """A configuration as ``name value`` pairs in the report's digits, Table 1's order (a no-break
    space inside a pair: a narrow column wraps between the pairs, never inside one)."""
    order = [h for h in HYPERPARAMETERS if h in config] + [h for h in config if h not in HYPERPARAMETERS]
    return ", ".join(f"{h}\u00a0{hp_value(h, config[h])}" for h in order)


def rank(value: float | None) -> str:
    """A rank or a rank interval's end: whole where it is whole."""
    return fmt(int(value)) if value is not None and float(value).is_integer() else fmt(value)


def breakable(scope: str) -> markupsafe.Markup:
    """A scope's name that may wrap after its slash (``InvertedPendulum/mj2pb`` in a narrow column)."""
    return markupsafe.Markup("/<wbr>").join(scope.split("/"))


def _mean(values: list[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return sum(known) / len(known) if known else None


def _environment() -> jinja2.Environment:
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("shaprl_ray.analysis", "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters.update(
        fmt=fmt,
        interval=interval,
        hp_value=hp_value,
        rank=rank,
        scope_file=_scope_file,
        config_words=config_words,
        breakable=breakable,
        mean=_mean,
    )
    return env


# --- the page ---------------------------------------------------------------------------------------
def sections(
    summary: Summary, figures: Mapping[str, Figure], has_sensitivity: bool, practice_html: str
) -> list[tuple[str, str]]:
    """The page's sections, (id, title), in its order: the table of contents."""
    out = [
        ("findings", "Findings"),
        ("trust", "Can the surrogates be trusted?"),
        ("main-impacts", "Pattern 1: main impacts"),
        ("interactions", "Pattern 2: interactions"),
        ("task-direction", "Pattern 3: task and direction dependence"),
        ("selection", "Pattern 4: best and worst configuration"),
    ]
    if "testbeds" in figures:
        out.append(("testbeds", "Testbeds side by side"))
    if has_sensitivity:
        out.append(("sensitivity", "Physics sensitivity S(θ)"))
    if practice_html:
        out.append(("practice", "In practice"))
    out += [("provenance", "What was run"), ("methods", "Methods"), ("left-out", "Left out")]
    return out


def failure_table(summary: Summary) -> tuple[list[str], list[tuple[str, list[str]]]]:
    """Failed trials as one row per algorithm and one column per learning-rate bin: the bins' names
    and, per algorithm, ``failed of trials`` per bin."""
    bins = sorted({(f.learning_rate_low, f.learning_rate_high) for f in summary.failures})
    cells = {(f.algorithm, f.learning_rate_low, f.learning_rate_high): f for f in summary.failures}
    algorithms = [a for a in ALGORITHMS if any(f.algorithm == a for f in summary.failures)]
    rows = []
    for a in algorithms:
        row = []
        for low, high in bins:
            f = cells.get((a, low, high))
            row.append(f"{f.failed} of {f.trials}" if f else "")
        rows.append((a, row))
    return [f"{fmt(low)} to {fmt(high)}" for low, high in bins], rows


def data_files(out: Path) -> list[str]:
    """The Parquet files of the analysis folder, relative to it (the page links them)."""
    found = [*out.glob("*.parquet"), *(out / "shap").glob("*.parquet")]
    return sorted(p.relative_to(out).as_posix() for p in found)


def render_report(
    summary: Summary,
    out: str | os.PathLike,
    *,
    practice_html: str | None = None,
    validation: ValidationReport | None = None,
) -> list[str]:
    """Draw the figures and write ``<out>/report.html`` from ``summary`` and ``<out>/shap/``.

    :param practice_html: an HTML fragment for the practice section (trusted markup; none if empty);
        by default the one :func:`~shaprl_ray.analysis.practice.render_practice` makes of ``summary``
    :param validation: ``shaprl validate``'s report on the selections, for their measured values
    :return: the figure names (each saved as ``figures/<name>.png`` and ``.svg``)
    """
    out = Path(out)
    if practice_html is None:
        practice_html = render_practice(summary, out)  # "" when the analysis ran no practice stage
    with _matplotlib():
        figures = _draw(summary, out)
    has_sensitivity = summary.sensitivity is not None and (out / "sensitivity.parquet").exists()
    alpha = summary.options.alpha
    failure_bins, failure_rows = failure_table(summary)
    page = (
        _environment()
        .get_template("report.html.j2")
        .render(
            summary=summary,
            target=summary.target,
            units=unit(summary),
            figures=figures.made,
            findings=findings(summary, validation),
            questions=QUESTIONS,
            trust={s.scope: trust(s, alpha) for s in summary.surrogates},
            sensitivity_trust={
                s.scope: trust(s, alpha) for s in (summary.sensitivity.surrogates if summary.sensitivity else [])
            },
            sections=sections(summary, figures.made, has_sensitivity, practice_html),
            provenance=provenance_rows(summary),
            libraries=library_rows(summary),
            data_files=data_files(out),
            failure_bins=failure_bins,
            failure_rows=failure_rows,
            validated=validation is not None,
            rank_scopes=[s for s in ["pooled", *ALGORITHMS] if s in summary.rankings],
            hyperparameters=HYPERPARAMETERS,
            algorithms=list(ALGORITHMS),
            sensitivity_report=SENSITIVITY_REPORT,
            has_sensitivity=has_sensitivity,
            practice_html=practice_html,
        )
    )
    (out / REPORT_FILE).write_text(page)
    return sorted(figures.made)


def rerender(
    analysis_dir: str | os.PathLike, validation: str | os.PathLike | None = None, practice_html: str | None = None
) -> Path:
    """Render the report of an analysis folder again from its ``summary.json`` (``shaprl report``).

    :param validation: a ``shaprl validate`` output folder, for the selections' measured values
    :param practice_html: the practice section's HTML fragment (none if empty; default: from the summary)
    """
    report = read_validation(validation) if validation is not None else None
    render_report(read_summary(analysis_dir), analysis_dir, practice_html=practice_html, validation=report)
    return Path(analysis_dir) / REPORT_FILE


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
    rank_scopes = [s for s in ["pooled", *ALGORITHMS] if s in summary.rankings]
    if rank_scopes:
        figs.make(
            "rankings",
            lambda: fig_rankings(summary, rank_scopes),
            "mean absolute SHAP per feature with 95% intervals and the permutation null",
            f"Bar length: mean |SHAP| ({unit(summary)}); whiskers: 95% jackknife interval over the cross-validation's "
            "fold models; red tick: the mean of the permutation null. Grey bars are not significant against it "
            "(Holm). 'algorithm' is the algorithm's own effect; a hyperparameter is explained against its own "
            "algorithm's rows.",
        )
    algorithms = [a for a in ALGORITHMS if summary.surrogate(a) is not None]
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
            f"waterfall_{_scope_file(s.scope)}_{s.goal}",
            partial(fig_waterfall, s, f"predicted {target.name} ({unit(summary)})"),
            f"SHAP waterfall of the {s.goal} configuration of the {s.scope} surrogate",
            "Bars: how each feature moves the prediction from the base value E[f(X)] to this configuration's "
            "prediction.",
            s.scope,
        )
    pooled = _load_shap(out, "pooled") if summary.surrogate("pooled") else None
    if pooled is not None and "x:testbed" in pooled and pooled["x:testbed"].nunique() > 1:
        figs.make(
            "testbeds",
            lambda: fig_testbeds(pooled, target.name),
            "scatter of each configuration's target in the paper's testbed against the twin's",
            "Each dot is one configuration measured in both testbeds (its seed mean in each; configurations "
            "measured in one testbed only are left out). On the dashed diagonal the testbed changes nothing; a "
            "dot near the horizontal axis far from the vertical one is a gap of the paper's testbed that the "
            "twin, which holds the task fixed, does not have: its task port, not the engine.",
            "pooled",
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
