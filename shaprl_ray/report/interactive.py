"""Interactive figures of the practitioner's sections: Plotly, embedded offline in ``report.html``.

The report stays one self-contained file: Plotly's own bundle (shipped inside the ``plotly`` wheel,
about 4.6 MiB) is inlined once (:func:`plotly_script`), each figure is a ``<div>`` with its data
(:func:`figure_divs`), and one small script (:data:`FILTER_SCRIPT`) wires a section's ``<select>``
filters (algorithm, context, ...) to the traces' ``meta``: a trace is shown when its meta matches
every filter of its section. Hover shows the numbers with their intervals.
:func:`~shaprl_ray.report.page.render_practice` puts them in the page.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import numpy as np

from shaprl_ray.analysis.summary import PracticeSection

#: Shows a trace when its ``meta`` matches every ``<select data-filter=KEY>`` of its section.
FILTER_SCRIPT = """
function shaprlFilter(section) {
  var chosen = {};
  section.querySelectorAll("select[data-filter]").forEach(function (s) { chosen[s.dataset.filter] = s.value; });
  section.querySelectorAll(".js-plotly-plot").forEach(function (plot) {
    var visible = plot.data.map(function (trace) {
      var meta = trace.meta || {};
      return Object.keys(chosen).every(function (k) { return !(k in meta) || meta[k] === chosen[k]; });
    });
    Plotly.restyle(plot, {visible: visible});
  });
}
document.addEventListener("DOMContentLoaded", function () {
  document.querySelectorAll("section[data-filtered]").forEach(function (section) {
    section.querySelectorAll("select[data-filter]").forEach(function (s) {
      s.addEventListener("change", function () { shaprlFilter(section); });
    });
    shaprlFilter(section);
  });
});
"""


def _n(value: float | None, spec: str = ".3g") -> str:
    """``value`` in ``spec``; ``n/a`` where a small study left it undefined (None or NaN)."""
    return "n/a" if value is None or not math.isfinite(value) else format(value, spec)


def plotly_script() -> str:
    """Plotly's JavaScript bundle, from the installed ``plotly`` package (no network)."""
    from plotly.offline import get_plotlyjs

    return get_plotlyjs()


def _html(fig: Any, div_id: str) -> str:
    return fig.to_html(
        full_html=False,
        include_plotlyjs=False,
        div_id=div_id,
        config={"displaylogo": False, "responsive": True},
        default_height="420px",
    )


def _layout(fig: Any, title: str, x: str, y: str, **extra: Any) -> Any:
    fig.update_layout(
        title=title,
        xaxis_title=x,
        yaxis_title=y,
        template="plotly_white",
        margin={"l": 60, "r": 20, "t": 50, "b": 60},
        **extra,
    )
    return fig


def _error(values: Iterable[Any]) -> tuple[list[float], list[float]]:
    """Plotly's asymmetric error bars from :class:`~shaprl_ray.analysis.summary.Estimate`\\ s."""
    plus, minus = [], []
    for e in values:
        plus.append(np.nan if e.high is None else e.high - e.value)
        minus.append(np.nan if e.low is None else e.value - e.low)
    return plus, minus


def fig_tunability(section: PracticeSection) -> Any:
    """Gain of tuning each hyperparameter alone, and all of them, per algorithm and context."""
    import plotly.graph_objects as go

    fig = go.Figure()
    for t in section.tunability:
        names = [*t.single, "all together"]
        estimates = [*t.single.values(), t.gain]
        plus, minus = _error(estimates)
        text = [f"{_n(e.value)} [{_n(e.low)}, {_n(e.high)}]" for e in estimates]
        fig.add_bar(
            x=names,
            y=[e.value for e in estimates],
            error_y={"type": "data", "array": plus, "arrayminus": minus},
            name=f"{t.algorithm} {t.context}",
            meta={"algorithm": t.algorithm, "context": t.context},
            hovertext=text,
            hovertemplate="%{x}: gain %{hovertext}<extra></extra>",
        )
    return _layout(fig, "What tuning buys from SB3's defaults", "tuned (the rest at the defaults)", "gain")


def fig_ablation(section: PracticeSection) -> Any:
    """The greedy ablation path from the defaults to the incumbent."""
    import plotly.graph_objects as go

    fig = go.Figure()
    for a in section.ablation:
        x = ["SB3 defaults", *(f"+ {s.hyperparameter}" for s in a.path)]
        y = [0.0, *(s.gain for s in a.path)]
        text = ["", *(f"{s.hyperparameter} = {_n(s.value)}" for s in a.path)]
        fig.add_scatter(
            x=x,
            y=y,
            mode="lines+markers",
            name=f"{a.algorithm} {a.context}",
            meta={"algorithm": a.algorithm, "context": a.context},
            hovertext=text,
            hovertemplate="%{x}: cumulative gain %{y:.3g}<br>%{hovertext}<extra></extra>",
        )
    return _layout(fig, "Ablation path: switch the most rewarding first", "step", "cumulative gain")


def fig_importance(section: PracticeSection) -> Any:
    """fANOVA total shares, mean |SHAP| and permutation importance, each scaled to sum to 1."""
    import plotly.graph_objects as go

    fig = go.Figure()
    for imp in section.importance:
        for measure, values in imp.measures.items():
            total = sum(max(v or 0.0, 0.0) for v in values.values())
            shares = [max(values[f] or 0.0, 0.0) / total if total > 0 else 0.0 for f in imp.features]
            fig.add_bar(
                x=imp.features,
                y=shares,
                name=measure,
                meta={"algorithm": imp.algorithm},
                hovertemplate=f"{measure}: " + "%{x} %{y:.2f}<extra></extra>",
            )
    return _layout(fig, "Three importances, each as shares", "hyperparameter", "share", barmode="group")


def fig_transfer(section: PracticeSection) -> Any:
    """Cross-context Spearman's rho: context a's surrogate ranking context b's configurations."""
    import plotly.graph_objects as go

    fig = go.Figure()
    for c in section.cross_context:
        fig.add_heatmap(
            z=c.spearman,
            x=c.contexts,
            y=c.contexts,
            zmin=-1,
            zmax=1,
            colorscale="RdBu",
            meta={"algorithm": c.algorithm},
            hovertemplate="surrogate of %{y}<br>ranks %{x}: rho %{z:.2f}<extra></extra>",
        )
    title = "Does a configuration good in one context rank well in another?"
    return _layout(fig, title, "data of", "surrogate of", yaxis_autorange="reversed")


def fig_loto(section: PracticeSection) -> Any:
    """Leave-one-task-out rho per held-out context, beside the in-context surrogate's rho."""
    import plotly.graph_objects as go

    fig = go.Figure()
    for algorithm in dict.fromkeys(x.algorithm for x in section.loto):
        scores = [x for x in section.loto if x.algorithm == algorithm]
        names = [x.context for x in scores]
        fig.add_bar(
            x=names,
            y=[x.spearman for x in scores],
            name="fitted on the other tasks",
            meta={"algorithm": algorithm},
            hovertext=[f"p {_n(x.p)}, top pick beats {_n(x.top_percentile, '.0%')}" for x in scores],
            hovertemplate="%{x}: rho %{y:.2f} (%{hovertext})<extra></extra>",
        )
        fig.add_bar(
            x=names,
            y=[x.reference_spearman for x in scores],
            name="fitted with the task (out of fold)",
            meta={"algorithm": algorithm},
            hovertemplate="%{x}: rho %{y:.2f}<extra></extra>",
        )
    return _layout(fig, "Ranking a task it never saw", "held-out context", "Spearman's rho", barmode="group")


def fig_half_width(section: PracticeSection) -> Any:
    """The conformal intervals' half-width per cell (their coverage is ``shaprl validate``'s to measure)."""
    import plotly.graph_objects as go

    fig = go.Figure()
    for c in section.conformal:
        cells = list(c.half_width)
        fig.add_bar(
            x=cells,
            y=[c.half_width[k] for k in cells],
            name=f"{c.scope} {c.unit}",
            meta={"algorithm": c.scope, "unit": c.unit},
            hovertext=[f"{c.configs.get(k, 0)} configurations" for k in cells],
            hovertemplate="%{x}: half-width %{y:.3g} (%{hovertext})<extra></extra>",
        )
    level = section.conformal[0].level if section.conformal else 0.9
    return _layout(fig, f"How far off: {level:.0%} conformal half-widths", "cell", "half-width (target units)")


def fig_targets(section: PracticeSection) -> Any:
    """Where each target's best configuration stands under every target (percentile)."""
    import plotly.graph_objects as go

    fig = go.Figure()
    for t in section.targets:
        z = [[b.percentile.get(u) for u in t.targets] for b in t.best]
        fig.add_heatmap(
            z=z,
            x=t.targets,
            y=[f"best {b.target}" for b in t.best],
            zmin=0,
            zmax=1,
            colorscale="Viridis",
            meta={"algorithm": t.algorithm},
            hovertemplate="%{y} under %{x}: beats %{z:.0%} of candidates<extra></extra>",
        )
    title = "What the best configuration of one target costs under the others"
    return _layout(fig, title, "under", "configuration", yaxis_autorange="reversed")


FIGURES = {
    "tunability": fig_tunability,
    "ablation": fig_ablation,
    "importance": fig_importance,
    "loto": fig_loto,
    "transfer": fig_transfer,
    "half_width": fig_half_width,
    "targets": fig_targets,
}


def figure_divs(section: PracticeSection) -> dict[str, str]:
    """Every figure of :data:`FIGURES` as a ``<div>`` with its data (id ``practice-fig-<name>``),
    to place in the page that inlines :func:`plotly_script`."""
    return {name: _html(make(section), f"practice-fig-{name}") for name, make in FIGURES.items()}
