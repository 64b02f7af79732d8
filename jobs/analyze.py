"""Analyse a results dataset as a Ray job: the whole analysis runs in one Ray task::

    ray job submit --address http://HEAD:8265 --working-dir . -- \
        python jobs/analyze.py runs/paper --out runs/paper-analysis --num-cpus 2

Same options as ``shaprl analyze`` plus ``--num-cpus`` (the CPUs the task declares; CatBoost and
the forest use exactly that many threads, so the numbers do not depend on the node). Run directly
(``python jobs/analyze.py ...``) it starts an embedded local Ray. The dataset and ``--out`` must
be paths the worker node sees (a shared file system; on one machine, any local path).
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace

import ray

from shaprl_ray.analysis import options as analysis_options
from shaprl_ray.errors import ShaprlError


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="jobs/analyze.py", description="shaprl analyze, in a Ray task")
    p.add_argument("dataset")
    p.add_argument("--out", required=True)
    analysis_options.add_arguments(p)
    p.add_argument("--num-cpus", type=int, default=2, help="CPUs the analysis task declares (default: %(default)s)")
    p.add_argument("--no-report", action="store_true", help="write summary.json and SHAP values only")
    p.add_argument("--address", help="Ray cluster to run on (default: the job's cluster, else an embedded local Ray)")
    return p.parse_args(argv)


def analyse(dataset: str, out: str, options: analysis_options.AnalysisOptions) -> dict[str, float | None]:
    """The task body: run the analysis and return the scores per scope (the summary is on disk)."""
    from shaprl_ray.analysis.pipeline import run_analysis

    summary = run_analysis(dataset, out, options)
    return {s.scope: None if s.cv_r2 is None else round(s.cv_r2, 3) for s in summary.surrogates}


def main(argv: list[str] | None = None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    defaults = analysis_options.AnalysisOptions()
    options = analysis_options.from_args(
        args, report=not args.no_report, surrogate=replace(defaults.surrogate, threads=args.num_cpus)
    )
    # Under `ray job submit` the job's RAY_ADDRESS names its cluster; run directly, an embedded local
    # Ray (not whatever /tmp/ray remembers, which may be a head long gone). An http:// RAY_ADDRESS is
    # the Jobs API's (what `ray job submit` reads), not one a driver connects to.
    address = args.address or os.environ.get("RAY_ADDRESS", "")
    if not address or address.startswith(("http://", "https://")):
        os.environ.pop("RAY_ADDRESS", None)
        address = "local"
    ray.init(address=address)
    try:
        task = ray.remote(num_cpus=args.num_cpus, max_retries=0)(analyse)
        scores = ray.get(task.remote(args.dataset, args.out, options))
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
