"""Scheduling overhead per trial on a 3-node local cluster against one node, same trial slots.

Two clusters made by ``ray.cluster_utils.Cluster`` on this machine, one after the other:

- ``1 node``: a head with 2 CPUs (trials and driver on one raylet);
- ``3 nodes``: a head with 0 CPUs (as cluster.yaml's) and two 1-CPU worker nodes, each its own
  raylet and object store, so every trial is placed by the GCS on another node than the driver's.

Both have 2 trial slots, so the difference is what more nodes cost the scheduler. On each,
``--trials`` trials run through the sweep's own Tune setup
(:func:`shaprl_ray.training.sweep.build_tuner`, the plan through ``with_parameters``, the
progress and lost-trial callbacks, the unshared-node stopper), with two trainables:

- ``trivial``: only the report every real trial ends with (Tune's and Ray's share);
- ``bookkeeping``: what the sweep's trainable does around training, on a
  synthetic row: the storage-marker check, the row-status check, the attempt count and record,
  the row write (the sweep's own share on a local folder).

Both clusters stay up and their runs alternate, round by round, so that the load of a shared
machine falls on both alike. Recorded per run: the steady-state driver time per trial (from
``--early`` finished trials to the end), and per trial slot; the median over ``--rounds`` runs;
and the ratios 3 nodes / 1 node, measured in the same invocation. Usage::

    python benchmarks/bench_multinode_scheduling.py [--trials 400] [--early 50] [--rounds 3]
"""

from __future__ import annotations

import argparse
import logging
import os
import socket
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import ray
from ray import tune

from shaprl_ray.store.results import ResultStore
from shaprl_ray.study.plan import build_plan
from shaprl_ray.study.study import load_study
from shaprl_ray.training.cluster import UnsharedNodeStopper, free_port
from shaprl_ray.training.failures import RecordLostTrials
from shaprl_ray.training.progress import Progress
from shaprl_ray.training.sweep import TrialOptions, build_tuner

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, median, write_result

from shaprl_ray.common import markdown_table

SLOTS = 2
TOPOLOGIES = {"1 node": {"head_cpus": 2, "workers": 0}, "3 nodes": {"head_cpus": 0, "workers": 2}}


def trivial(config: dict, plan: dict, out: str, options: TrialOptions, marker: str) -> None:
    """Near-zero work: the report every real trial ends with."""
    tune.report({"status": "ok", "node_id": ray.get_runtime_context().get_node_id()})


def bookkeeping(config: dict, plan: dict, out: str, options: TrialOptions, marker: str) -> None:
    """The sweep's per-trial store calls around training (its trainable's), on a synthetic row."""
    row = plan[config["trial_id"]]
    store = ResultStore(out)
    node_id = ray.get_runtime_context().get_node_id()
    assert store.sees_marker(marker) and store.row_status(row["trial_id"]) is None
    store.attempts(row["trial_id"])
    attempts = store.begin_attempt(row["trial_id"], {"node_id": node_id, "hostname": socket.gethostname()})
    store.write_row({**row, "status": "ok", "provenance": "bench", "attempts": attempts, "node_id": node_id})
    tune.report({"status": "ok", "node_id": node_id})


class Timeline(tune.Callback):
    """When each trial finished (s since the callback was made) and on which node it ran."""

    def __init__(self) -> None:
        self.start = time.perf_counter()
        self.done: list[float] = []
        self.nodes: list[str] = []

    def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info: Any) -> None:
        self.done.append(time.perf_counter() - self.start)
        self.nodes.append(result["node_id"])


def start(head_cpus: int, workers: int) -> Any:
    from ray.cluster_utils import Cluster

    # Token authentication off: a throwaway cluster of this process's own, on this machine.
    cluster = Cluster(
        initialize_head=True,
        enable_token_auth=False,
        head_node_args={
            "num_cpus": head_cpus,
            "include_dashboard": False,
            "gcs_server_port": free_port(),
            "dashboard_agent_listen_port": free_port(),
        },
    )
    for _ in range(workers):
        cluster.add_node(num_cpus=1, object_store_memory=100 << 20)
    cluster.wait_for_nodes()
    return cluster


def run(trainable: Any, rows: list[dict], early: int) -> dict[str, Any]:
    plan = {row["trial_id"]: row for row in rows}
    with tempfile.TemporaryDirectory(prefix="bench-multinode-") as out:
        store = ResultStore(out)
        marker = store.write_marker()
        timeline = Timeline()
        tuner = build_tuner(
            tune.with_parameters(trainable, plan=plan, out=out, options=TrialOptions(), marker=marker),
            list(plan),
            {"cpu": 1, "gpu": 0},
            storage_path=f"{out}/tune",
            name="bench-multinode",
            callbacks=[Progress(len(rows), mode="off"), RecordLostTrials(plan, out), timeline],
            stop=UnsharedNodeStopper(),
        )
        t = time.perf_counter()
        grid = tuner.fit()
        wall = time.perf_counter() - t
        errors = sum(1 for i in range(len(grid)) if grid[i].error)
        written = len(store.row_files())
    done = timeline.done
    steady = (len(done) - early) / (done[-1] - done[early - 1])
    return {
        "wall_s": wall,
        "errors": errors,
        "rows_written": written,
        "first_result_s": done[0],
        "trials_per_s": steady,
        "driver_ms_per_trial": 1000 / steady,
        "overhead_ms_per_trial_slot": 1000 / steady * SLOTS,
        "trials_per_node": sorted({n: timeline.nodes.count(n) for n in set(timeline.nodes)}.values()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--trials", type=int, default=400)
    parser.add_argument("--early", type=int, default=50, help="the steady state is measured from here to the end")
    parser.add_argument("--rounds", type=int, default=3, help="runs of each trainable on each cluster")
    args = parser.parse_args()
    logging.getLogger("ray").setLevel(logging.WARNING)
    logging.getLogger("ray.tune.analysis.experiment_analysis").setLevel(logging.ERROR)
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    machine = machine_info()
    rows = [dict(r) for r in build_plan(load_study("paper"))[: args.trials]]
    runs: dict[str, dict[str, list[dict[str, Any]]]] = {t: {"trivial": [], "bookkeeping": []} for t in TOPOLOGIES}
    # Both clusters up at once, their runs interleaved round by round: a change in the load of
    # this shared machine then falls on both alike.
    clusters = {topology: start(shape["head_cpus"], shape["workers"]) for topology, shape in TOPOLOGIES.items()}
    try:
        for _ in range(args.rounds):
            for topology, cluster in clusters.items():
                ray.init(address=cluster.address, logging_level=logging.WARNING, log_to_driver=False)
                try:
                    assert ray.cluster_resources().get("CPU") == SLOTS
                    for trainable in (trivial, bookkeeping):
                        result = run(trainable, rows, args.early)
                        runs[topology][trainable.__name__].append(result)
                        ms = result["driver_ms_per_trial"]
                        print(f"{topology}, {trainable.__name__}: {ms:.1f} ms/trial", flush=True)
                finally:
                    ray.shutdown()
    finally:
        for cluster in clusters.values():
            cluster.shutdown()

    figures: dict[str, Any] = {"trials": args.trials, "early": args.early, "rounds": args.rounds, "slots": SLOTS}
    body = []
    for name in ("trivial", "bookkeeping"):
        per = {t: median([r["driver_ms_per_trial"] for r in runs[t][name]]) for t in TOPOLOGIES}
        first = {t: median([r["first_result_s"] for r in runs[t][name]]) for t in TOPOLOGIES}
        figures[name] = {
            "driver_ms_per_trial": per,
            "overhead_ms_per_trial_slot": {t: v * SLOTS for t, v in per.items()},
            "first_result_s": first,
            "ratio_3_nodes_vs_1": per["3 nodes"] / per["1 node"],
            "trials_per_node": {t: runs[t][name][-1]["trials_per_node"] for t in TOPOLOGIES},
            "errors": sum(r["errors"] for t in TOPOLOGIES for r in runs[t][name]),
        }
        body.append(
            [
                name,
                f"{per['1 node']:.1f}",
                f"{per['3 nodes']:.1f}",
                f"{per['3 nodes'] / per['1 node']:.2f}",
                f"{first['1 node']:.1f} / {first['3 nodes']:.1f}",
                " + ".join(str(n) for n in figures[name]["trials_per_node"]["3 nodes"]),
            ]
        )
    text = markdown_table(
        ["trainable", "1 node ms/trial", "3 nodes ms/trial", "ratio", "first result s (1 / 3)", "trials per node (3)"],
        body,
        align="lrrrrr",
    )
    print()
    print(
        f"{args.trials} trials, {SLOTS} slots, median of {args.rounds} interleaved runs each (steady-state driver time)"
    )
    print(text)
    path = write_result(
        "scheduling_multinode",
        {"benchmark": "scheduling_multinode", "machine": machine, "figures": figures, "runs": runs, "table": text},
    )
    print(f"written to {path}")


if __name__ == "__main__":
    main()
