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

from shaprl_ray.analysis import SCOPE_KINDS, AnalysisOptions, run_analysis
from shaprl_ray.common import ShaprlError
from shaprl_ray.targets import TARGETS
from shaprl_ray.surrogate import SurrogateParams


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="jobs/analyze.py", description="shaprl analyze, in a Ray task")
    p.add_argument("dataset")
    p.add_argument("--out", required=True)
    p.add_argument("--target", default="gap", choices=list(TARGETS))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--folds", type=int, default=5)
    p.add_argument("--bootstrap", type=int, default=200)
    p.add_argument("--scopes", default=",".join(SCOPE_KINDS))
    p.add_argument("--num-cpus", type=int, default=2, help="CPUs the analysis task declares (default: %(default)s)")
    p.add_argument("--no-report", action="store_true", help="write summary.json and SHAP values only")
    p.add_argument("--address", help="Ray cluster to run on (default: the job's cluster, else an embedded local Ray)")
    return p.parse_args(argv)


def analyse(dataset: str, out: str, options: AnalysisOptions) -> dict:
    """The task body: run the analysis and return the scores per scope (the summary is on disk)."""
    summary = run_analysis(dataset, out, options)
    return {s["scope"]: round(s["cv_r2"], 3) for s in summary["surrogates"]}


def main(argv: list[str] | None = None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    options = AnalysisOptions(
        target=args.target,
        seed=args.seed,
        folds=args.folds,
        n_boot=args.bootstrap,
        scopes=tuple(args.scopes.split(",")),
        report=not args.no_report,
        surrogate=replace(SurrogateParams(), threads=args.num_cpus),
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
