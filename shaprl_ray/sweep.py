"""Run a study with Ray Tune: one Tune trial per plan row, each writing its own dataset row.

The row file ``<out>/results/<trial_id>.parquet`` is the only record of "done": a trial writes it
atomically from inside its Tune worker before it reports, so killing the driver at any moment
loses at most the trials that were running, and running the same sweep again trains exactly the
plan rows without a row file. Tune's own experiment state (under ``<out>/tune/`` or ``storage``)
is kept for inspection and the dashboard, not for resuming.

The same :func:`run_plan` serves an embedded local Ray (``shaprl sweep``), a cluster job
(``jobs/sweep.py``) and ``shaprl validate`` (explicit plan rows with ``kind = "validation"``).
"""

from __future__ import annotations

import os

# The default JSON/CSV/TensorBoard loggers keep every trial's results in the driver (ray issue
# 64231: ~300 KB a trial, ~3 GB for the paper's 9,600). The dataset rows are our results.
os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")
# Tune's own table and banner: with verbose=0 only the legacy reporter is fully quiet.
os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")

import logging
import math
import socket
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import ray
import pyarrow.fs as pafs
from ray import tune

from shaprl_ray.plan import build_plan, filesystem, finished, is_remote, remove_rows, write_plan, write_row
from shaprl_ray.progress import Progress
from shaprl_ray.study import Study
from shaprl_ray.trial import PROVENANCE, run_trial


#: Trials per Tuner run on a small cluster (see :func:`chunk_size`).
TRIALS_PER_RUN = 1000


@dataclass(frozen=True)
class TrialOptions:
    """What every trial of a run shares besides its plan row."""

    out: str
    sb3: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    cpu: float = 1
    gpu: float = 0
    save_models: bool = False
    sensitivity: Mapping[str, Any] | None = None


@dataclass(frozen=True)
class Summary:
    """Counts of a sweep's output folder after a run."""

    planned: int
    ok: int
    failed: int
    missing: int
    ran: int
    wall_s: float

    def line(self) -> str:
        return (
            f"{self.ok + self.failed}/{self.planned} trials have a row ({self.ok} ok, {self.failed} failed, "
            f"{self.missing} missing); this run trained {self.ran} in {self.wall_s / 60:.1f} min"
        )


def _train(config: dict[str, Any], plan: Mapping[str, Mapping[str, Any]], options: TrialOptions) -> None:
    """The Tune trainable: run one plan row and write its dataset row."""
    row = plan[config["trial_id"]]
    fs, root = filesystem(options.out)
    existing = fs.get_file_info(f"{root}/results/{row['trial_id']}.parquet")
    if existing.type == pafs.FileType.File:  # a retried trial whose first attempt got as far as writing
        tune.report({"status": "ok", "skipped": True})
        return
    with tempfile.TemporaryDirectory() as tmp:
        model_dir = None
        if options.save_models:
            model_dir = Path(tmp) if is_remote(options.out) else Path(root) / "models"
        result = run_trial(
            row,
            sb3=options.sb3.get(row["algorithm"]),
            threads=max(1, math.floor(options.cpu)),
            device="cuda" if options.gpu > 0 else "cpu",
            model_dir=model_dir,
            sensitivity=options.sensitivity,
        )
        if result.get("model_path") and is_remote(options.out):
            target = f"{root}/models/{Path(result['model_path']).name}"
            pafs.copy_files(result["model_path"], target, destination_filesystem=fs)
            result["model_path"] = f"{str(options.out).rstrip('/')}/models/{Path(target).name}"
        write_row(result, options.out)
    tune.report(
        {
            "status": result["status"],
            "gap": result["gap"] if result["gap"] is not None else math.nan,
            "wall_s": result["wall_s"],
        }
    )


class _RecordLostTrials(tune.Callback):
    """A trial whose worker kept dying (after the study's retries) still gets a failed row."""

    def __init__(self, plan: Mapping[str, Mapping[str, Any]], out: str) -> None:
        self.plan, self.out = plan, out

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info) -> None:
        row = dict(self.plan[trial.config["trial_id"]])
        error = trial.get_error()
        message = " ".join(str(error).split())[-1500:] if error else "unknown error"
        row.update(
            status="failed",
            error=f"worker failed after {trial.num_failures} attempt(s): {message}",
            provenance=PROVENANCE,
        )
        write_row(row, self.out)


def run_plan(
    rows: Sequence[Mapping[str, Any]],
    out: str | os.PathLike,
    *,
    resources: Mapping[str, float] | None = None,
    sb3: Mapping[str, Mapping[str, Any]] | None = None,
    save_models: bool = False,
    sensitivity: Mapping[str, Any] | None = None,
    retries: int = 2,
    max_concurrent: int | None = None,
    address: str | None = None,
    storage: str | None = None,
    name: str = "sweep",
    progress: str = "bar",
    total: int | None = None,
    done: int = 0,
) -> int:
    """Train ``rows`` (plan rows) as Tune trials; each writes ``<out>/results/<trial_id>.parquet``.

    :param resources: per trial, ``{"cpu": 1, "gpu": 0}`` by default (fractions allowed)
    :param sb3: per algorithm, extra SB3 constructor arguments (the study's ``[sb3.*]`` tables)
    :param sensitivity: ``{"delta", "episodes"}`` to record S(theta) of every policy; None skips it
    :param retries: Tune retries of a trial whose worker died (``FailureConfig.max_failures``)
    :param max_concurrent: cap on trials at once (default: as many as the resources allow)
    :param address: Ray cluster to use (``"auto"``, ``"ray://host:10001"``); None starts an
        embedded local Ray unless one is already initialized
    :param storage: Tune's storage path (local folder or cloud URI); default ``<out>/tune``
    :param progress: ``"bar"``, ``"log"`` or ``"off"``
    :param total, done: the whole study's size and what was done before, for the progress bar
    :return: the number of trials run
    """
    if not rows:
        return 0
    resources = {"cpu": 1, "gpu": 0, **(resources or {})}
    out = str(out) if "://" in str(out) else str(Path(out).resolve())
    plan = {row["trial_id"]: dict(row) for row in rows}
    options = TrialOptions(
        out=out,
        sb3=dict(sb3 or {}),
        cpu=resources["cpu"],
        gpu=resources["gpu"],
        save_models=save_models,
        sensitivity=sensitivity,
    )
    started = _connect(address, quiet=progress == "bar")
    # Without the auto loggers Tune finds no result.json per trial and says so for every trial.
    logging.getLogger("ray.tune.analysis.experiment_analysis").setLevel(logging.ERROR)
    bar = Progress(total or len(rows), done=done, mode=progress)
    try:
        size = chunk_size(ray.cluster_resources().get("CPU", 1) / max(resources["cpu"], 1e-9))
        fit_in_chunks(
            tune.with_parameters(_train, plan=plan, options=options),
            list(plan),
            resources,
            size,
            storage_path=storage or _join(out, "tune"),
            name=name,
            max_concurrent=max_concurrent,
            retries=retries,
            callbacks=[bar, _RecordLostTrials(plan, out)],
        )
    finally:
        bar.close()
        if started:
            ray.shutdown()
    return len(rows)


def chunk_size(slots: float) -> int:
    """Trials per Tuner run given ``slots`` trials at once.

    Tune's driver grows by ~30 KiB per trial of a run (``benchmarks/bench_scheduling.py``); runs of
    at most this many trials keep it flat. Each run ends by waiting for its slowest trial, so a run
    holds at least 50 trials per slot to keep that idle tail near 1% of the run.
    """
    return max(TRIALS_PER_RUN, int(50 * slots))


def fit_in_chunks(
    trainable: Any,
    trial_ids: Sequence[str],
    resources: Mapping[str, float],
    size: int,
    *,
    name: str = "sweep",
    **tuner_kwargs: Any,
) -> None:
    """Run the trials ``size`` at a time, one :func:`build_tuner` run each (``<name>-part<k>``).

    Tune's driver keeps a Trial object per trial until ``fit()`` returns; a fresh Tuner per chunk
    lets the driver's memory stay flat however long the study.
    """
    for part, first in enumerate(range(0, len(trial_ids), size)):
        tuner = build_tuner(
            trainable,
            trial_ids[first : first + size],
            resources,
            name=f"{name}-part{part + 1}" if len(trial_ids) > size else name,
            **tuner_kwargs,
        )
        tuner.fit()
        del tuner


def build_tuner(
    trainable: Any,
    trial_ids: Sequence[str],
    resources: Mapping[str, float],
    *,
    storage_path: str,
    name: str = "sweep",
    max_concurrent: int | None = None,
    retries: int = 2,
    callbacks: Sequence[tune.Callback] = (),
) -> tune.Tuner:
    """The Tune setup of every sweep: one trial of ``trainable`` per id (``config["trial_id"]``).

    :func:`run_plan` passes its trainable; ``benchmarks/bench_scheduling.py`` passes a trivial one
    to measure this very setup's per-trial cost.
    """
    return tune.Tuner(
        tune.with_resources(trainable, dict(resources)),
        param_space={"trial_id": tune.grid_search(list(trial_ids))},
        tune_config=tune.TuneConfig(
            max_concurrent_trials=max_concurrent,
            reuse_actors=True,  # one actor per CPU imports torch and SB3 once, not once per trial
            trial_name_creator=lambda t: t.config["trial_id"],
            trial_dirname_creator=lambda t: t.config["trial_id"],
        ),
        run_config=tune.RunConfig(
            name=f"{name}-{time.strftime('%Y%m%d-%H%M%S')}",
            storage_path=storage_path,
            verbose=0,
            failure_config=tune.FailureConfig(max_failures=retries),
            checkpoint_config=tune.CheckpointConfig(num_to_keep=1),
            callbacks=list(callbacks),
        ),
    )


def sweep(
    study: Study,
    out: str | os.PathLike,
    *,
    max_concurrent: int | None = None,
    address: str | None = None,
    storage: str | None = None,
    progress: str = "bar",
    retry_failed: bool = False,
) -> Summary:
    """Run ``study`` into ``out``, training only the planned trials that have no row yet.

    Writes ``study.toml`` and ``plan.parquet`` first (or checks that those already there match),
    so a rerun on the same folder resumes and a different study cannot mix into it.
    """
    start = time.perf_counter()
    rows = build_plan(study)
    write_plan(study, rows, out)
    have = finished(out)
    if retry_failed:
        failed = [trial_id for trial_id, status in have.items() if status == "failed"]
        remove_rows(out, failed)
        have = {k: v for k, v in have.items() if k not in failed}
    todo = [row for row in rows if row["trial_id"] not in have]
    ran = run_plan(
        todo,
        out,
        resources=study.resources,
        sb3=study.sb3,
        save_models=study.save_models,
        sensitivity=study.sensitivity if study.sensitivity.get("enabled") else None,
        retries=study.retries,
        max_concurrent=max_concurrent,
        address=address,
        storage=storage,
        name=study.name,
        progress=progress,
        total=len(rows),
        done=len(rows) - len(todo),
    )
    have = finished(out)
    statuses = [have.get(row["trial_id"]) for row in rows]
    return Summary(
        planned=len(rows),
        ok=statuses.count("ok"),
        failed=statuses.count("failed"),
        missing=statuses.count(None),
        ran=ran,
        wall_s=time.perf_counter() - start,
    )


def _connect(address: str | None, quiet: bool) -> bool:
    """Connect to Ray; True if this call started it (and should shut it down)."""
    if ray.is_initialized():
        return False
    if address:
        ray.init(address=address, logging_level=logging.WARNING)
    else:
        # "local": never attach to some other Ray that happens to run on this machine.
        # A free dashboard port leaves 8265 to a `ray start` head (jobs go there, not here).
        ray.init(
            address="local",
            include_dashboard=False,
            dashboard_port=_free_port(),
            logging_level=logging.WARNING,
            log_to_driver=not quiet,
        )
    return True


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _join(out: str, *parts: str) -> str:
    return "/".join([out.rstrip("/"), *parts])
