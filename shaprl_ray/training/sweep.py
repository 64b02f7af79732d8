"""Run a study with Ray Tune: one Tune trial per plan row, each writing its own dataset row.

The row file ``<out>/results/<trial_id>.parquet`` is the only record of "done": a trial writes it
atomically from inside its Tune worker before it reports, so killing the driver at any moment
loses at most the trials that were running, and running the same sweep again trains exactly the
plan rows without a row file. Tune's own experiment state (under ``<out>/tune/`` or ``storage``)
is kept for inspection and the dashboard, not for resuming. The output folder's layout belongs to
:class:`~shaprl_ray.store.results.ResultStore`.

The same :func:`run_plan` serves an embedded local Ray (``shaprl sweep``), a cluster job
(``jobs/sweep.py``) and ``shaprl validate`` (explicit plan rows with ``row_kind = "validation"``).
"""

from __future__ import annotations

import logging
import math
import os
import socket
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import ray
from ray import tune

from shaprl_ray.store.results import ResultStore
from shaprl_ray.store.schema import failed_row
from shaprl_ray.study.plan import build_plan
from shaprl_ray.study.study import Resources, SensitivityOptions, Study
from shaprl_ray.training.progress import Progress
from shaprl_ray.training.trial import PROVENANCE, run_trial

logger = logging.getLogger(__name__)

#: Trials per Tuner run on a small cluster (see :func:`chunk_size`).
TRIALS_PER_RUN = 1000


@dataclass(frozen=True)
class TrialOptions:
    """What every trial of a run shares besides its plan row (the study's trial settings)."""

    sb3: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    """Per algorithm, extra SB3 constructor arguments (the study's ``[sb3.*]`` tables)."""
    resources: Resources = field(default_factory=Resources)
    """What each trial holds (Ray resources)."""
    save_models: bool = False
    """Keep each trained policy under ``<out>/models/``."""
    sensitivity: SensitivityOptions | None = None
    """Record S(theta) of every policy with these settings; None skips it."""
    protocol: str = "fixed"
    """How each trial trains and evaluates (the study's ``protocol``)."""

    @classmethod
    def of(cls, study: Study) -> TrialOptions:
        """The trial settings of ``study``."""
        return cls(
            sb3=study.sb3,
            resources=study.resources,
            save_models=study.save_models,
            sensitivity=study.sensitivity if study.sensitivity.enabled else None,
            protocol=study.protocol,
        )


@dataclass(frozen=True)
class RunOptions:
    """How a run is scheduled (none of it changes what a trial computes)."""

    retries: int = 2
    """Tune retries of a trial whose worker died (``FailureConfig.max_failures``)."""
    max_concurrent: int | None = None
    """Cap on trials at once (default: as many as the resources allow)."""
    address: str | None = None
    """Ray cluster (``"auto"``, ``"ray://host:10001"``); None starts an embedded local Ray unless one
    is already initialized."""
    storage: str | None = None
    """Tune's storage path (local folder or cloud URI); default ``<out>/tune``."""
    name: str = "sweep"
    """Name of the Tune experiment (a time stamp is appended)."""
    progress: str = "bar"
    """``"bar"`` (tqdm), ``"log"`` (a line every 30 s, for job logs) or ``"off"``."""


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


def _train(config: dict[str, Any], plan: Mapping[str, Mapping[str, Any]], out: str, options: TrialOptions) -> None:
    """The Tune trainable: run one plan row and write its dataset row."""
    row = plan[config["trial_id"]]
    store = ResultStore(out)
    if store.has_row(row["trial_id"]):  # a retried trial whose first attempt got as far as writing
        logger.debug("trial %s already has a row; not training it again", row["trial_id"])
        tune.report({"status": store.row_status(row["trial_id"]) or "ok", "skipped": True})
        return
    with tempfile.TemporaryDirectory() as tmp:
        model_dir = None
        if options.save_models:
            model_dir = store.local_models_dir() or tmp
        result = run_trial(
            row,
            sb3=options.sb3.get(row["algorithm"]),
            threads=max(1, math.floor(options.resources.cpu)),
            device="cuda" if options.resources.gpu > 0 else "cpu",
            model_dir=model_dir,
            sensitivity=options.sensitivity,
            protocol=options.protocol,
        )
        if result.get("model_path"):
            result["model_path"] = store.put_model(result["model_path"])
        store.write_row(result)
    gap = result["gap"] if result["gap"] is not None else math.nan
    tune.report({"status": result["status"], "gap": gap, "wall_s": result["wall_s"]})


class _RecordLostTrials(tune.Callback):
    """A trial whose worker kept dying (after the study's retries) still gets a failed row."""

    def __init__(self, plan: Mapping[str, Mapping[str, Any]], out: str) -> None:
        self.plan, self.store = plan, ResultStore(out)

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        error = trial.get_error()
        message = " ".join(str(error).split())[-1500:] if error else "unknown error"
        row = {**self.plan[trial.config["trial_id"]], "provenance": PROVENANCE}
        self.store.write_row(failed_row(row, f"worker failed after {trial.num_failures} attempt(s): {message}"))


def run_plan(
    rows: Sequence[Mapping[str, Any]],
    out: str | os.PathLike,
    trials: TrialOptions = TrialOptions(),
    run: RunOptions = RunOptions(),
    *,
    already_done: int = 0,
) -> int:
    """Train ``rows`` (plan rows) as Tune trials; each writes ``<out>/results/<trial_id>.parquet``.

    :param trials: what every trial shares (SB3 overrides, resources, models, S(theta))
    :param run: how the trials are scheduled (retries, concurrency, cluster, storage, progress)
    :param already_done: trials of the same study that had a row before this run (progress bar)
    :return: the number of trials run
    """
    if not rows:
        return 0
    store = ResultStore(out)
    plan = {row["trial_id"]: row for row in rows}
    started = connect_ray(run.address, quiet=run.progress == "bar")
    # Without the auto loggers Tune finds no result.json per trial and says so for every trial.
    logging.getLogger("ray.tune.analysis.experiment_analysis").setLevel(logging.ERROR)
    bar = Progress(len(rows) + already_done, done=already_done, mode=run.progress)
    resources = {"cpu": trials.resources.cpu, "gpu": trials.resources.gpu}
    try:
        size = chunk_size(ray.cluster_resources().get("CPU", 1) / max(trials.resources.cpu, 1e-9))
        fit_in_chunks(
            tune.with_parameters(_train, plan=plan, out=store.location, options=trials),
            list(plan),
            resources,
            size,
            storage_path=run.storage or store.tune_dir,
            name=run.name,
            max_concurrent=run.max_concurrent,
            retries=run.retries,
            callbacks=[bar, _RecordLostTrials(plan, store.location)],
        )
    finally:
        bar.close()
        if started:
            ray.shutdown()
    return len(rows)


def chunk_size(slots: float) -> int:
    """Trials per Tuner run given ``slots`` trials at once.

    Tune's driver grows by ~30 KiB per trial of a run (``benchmarks/bench_driver_memory.py``); runs
    of at most this many trials keep it flat. Each run ends by waiting for its slowest trial, so a
    run holds at least 50 trials per slot to keep that idle tail near 1% of the run.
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
        chunk = trial_ids[first : first + size]
        logger.debug("Tuner run %d: trials %d to %d", part + 1, first, first + len(chunk) - 1)
        tuner = build_tuner(
            trainable,
            chunk,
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
    # The default JSON/CSV/TensorBoard loggers keep every trial's results in the driver (ray issue
    # 64231: ~300 KB a trial, ~3 GB for the paper's 9,600). The dataset rows are our results.
    # Tune reads both variables when it builds and runs the Tuner, not at import.
    os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")
    # Tune's own table and banner: with verbose=0 only the legacy reporter is fully quiet.
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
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
    run: RunOptions = RunOptions(),
    *,
    retry_failed: bool = False,
) -> Summary:
    """Run ``study`` into ``out``, training only the planned trials that have no row yet.

    Writes ``study.toml`` and ``plan.parquet`` first (or checks that those already there match),
    so a rerun on the same folder resumes and a different study cannot mix into it. The command
    line goes to ``command.txt``.
    """
    start = time.perf_counter()
    rows = build_plan(study)
    store = ResultStore(out)
    store.write_plan(study.to_toml(), rows)
    store.record_command(sys.argv)
    have = store.statuses()
    if retry_failed:
        failed = [trial_id for trial_id, status in have.items() if status == "failed"]
        store.remove_rows(failed)
        have = {k: v for k, v in have.items() if k not in failed}
    todo = [row for row in rows if row["trial_id"] not in have]
    run = replace(run, retries=study.retries, name=study.name)
    ran = run_plan(todo, store.location, TrialOptions.of(study), run, already_done=len(rows) - len(todo))
    have = store.statuses()
    statuses = [have.get(row["trial_id"]) for row in rows]
    return Summary(
        planned=len(rows),
        ok=statuses.count("ok"),
        failed=statuses.count("failed"),
        missing=statuses.count(None),
        ran=ran,
        wall_s=time.perf_counter() - start,
    )


def connect_ray(address: str | None, quiet: bool) -> bool:
    """Connect to Ray; True if this call started it (and should shut it down).

    :param address: a cluster to attach to; None starts an embedded local Ray
    :param quiet: keep the workers' output off the driver's terminal (a progress bar owns it)
    """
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
            dashboard_port=free_port(),
            logging_level=logging.WARNING,
            log_to_driver=not quiet,
        )
    return True


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]
