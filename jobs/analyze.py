"""Analyse a results dataset as a Ray job: the whole analysis runs in one Ray task::

    ray job submit --address http://HEAD:8265 --working-dir . -- \
        python jobs/analyze.py s3://BUCKET/paper --out s3://BUCKET/paper-analysis --num-cpus 2

Same options as ``shaprl analyze`` plus ``--num-cpus`` (the CPUs the task declares; CatBoost and
the forest use exactly that many threads, so the numbers do not depend on the node). Run directly
(``python jobs/analyze.py ...``) it starts an embedded local Ray.

The task writes the analysis into a temporary folder on its node and sends the files back; the
driver writes them to ``--out``, a folder or a URI (``s3://bucket/paper-analysis``), so nothing
is left on a worker's disk for the autoscaler to delete. The dataset must be a URI or a folder
the task's node sees (a shared file system); under ``ray job submit`` both paths must be absolute
or URIs. A task lost with its node is retried (twice); an error of the analysis is not.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import ray

from shaprl_ray.analysis import options as analysis_options
from shaprl_ray.cli import RAY_JOB_ENV, shareable_path
from shaprl_ray.errors import ShaprlError
from shaprl_ray.store.results import ResultStore, is_uri


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="jobs/analyze.py", description="shaprl analyze, in a Ray task")
    p.add_argument("dataset")
    p.add_argument("--out", required=True)
    analysis_options.add_arguments(p)
    p.add_argument("--num-cpus", type=int, default=2, help="CPUs the analysis task declares (default: %(default)s)")
    p.add_argument("--no-report", action="store_true", help="write summary.json and SHAP values only")
    p.add_argument("--address", help="Ray cluster to run on (default: the job's cluster, else an embedded local Ray)")
    return p.parse_args(argv)


def analyse(
    dataset: str, options: analysis_options.AnalysisOptions, report: bool
) -> tuple[dict[str, bytes], dict[str, float | None]]:
    """The task body: run the analysis in a temporary folder and, with ``report``, render its report
    there; return its files (path relative to the folder -> bytes) and the scores per scope."""
    from shaprl_ray.analysis.pipeline import run_analysis
    from shaprl_ray.report.page import render_report

    if not is_uri(dataset) and not os.path.exists(dataset):
        raise ShaprlError(
            f"dataset {dataset} is not visible on node {socket.gethostname()}, where the analysis runs; "
            "give a URI or a folder on a shared file system"
        )
    with tempfile.TemporaryDirectory(prefix="shaprl-analysis-") as tmp:
        summary = run_analysis(dataset, tmp, options)
        if report:
            render_report(summary, tmp)
        files = {path.relative_to(tmp).as_posix(): path.read_bytes() for path in Path(tmp).rglob("*") if path.is_file()}
    return files, {s.scope: None if s.cv_r2 is None else round(s.cv_r2, 3) for s in summary.surrogates}


def write_files(out: str, files: dict[str, bytes]) -> None:
    """Write the analysis's files under ``out`` (a folder or a URI), each one atomically."""
    store = ResultStore(out)
    for name, data in sorted(files.items()):
        store.put(store.path(*name.split("/")), data)


def main(argv: list[str] | None = None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    if RAY_JOB_ENV in os.environ:
        try:
            shareable_path("dataset", args.dataset)
            shareable_path("--out", args.out)
        except ShaprlError as exc:
            print(f"jobs/analyze.py: error: {exc}", file=sys.stderr)
            return 2
    defaults = analysis_options.AnalysisOptions()
    options = analysis_options.from_args(args, surrogate=replace(defaults.surrogate, threads=args.num_cpus))
    # Under `ray job submit` the job's RAY_ADDRESS names its cluster; run directly, an embedded local
    # Ray (not whatever /tmp/ray remembers, which may be a head long gone). An http:// RAY_ADDRESS is
    # the Jobs API's (what `ray job submit` reads), not one a driver connects to.
    address = args.address or os.environ.get("RAY_ADDRESS", "")
    if not address or address.startswith(("http://", "https://")):
        os.environ.pop("RAY_ADDRESS", None)
        address = "local"
    ray.init(address=address)
    try:
        # Retried when its worker or node dies (the analysis starts over in a fresh folder); an
        # exception of the analysis itself is not retried (retry_exceptions is off by default).
        task = ray.remote(num_cpus=args.num_cpus, max_retries=2)(analyse)
        files, scores = ray.get(task.remote(args.dataset, options, not args.no_report))
        write_files(args.out, files)
    except ray.exceptions.RayTaskError as exc:
        cause = exc.as_instanceof_cause()
        if isinstance(cause, ShaprlError):
            print(f"jobs/analyze.py: error: {str(cause).splitlines()[-1]}", file=sys.stderr)
            return 2
        raise
    finally:
        ray.shutdown()
    for scope, r2 in scores.items():
        print(f"{scope}: cv_r2 {r2}")
    print(f"summary: {args.out}/summary.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
