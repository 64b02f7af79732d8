"""The Python API, for notebooks: a dataset as a DataFrame, an analysis, and what an analysis found.

    from shaprl_ray import api

    rows = api.load_dataset("runs/demo")                      # one row per trained policy
    summary = api.analyze("runs/demo", "runs/demo-notebook")  # what `shaprl analyze` does
    summary = api.read_summary("runs/demo-notebook")          # summary.json, validated

The same functions the command line runs (``shaprl analyze`` is :func:`analyze`), with the same
one-line :class:`~shaprl_ray.errors.ShaprlError` on bad input; ``docs/python-api.md`` shows them.
"""

from __future__ import annotations

import os
from dataclasses import fields, replace
from typing import Any

import pandas as pd

from shaprl_ray.analysis import options as analysis_options
from shaprl_ray.analysis.summary import Summary
from shaprl_ray.analysis.summary import read_summary as _read_summary
from shaprl_ray.errors import ShaprlError
from shaprl_ray.store.results import Budget, read_results

__all__ = ["Summary", "analyze", "load_dataset", "read_summary"]


def load_dataset(path: str | os.PathLike, budget: Budget = "final") -> pd.DataFrame:
    """A dataset as a DataFrame, one row per trained policy, with the columns of ``docs/dataset.md``.

    :param path: a study's output folder, its ``results/`` folder, one Parquet file, or a URI of
        either (``s3://bucket/paper``)
    :param budget: ``"final"`` (each trial's final row, what the analysis reads), ``"all"`` (the
        checkpoints' rows too), or a number of training steps (the rows at that budget)
    """
    return read_results(path, budget)


def analyze(
    dataset: str | os.PathLike, out: str | os.PathLike, *, fast: bool = False, report: bool = True, **options: Any
) -> Summary:
    """Analyse ``dataset`` into the folder ``out``, as ``shaprl analyze DATASET --out OUT`` does; its summary.

    :param fast: few folds, repeats, permutations and trees (seconds, not minutes: a first look,
        the demo's settings); the numbers are then rougher
    :param report: also write ``out/report.html`` and its figures
    :param options: any field of :class:`~shaprl_ray.analysis.options.AnalysisOptions`
        (``target="j_target"``, ``seed=1``, ``threads=4``, ...), over the defaults or ``fast``'s
    """
    from shaprl_ray.analysis.pipeline import run_analysis

    chosen = analysis_options.fast() if fast else analysis_options.AnalysisOptions()
    unknown = sorted(set(options) - {f.name for f in fields(chosen)})
    if unknown:
        raise ShaprlError(
            f"analyze: no option {', '.join(unknown)}; the options: {', '.join(f.name for f in fields(chosen))}"
        )
    summary = run_analysis(dataset, out, replace(chosen, **options))
    if report:
        from shaprl_ray.report.page import render_report

        render_report(summary, out)
    return summary


def read_summary(analysis_dir: str | os.PathLike) -> Summary:
    """The summary of an analysis folder (its ``summary.json``, validated): the surrogates' scores,
    the rankings, the selections; ``summary.model_dump()`` is it as plain dicts and lists."""
    return _read_summary(analysis_dir)
