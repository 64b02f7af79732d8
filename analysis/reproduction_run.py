"""Train the reproduction slice again, as real studies, in the paper's testbed and in the twin.

    python analysis/reproduction_run.py --out /work/runs/reproduction [--testbeds pybullet-gym,twin]
        [--seeds pybullet-gym=3,twin=2] [--per-cell pybullet-gym=3,twin=2] [--workers 2]
        [--train-steps 100000] [--eval-episodes 10] [--cells PPO/Hopper/pb2mj,...]
        [--slice analysis/results/reproduction_slice.json]

Each configuration of ``analysis/results/reproduction_slice.json`` (published configurations of PPO and
A2C on InvertedPendulum and Hopper, both directions) becomes one study per testbed: its algorithm,
task and direction, ``configs = 1`` with Table 1 narrowed to the configuration's values,
``protocol = "paper"`` (the paper script's evaluation callback, early stop and evaluation) and
the paper's budgets (100k steps at most, 10 evaluation episodes). Its file is written to
``<out>/studies/<name>.toml`` and it is run by :func:`shaprl_ray.training.sweep.sweep` into
``<out>/<name>``, exactly as ``shaprl sweep --study <out>/studies/<name>.toml --out <out>/<name>``
would. Both testbeds' studies of a configuration share their plan's seed (the configuration's
index), so their training seeds are the same: an mj2pb trial trains the same MuJoCo policy in both
testbeds and only its target environment differs.

``--per-cell`` takes the first configurations of each (algorithm, task, direction) cell per
testbed (the paper's testbed all three, the twin two by default). ``--workers`` processes each
hold a one-CPU Ray and take the studies in order, one at a time (a lock file per study), paper
testbed first; their trials run at the command's own niceness (run it with ``nice -n 10``), not
Ray's default of 15 more. Everything resumes: rerun the command and each
study trains only its trials without a row. When every study is complete the rows are gathered
into ``<out>/combined`` (one dataset, both testbeds), each with the ``config_id`` the importer
gives the same published configuration, so the published, reproduced and twin rows of one
configuration share an id; ``--gather`` does only that, with the rows there are (a run under way).
"""

from __future__ import annotations

import argparse
import fcntl
import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

SLICE = Path(__file__).resolve().parent / "results" / "reproduction_slice.json"
TESTBED_ORDER = ("pybullet-gym", "twin")


def study_name(testbed: str, config: dict[str, Any], index: int) -> str:
    return f"repro-{testbed}-{config['algorithm']}-{config['task']}-{config['direction']}-{index}"


def studies(
    slice_: dict[str, Any],
    testbeds: list[str],
    seeds: dict[str, int],
    train_steps: int,
    eval_episodes: int,
    per_cell: dict[str, int],
    cells: set[str] | None,
) -> list[dict[str, Any]]:
    """The study tables of the slice, in rounds: the k-th configuration of every cell, testbed after
    testbed, then the next; a run cut short leaves every cell with as many configurations."""
    positions, chosen = dict[str, int](), []
    for index, config in enumerate(slice_["configurations"]):
        cell = f"{config['algorithm']}/{config['task']}/{config['direction']}"
        if cells is None or cell in cells:
            positions[cell] = positions.get(cell, -1) + 1
            chosen.append((positions[cell], index, config))
    out = []
    for k in range(max((p for p, _, _ in chosen), default=-1) + 1):
        for testbed in testbeds:
            for _, index, config in (c for c in chosen if c[0] == k and k < per_cell[testbed]):
                out.append(
                    {
                        "name": study_name(testbed, config, index),
                        "algorithms": [config["algorithm"]],
                        "tasks": [config["task"]],
                        "directions": [config["direction"]],
                        "testbed": testbed,
                        "protocol": "paper",
                        "configs": 1,
                        "seeds": seeds[testbed],
                        "train_steps": train_steps,
                        "eval_episodes": eval_episodes,
                        "seed": index,
                        "space": {config["algorithm"]: dict(config["hyperparameters"])},
                    }
                )
    return out


def write_studies(out: Path, tables: list[dict[str, Any]]) -> list[Path]:
    """Each study as ``<out>/studies/<name>.toml`` (validated first); the files in run order."""
    from shaprl_ray.study.study import dump_toml, parse_study

    folder = out / "studies"
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for table in tables:
        parse_study(table, source=table["name"])  # a bad slice fails here, before anything trains
        path = folder / f"{table['name']}.toml"
        text = dump_toml(table)
        if not path.is_file() or path.read_text() != text:
            tmp = path.with_suffix(".tmp")
            tmp.write_text(text)
            tmp.replace(path)
        files.append(path)
    return files


def work(out: Path, files: list[Path]) -> int:
    """One worker: a one-CPU Ray, then every study file no other worker holds, in order."""
    import ray

    from shaprl_ray.study.study import load_study
    from shaprl_ray.training.cluster import free_port
    from shaprl_ray.training.sweep import RunOptions, sweep

    # Ray starts its workers 15 nicer than the raylet; the command's own `nice -n 10` is nice enough.
    os.environ.setdefault("RAY_worker_niceness", "0")
    ray.init(
        address="local",
        num_cpus=1,
        include_dashboard=False,
        dashboard_port=free_port(),
        logging_level=logging.WARNING,
        log_to_driver=False,
    )
    locks = out / "locks"
    locks.mkdir(exist_ok=True)
    incomplete = 0
    try:
        for path in files:
            with open(locks / f"{path.stem}.lock", "w") as lock:
                try:
                    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    continue  # another worker is running it
                summary = sweep(load_study(path), out / path.stem, RunOptions(progress="log"))
                print(f"{path.stem}: {summary.line()}", flush=True)
                incomplete += summary.missing
    finally:
        ray.shutdown()
    return 1 if incomplete else 0


def combine(out: Path, files: list[Path]) -> int:
    """Gather every study's rows into ``<out>/combined``, with the published configurations' ids."""
    from shaprl_ray.store.importers import config_id
    from shaprl_ray.store.results import ResultStore, read_results
    from shaprl_ray.vocab import HYPERPARAMETERS

    store = ResultStore(out / "combined")
    n = 0
    for path in files:
        if not ResultStore(out / path.stem).row_files():
            continue  # not started yet (--gather of a run under way)
        frame = read_results(out / path.stem)
        rows = frame.astype(object).where(frame.notna(), None).to_dict("records")
        for row in rows:
            hp = {k: row[k] for k in HYPERPARAMETERS}
            row["config_id"] = config_id(row["task"], row["direction"], row["algorithm"], hp)
        store.write_rows(rows, name=path.stem)
        n += len(rows)
    return n


def _pairs(text: str) -> dict[str, int]:
    out = {}
    for item in text.split(","):
        key, _, value = item.partition("=")
        out[key.strip()] = int(value)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="folder of the studies (outside the repository)")
    p.add_argument("--slice", default=str(SLICE), help="the configurations (analysis/reproduction_slice.py)")
    p.add_argument("--testbeds", default=",".join(TESTBED_ORDER))
    p.add_argument("--seeds", default="pybullet-gym=3,twin=2", help="training seeds per configuration and testbed")
    p.add_argument(
        "--train-steps", type=int, default=100_000, help="the paper's budget (its early stop may end sooner)"
    )
    p.add_argument("--eval-episodes", type=int, default=10, help="the paper's evaluation episodes per engine")
    p.add_argument(
        "--per-cell",
        default="pybullet-gym=3,twin=2",
        help="configurations per (algorithm, task, direction) and testbed",
    )
    p.add_argument("--cells", help="only these algorithm/task/direction cells, comma-separated")
    p.add_argument("--workers", type=int, default=2, help="processes, one CPU each")
    p.add_argument("--gather", action="store_true", help="train nothing: gather the rows there are now")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)

    from shaprl_ray.errors import ShaprlError
    from shaprl_ray.vocab import TESTBEDS

    out = Path(args.out).resolve()
    try:
        testbeds = [t.strip() for t in args.testbeds.split(",") if t.strip()]
        unknown = [t for t in testbeds if t not in TESTBEDS]
        if unknown or not testbeds:
            p.error(f"--testbeds: expected names from {', '.join(TESTBEDS)}, got {args.testbeds!r}")
        seeds, per_cell = _pairs(args.seeds), _pairs(args.per_cell)
        for flag, given in (("--seeds", seeds), ("--per-cell", per_cell)):
            missing = [t for t in testbeds if t not in given]
            if missing:
                p.error(f"{flag}: no count for {', '.join(missing)}")
        cells = {c.strip() for c in args.cells.split(",")} if args.cells else None
        slice_ = json.loads(Path(args.slice).read_text())
        tables = studies(slice_, testbeds, seeds, args.train_steps, args.eval_episodes, per_cell, cells)
        if not tables:
            p.error("no configuration of the slice matches --cells")
        files = write_studies(out, tables)
    except (OSError, ValueError, ShaprlError) as e:
        print(f"reproduction_run: error: {e}", file=sys.stderr)
        return 2
    if args.worker:
        return work(out, files)
    if args.gather:
        print(f"{combine(out, files)} rows in {out / 'combined'}")
        return 0

    start = time.perf_counter()
    (out / "logs").mkdir(exist_ok=True)
    command = [sys.executable, __file__, *(argv if argv is not None else sys.argv[1:]), "--worker"]
    procs = []
    for k in range(max(1, args.workers)):
        log = open(out / "logs" / f"worker-{k}.log", "a")  # noqa: SIM115 (open while the worker runs)
        procs.append((subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT), log))
        time.sleep(5)  # the workers' Rays start one after the other
    codes = [proc.wait() for proc, _ in procs]
    for _, log in procs:
        log.close()
    if any(codes):
        print(f"reproduction_run: a worker failed (exit {codes}); see {out / 'logs'}; rerun to resume", file=sys.stderr)
        return 1
    rows = combine(out, files)
    minutes = (time.perf_counter() - start) / 60
    print(f"{len(files)} studies complete in {minutes:.1f} min; {rows} rows in {out / 'combined'}")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore::DeprecationWarning")
    sys.exit(main())
