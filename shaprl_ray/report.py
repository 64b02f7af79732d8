"""The report: figures (PNG and SVG) and one self-contained ``report.html`` from an analysis folder.

Everything is drawn from the analysis's saved artefacts (``summary.json`` and ``shap/*.parquet``),
so ``shaprl report <dir>`` re-renders without refitting. Every figure is embedded in the HTML as a
base64 PNG with alt text, next to the cross-validated scores of the surrogate it explains.
"""

from __future__ import annotations

import base64
import html
import io
import json
import os
from pathlib import Path
from typing import Any, Callable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402

from shaprl_ray.dataset import ALGORITHMS, HYPERPARAMETERS  # noqa: E402

# Fixed metadata keeps the SVG and PNG bytes free of dates and versions.
_SVG_META = {"Date": None, "Creator": None}
_PNG_META = {"Software": None}
plt.rcParams["svg.hashsalt"] = "shaprl"
SENS_LINK = "sensitivity/report.html"


def _scope_file(scope: str) -> str:
    return scope.replace("/", "-")


class _Figures:
    """Saves figures as PNG and SVG under ``figures/`` and keeps their PNG bytes for embedding."""

    def __init__(self, out: Path):
        self.dir = out / "figures"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.png: dict[str, bytes] = {}

    def save(self, fig: plt.Figure, name: str) -> str:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100, bbox_inches="tight", metadata=_PNG_META)
        self.png[name] = buf.getvalue()
        (self.dir / f"{name}.png").write_bytes(self.png[name])
        fig.savefig(self.dir / f"{name}.svg", format="svg", bbox_inches="tight", metadata=_SVG_META)
        plt.close(fig)
        return name

    def img(self, name: str, alt: str) -> str:
        data = base64.b64encode(self.png[name]).decode()
        return f'<img src="data:image/png;base64,{data}" alt="{html.escape(alt)}">'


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
def fig_surrogates(summary: dict[str, Any]) -> plt.Figure:
    s = pd.DataFrame(summary["surrogates"])
    fig, ax = plt.subplots(figsize=(max(6, 0.8 * len(s)), 3.6))
    x = np.arange(len(s))
    for k, (col, label) in enumerate(
        [("cv_r2", "CatBoost"), ("rf_cv_r2", "paper's RandomForest"), ("constant_cv_r2", "constant")]
    ):
        ax.bar(x + (k - 1) * 0.27, s[col], 0.27, label=label)
    ax.scatter(x, s["r2_ceiling"], marker="_", s=400, color="k", label="seed ceiling", zorder=3)
    ax.axhline(0, color="grey", lw=0.8)
    ax.set_xticks(x, s["scope"], rotation=45, ha="right")
    ax.set_ylabel("cross-validated R^2")
    ax.legend(fontsize=8, ncol=4, loc="lower center", bbox_to_anchor=(0.5, 1.0))
    return fig


def fig_rankings(summary: dict[str, Any], scopes: list[str]) -> plt.Figure:
    fig, axes = plt.subplots(1, len(scopes), figsize=(3.4 * len(scopes), 3.4), squeeze=False)
    for ax, scope in zip(axes[0], scopes):
        r = pd.DataFrame(summary["rankings"][scope]).iloc[::-1]
        err = np.vstack([r["mean_abs_shap"] - r["ci_low"], r["ci_high"] - r["mean_abs_shap"]])
        ax.barh(r["feature"], r["mean_abs_shap"], xerr=err, color="#4c72b0", capsize=2)
        ax.set_title(scope)
        ax.set_xlabel("mean |SHAP|")
    fig.tight_layout()
    return fig


def fig_beeswarm(frame: pd.DataFrame, title: str, xlim: tuple[float, float]) -> plt.Figure:
    import shap

    names, values, data = _matrix(frame)
    exp = shap.Explanation(
        values=values, base_values=frame["expected_value"].to_numpy(), data=data, feature_names=names
    )
    fig, ax = plt.subplots(figsize=(6.5, 0.45 * len(names) + 1.5))
    np.random.seed(0)  # the beeswarm shuffles its dots with numpy's global generator
    shap.plots.beeswarm(exp, max_display=len(names), ax=ax, show=False, plot_size=None)
    ax.set_xlim(*xlim)
    ax.set_title(title)
    return fig


def fig_interactions(summary: dict[str, Any], algorithms: list[str]) -> plt.Figure:
    n = len(algorithms)
    cols = min(n, 2)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.8 * rows), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    for ax, a in zip(axes.ravel(), algorithms):
        pairs = pd.DataFrame(summary["interactions"][a]["pairs"])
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
            cbar_kws={"label": "mean SHAP interaction"},
        )
        ax.set_title(a)
    fig.tight_layout()
    return fig


def fig_grid(grid: dict[str, Any], algorithm: str, label: str) -> plt.Figure:
    lr, g = np.array(grid["learning_rate_edges"]), np.array(grid["gamma_edges"])
    mean = np.array([[np.nan if v is None else v for v in r] for r in grid["mean"]], dtype=float)
    index = [f"{a:.4f}-{b:.4f}" for a, b in zip(lr[:-1], lr[1:])]
    columns = [f"{a:.3f}-{b:.3f}" for a, b in zip(g[:-1], g[1:])]
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    sns.heatmap(
        pd.DataFrame(mean, index=index, columns=columns),
        annot=True,
        fmt=".1f",
        cmap="RdYlGn_r",
        ax=ax,
        cbar_kws={"label": f"measured {label}"},
    )
    ax.set_xlabel("gamma")
    ax.set_ylabel("learning_rate")
    ax.set_title(f"{algorithm}: measured mean per learning_rate x gamma bin")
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
    per_context: dict[tuple[str, str], pd.DataFrame], tasks: list[str], directions: list[str]
) -> plt.Figure:
    features = ["learning_rate", "gamma"]
    fig, axes = plt.subplots(len(tasks), 2, figsize=(9, 2.6 * len(tasks)), squeeze=False)
    colours = dict(zip(directions, ["#1f77b4", "#d62728"]))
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
            ax.set_ylabel("SHAP")
            if r == 0 and c == 0:
                ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def fig_waterfall(sel: dict[str, Any]) -> plt.Figure:
    import shap

    names = list(sel["shap"])
    data = [sel["config"].get(n, np.nan) if n in sel["config"] else np.nan for n in names]
    exp = shap.Explanation(
        values=np.array([sel["shap"][n] for n in names]),
        base_values=sel["expected_value"],
        data=np.array(data, dtype=float),
        feature_names=names,
    )
    shap.plots.waterfall(exp, max_display=len(names), show=False)
    fig = plt.gcf()
    fig.suptitle(f"{sel['scope']} surrogate, {sel['kind']}: {sel['algorithm']} (mean over contexts)", fontsize=9)
    return fig


def fig_sensitivity(pairs: pd.DataFrame, by_context: list[dict[str, Any]]) -> plt.Figure:
    contexts = sorted({(t, d) for t, d in zip(pairs["task"], pairs["direction"])})
    cols = min(len(contexts), 4)
    rows = int(np.ceil(len(contexts) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 3.0 * rows), squeeze=False)
    for ax in axes.ravel()[len(contexts) :]:
        ax.axis("off")
    stats = {(c["task"], c["direction"]): c for c in by_context}
    for ax, (task, direction) in zip(axes.ravel(), contexts):
        g = pairs[(pairs["task"] == task) & (pairs["direction"] == direction)]
        sns.scatterplot(
            data=g,
            x="sensitivity",
            y="gap",
            hue="algorithm",
            hue_order=[a for a in ALGORITHMS if a in set(pairs["algorithm"])],
            ax=ax,
            s=18,
            legend=ax is axes[0, 0],
        )
        c = stats.get((task, direction), {})
        ax.set_title(f"{task} {direction}\nrho(S,|gap|) = {_fmt(c.get('spearman_abs_gap'))}", fontsize=9)
        ax.set_xlabel("S(theta)")
        ax.axhline(0, color="grey", lw=0.6)
    fig.tight_layout()
    return fig


# --- HTML --------------------------------------------------------------------------------------------
def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v)
    return html.escape(str(v))


def _table(rows: list[dict[str, Any]], columns: list[str], table_id: str | None = None) -> str:
    head = "".join(f"<th>{html.escape(c)}</th>" for c in columns)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(r.get(c, ''))}</td>" for c in columns) + "</tr>" for r in rows)
    ident = f' id="{table_id}"' if table_id else ""
    return f"<table{ident}><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def verdict(s: dict[str, Any]) -> str:
    """One line on whether to believe a surrogate's SHAP values."""
    if not s["informative"]:
        return (
            f"NOT TRUSTED: predicts no better than a constant or the held-out mean (CV R^2 {s['cv_r2']:.3f}, "
            f"constant {s['constant_cv_r2']:.3f}); its SHAP values explain noise"
        )
    better = "better than" if s["cv_r2"] > s["rf_cv_r2"] else "no better than"
    return f"informative: CV R^2 {s['cv_r2']:.3f}, {better} the paper's RandomForest ({s['rf_cv_r2']:.3f})"


def _ceiling(s: dict[str, Any]) -> str:
    value = s.get("r2_ceiling")
    return "unknown (one seed per configuration)" if value is None else f"{value:.3f}"


def _scores_line(s: dict[str, Any] | None) -> str:
    if s is None:
        return ""
    cls = "ok" if s["informative"] else "warn"
    return (
        f'<p class="{cls}">Surrogate <b>{html.escape(s["scope"])}</b> ({s["n_rows"]} rows): CV R² {s["cv_r2"]:.3f}, '
        f"MAE {s['cv_mae']:.4g}; RandomForest R² {s['rf_cv_r2']:.3f}; constant R² {s['constant_cv_r2']:.3f}; "
        f"seed ceiling {_ceiling(s)}. {html.escape(verdict(s))}.</p>"
    )


_CSS = """body{font-family:sans-serif;max-width:1100px;margin:auto;padding:1em;color:#222}
table{border-collapse:collapse;margin:0.5em 0;font-size:0.85em}td,th{border:1px solid #ccc;padding:2px 6px}
th{background:#eee}img{max-width:100%}.warn{color:#a00;font-weight:bold}.ok{color:#064}
figure{margin:1em 0;border-top:1px solid #ddd}figcaption{font-size:0.9em;color:#444}"""


def render_report(out: str | os.PathLike) -> dict[str, Any]:
    """Draw the figures and write ``<out>/report.html`` from ``<out>/summary.json`` and ``<out>/shap/``.

    Returns ``{"figures": [names]}`` (each saved as ``figures/<name>.png`` and ``.svg``).
    """
    out = Path(out)
    summary = json.loads((out / "summary.json").read_text())
    figs = _Figures(out)
    by_scope = {s["scope"]: s for s in summary["surrogates"]}
    target = summary["target"]
    study = summary["study"]
    parts: list[str] = []

    def figure(name: str, make: Callable[[], plt.Figure], alt: str, how: str, scope: str | None = None) -> None:
        figs.save(make(), name)
        parts.append(
            f"<figure>{figs.img(name, alt)}<figcaption>{html.escape(how)}</figcaption>"
            f"{_scores_line(by_scope.get(scope)) if scope else ''}</figure>"
        )

    parts.append(
        f"<h1>SHAP analysis of {html.escape(', '.join(study['studies']))}: {html.escape(target['label'])}</h1>"
    )
    parts.append("<h2>1. What was run</h2>")
    parts.append(
        _table(
            [{"item": k, "value": v if not isinstance(v, dict) else json.dumps(v)} for k, v in study.items()],
            ["item", "value"],
            "study",
        )
    )
    opts = summary["options"]
    parts.append(
        f"<p>Target: <b>{html.escape(target['name'])}</b> ({'lower' if target['lower_is_better'] else 'higher'} is better). "
        f"Seed {opts['seed']}, {opts['folds']}-fold cross-validation grouped by configuration, "
        f"{opts['n_boot']} bootstrap replicates over configurations.</p>"
    )

    parts.append("<h2>2. Can the surrogates be trusted?</h2>")
    rows = [{**s, "verdict": verdict(s)} for s in summary["surrogates"]]
    parts.append(
        _table(
            rows,
            [
                "scope",
                "target",
                "n_rows",
                "n_configs",
                "cv_r2",
                "cv_mae",
                "rf_cv_r2",
                "rf_cv_mae",
                "constant_cv_r2",
                "seed_variance_fraction",
                "r2_ceiling",
                "verdict",
            ],
            "surrogate-scores",
        )
    )
    bad = [s["scope"] for s in summary["surrogates"] if not s["informative"]]
    parts.append(
        f'<p class="warn">{len(bad)} surrogate(s) predict no better than a constant or the held-out mean: {html.escape(", ".join(bad))}. '
        "Their SHAP values explain noise; do not act on them.</p>"
        if bad
        else '<p class="ok">Every surrogate predicts clearly better than a constant.</p>'
    )
    parts.append(
        "<p>The seed ceiling is 1 minus the share of the target's variance between seeds of one configuration: "
        "no model of the configuration can exceed it.</p>"
    )
    figure(
        "surrogate_scores",
        lambda: fig_surrogates(summary),
        "bar chart of cross-validated R^2 per surrogate",
        "Bars: cross-validated R² of CatBoost, the paper's RandomForest and a constant per scope; the black dash is the seed ceiling.",
    )

    rank_scopes = [s for s in ["pooled", *ALGORITHMS] if s in summary["rankings"]]
    parts.append("<h2>3. Rankings with bootstrap intervals</h2>")
    for scope in rank_scopes:
        parts.append(
            f"<h3>{html.escape(scope)}</h3>"
            + _table(
                summary["rankings"][scope],
                ["feature", "mean_abs_shap", "ci_low", "ci_high", "rank", "rank_ci_low", "rank_ci_high"],
                f"ranking-{_scope_file(scope)}",
            )
            + _scores_line(by_scope.get(scope))
        )
    if rank_scopes:
        figure(
            "rankings",
            lambda: fig_rankings(summary, rank_scopes),
            "mean absolute SHAP per feature with 95% intervals",
            "Bar length: mean |SHAP| (target units); whiskers: 95% bootstrap interval over configurations. "
            "'algorithm+absent' is the algorithm together with the hyperparameters it lacks.",
        )

    algorithms = [a for a in ALGORITHMS if a in by_scope]
    frames = {a: _load_shap(out, a) for a in algorithms}
    parts.append("<h2>4. Pattern 1: main impacts</h2>")
    if algorithms:
        lo = min(float(np.min(f.filter(like="shap:").to_numpy())) for f in frames.values())
        hi = max(float(np.max(f.filter(like="shap:").to_numpy())) for f in frames.values())
        pad = 0.05 * (hi - lo or 1.0)
        for a in algorithms:
            figure(
                f"beeswarm_{a}",
                lambda a=a: fig_beeswarm(frames[a], a, (lo - pad, hi + pad)),
                f"SHAP beeswarm of {a}",
                f"Each dot is one trained policy of {a}; x: its SHAP value (shared axis across algorithms), colour: the "
                f"feature's value. {'Left' if target['lower_is_better'] else 'Right'} means a better {target['name']}.",
                a,
            )
    parts.append("<h2>5. Pattern 2: interactions</h2>")
    inter_algs = [a for a in algorithms if a in summary["interactions"]]
    if inter_algs:
        notes = "; ".join(
            f"{a}: {summary['interactions'][a]['rows']} of {summary['interactions'][a]['of_rows']} rows"
            for a in inter_algs
        )
        figure(
            "interactions",
            lambda: fig_interactions(summary, inter_algs),
            "heatmaps of mean SHAP interaction per hyperparameter pair",
            f"Cell: mean SHAP interaction value of a hyperparameter pair; blue lowers the prediction jointly ({notes}).",
        )
        for a in inter_algs:
            parts.append(_scores_line(by_scope.get(a)))
    if "DDPG" in summary["lr_gamma_grid"]:
        figure(
            "grid_DDPG",
            lambda: fig_grid(summary["lr_gamma_grid"]["DDPG"], "DDPG", target["name"]),
            "measured target per learning rate and gamma bin for DDPG",
            "Cell: measured mean of the target over DDPG policies whose learning_rate and gamma fall in the bin (no model involved).",
        )

    parts.append("<h2>6. Pattern 3: task and direction</h2>")
    per_context = {}
    for s in summary["surrogates"]:
        if s["kind"] == "task_direction":
            task, direction = s["scope"].split("/")
            per_context[(task, direction)] = _load_shap(out, s["scope"])
    source = "its own task x direction surrogate"
    if not per_context and "pooled" in by_scope:
        pooled = _load_shap(out, "pooled")
        per_context = {k: g.reset_index(drop=True) for k, g in pooled.groupby(["task", "direction"])}
        source = "the pooled surrogate, restricted to that task x direction"
    if per_context:
        tasks = sorted({t for t, _ in per_context})
        directions = sorted({d for _, d in per_context})
        figure(
            "dependence",
            lambda: fig_dependence(per_context, tasks, directions),
            "SHAP dependence of learning rate and gamma per task and direction",
            f"Dots: SHAP value of learning_rate (left, log axis) and gamma (right) from {source}; lines: quadratic trend, one colour per direction.",
        )
        for key in sorted(per_context):
            parts.append(_scores_line(by_scope.get(f"{key[0]}/{key[1]}")))

    parts.append("<h2>7. Pattern 4: selection</h2>")
    sels = summary["selections"]
    parts.append(
        _table(
            [
                {
                    **s,
                    "config": json.dumps(s["config"]),
                    "measured_closest_mean": float(np.mean([c["measured"] for c in s["closest"]]))
                    if s["closest"]
                    else None,
                }
                for s in sels
            ],
            ["scope", "kind", "algorithm", "config", "predicted", "measured_closest_mean"],
            "selections",
        )
    )
    parts.append(
        "<p>Predicted: the surrogate's mean over task x direction contexts of a configuration found by random search "
        "over the whole Table 1 space. Measured: mean over contexts of the nearest measured configuration's seed mean.</p>"
    )
    for i, s in enumerate(sels):
        hps = [h for h in HYPERPARAMETERS if h in s["config"]]
        parts.append(f"<h3>{html.escape(s['scope'])} {html.escape(s['kind'])}: {html.escape(s['algorithm'])}</h3>")
        parts.append(
            _table(s["closest"], ["task", "direction", *hps, "distance", "measured", "n_seeds"], f"closest-{i}")
        )
        figure(
            f"waterfall_{_scope_file(s['scope'])}_{s['kind']}",
            lambda s=s: fig_waterfall(s),
            f"SHAP waterfall of the {s['kind']} configuration of the {s['scope']} surrogate",
            "Bars: how each feature moves the prediction from the base value E[f(X)] to this configuration's prediction.",
            s["scope"],
        )

    sens = summary.get("sensitivity")
    if sens and (out / "sensitivity.parquet").exists():
        parts.append("<h2>8. Physics sensitivity S(θ) (Theorem 1)</h2>")
        parts.append(
            "<p>S(θ) = ‖∂J/∂ω‖ of each trained policy, by central finite differences of its return over body-mass, "
            "friction and actuator-gear scales of its source engine with common random numbers "
            f"(settings {html.escape(json.dumps(sens.get('settings', {})))}). Theorem 1 bounds |gap| by S(θ) times the "
            "engines' physics distance: the bound has teeth where S(θ) and |gap| rank together.</p>"
        )
        parts.append(
            _table(
                [{"task": "all", "direction": "all", **sens["pooled"]}, *sens["by_context"]],
                ["task", "direction", "n", "spearman_gap", "p_gap", "spearman_abs_gap", "p_abs_gap"],
                "sensitivity-gap",
            )
        )
        pairs = pd.read_parquet(out / "sensitivity.parquet")
        figure(
            "sensitivity_gap",
            lambda: fig_sensitivity(pairs, sens["by_context"]),
            "scatter of physics sensitivity against the gap",
            "Each dot is one trained policy: x its S(θ) at the source physics, y its measured gap; titles give Spearman's rho with |gap|.",
        )
        if sens.get("rankings"):
            top = [s for s in ["pooled", *ALGORITHMS] if s in sens["rankings"]]
            parts.append(
                "<p>Which configurations make policies fragile: the surrogate of S(θ) "
                f"(<a href='{SENS_LINK}'>its full report</a>) ranks the features as follows.</p>"
            )
            for scope in top:
                score = next((x for x in sens["surrogates"] if x["scope"] == scope), None)
                parts.append(
                    f"<h3>S(θ): {html.escape(scope)}</h3>"
                    + _table(
                        sens["rankings"][scope],
                        ["feature", "mean_abs_shap", "ci_low", "ci_high", "rank"],
                        f"sensitivity-ranking-{_scope_file(scope)}",
                    )
                    + _scores_line(score)
                )

    parts.append("<h2>9. Left out</h2>")
    parts.append(_table(summary["skipped"], ["what", "why"], "skipped") if summary["skipped"] else "<p>Nothing.</p>")
    page = (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>shaprl analysis</title><style>{_CSS}</style></head>"
        f"<body>{''.join(parts)}</body></html>\n"
    )
    (out / "report.html").write_text(page)
    return {"figures": sorted(figs.png)}
