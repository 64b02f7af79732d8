"""Run a study with Ray Tune: one Tune trial per plan row, each writing its own dataset row.

The row file ``<out>/results/<trial_id>.parquet`` is the only record of "done": a trial writes it
atomically from inside its Tune worker before it reports, so killing the driver at any moment
loses at most the trials that were running, and running the same sweep again trains exactly the
plan rows without a finished row. Tune's own experiment state (under ``<out>/tune/`` or
``storage``) is kept for inspection, not for resuming. The output folder's layout belongs to
:class:`~shaprl_ray.store.results.ResultStore`.

What a cluster adds, and how the sweep meets it:

- **Shared storage, checked before training** (:mod:`~shaprl_ray.training.cluster`).
- **Infrastructure is not the trial's fault** (:mod:`~shaprl_ray.training.failures`): a trial
  Tune gave up on gets a ``lost`` row, and is trained again on a rerun while it has attempts left.
- **One driver per folder** (:mod:`~shaprl_ray.training.lease`): a named actor on the cluster
  and a lease in the folder.
- **The stored plan is the source of truth** on resume, and the longest trials (SAC, DDPG) run
  first so the tail of a run is made of short ones.

The same :func:`run_plan` serves an embedded local Ray (``shaprl sweep``), a cluster job
(``jobs/sweep.py``) and ``shaprl validate`` (explicit plan rows with ``row_kind = "validation"``).

The module's length is the sweep's one run, from a study to Tune's Tuner runs and back to its
outcome (the trainable, the chunks, the watch, the estimate and the measured figure); the Ray
connection, the failures and the folder's lease live beside it.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import pyarrow as pa
import ray
from ray import tune

from shaprl_ray.common import TRACKED_LIBRARIES
from shaprl_ray.envs.testbed import check_testbed
from shaprl_ray.errors import StudyError
from shaprl_ray.store.results import ResultStore, adopt_credentials
from shaprl_ray.store.trust import model_key
from shaprl_ray.study.cost import estimate
from shaprl_ray.study.plan import PlanRow, build_plan
from shaprl_ray.study.study import Resources, SensitivityOptions, Study, TrackingOptions, resumed_study
from shaprl_ray.training.backends import check_backend
from shaprl_ray.training.cluster import (
    UNSHARED,
    UnsharedNodeStopper,
    check_cuda,
    connect_ray,
    not_visible_message,
    refuse_client_mode,
)
from shaprl_ray.training.failures import RecordLostTrials, attempts_cap_message
from shaprl_ray.training.lease import hold_folder
from shaprl_ray.training.progress import Progress
from shaprl_ray.training.tracking import TENSORBOARD_DIR, check_tracking, tune_callbacks
from shaprl_ray.training.trial import PROVENANCE, run_trial
from shaprl_ray.vocab import FINISHED, Testbed

logger = logging.getLogger(__name__)

#: Trials per Tuner run at least (see :func:`chunk_size`): the paper's 9,600 run as one.
TRIALS_PER_RUN = 20_000
#: CPU time of one training step relative to PPO's (``benchmarks/results/core_hours.json``: SAC
#: and DDPG trials take about ten times PPO's and A2C's); :func:`longest_first` orders by it.
STEP_COST = {"SAC": 9.9, "DDPG": 8.7, "PPO": 1.0, "A2C": 0.94}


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
    checkpoints: tuple[int, ...] = ()
    """Training steps before the end at which each trial also evaluates its policy (a row each)."""
    backend: str = "sb3"
    """Whose learners train (the study's ``backend``)."""
    model_key: bytes | None = None
    """The driver's user's model key, which seals each saved model (:mod:`~shaprl_ray.store.trust`)."""
    testbed: Testbed | None = None
    """The environments each trial trains and evaluates in (the study's testbed, declared); None:
    the built-in testbed the plan row's ids belong to."""
    tracking: TrackingOptions = field(default_factory=TrackingOptions)
    """Logs of training as it runs (the study's ``[tracking]``)."""

    @classmethod
    def of(cls, study: Study) -> TrialOptions:
        """The trial settings of ``study``."""
        return cls(
            sb3=study.sb3,
            resources=study.resources,
            save_models=study.save_models,
            sensitivity=study.sensitivity if study.sensitivity.enabled else None,
            protocol=study.protocol,
            checkpoints=study.budgets[:-1],
            backend=study.backend,
            testbed=study.declared_testbed,
            tracking=study.tracking,
        )


@dataclass(frozen=True)
class RunOptions:
    """How a run is scheduled (none of it changes what a trial computes)."""

    retries: int = 2
    """Tune retries of a trial whose worker died (``FailureConfig.max_failures``)."""
    max_attempts: int | None = None
    """Cap on the starts of one trial over every run on the folder; default ``2 x (retries + 1)``."""
    max_concurrent: int | None = None
    """Cap on trials at once (default: as many as the resources allow)."""
    address: str | None = None
    """Ray cluster (``"auto"``, ``"10.0.0.1:6379"``); None starts an embedded local Ray unless one
    is already initialized. Ray Client (``ray://``) needs a URI ``out``."""
    storage: str | None = None
    """Tune's storage path (local folder or cloud URI); default ``<out>/tune``."""
    name: str = "sweep"
    """Name of the Tune experiment (a time stamp is appended)."""
    progress: str = "bar"
    """``"bar"`` (tqdm), ``"log"`` (a line every 30 s, for job logs) or ``"off"``."""
    gpu_wait_s: float = 300.0
    """With ``resources.gpu > 0``: how long the up-front CUDA check waits for a node with a GPU
    (the autoscaler may have to launch one), seconds."""

    def attempts_cap(self) -> int:
        return self.max_attempts if self.max_attempts is not None else 2 * (self.retries + 1)


@dataclass(frozen=True)
class SweepOutcome:
    """Counts of a sweep's output folder after a run."""

    planned: int
    ok: int
    failed: int
    missing: int
    ran: int
    wall_s: float
    lost: int = 0
    cpu_h: float = 0.0
    """CPU core-hours of the trials this run trained, measured (their rows' ``cpu_s``)."""
    estimated_cpu_h: float | None = None
    """What the cost model estimates for those same trials (:mod:`shaprl_ray.study.cost`): an
    interrupted run is compared on what it trained, not on what it set out to."""

    def line(self) -> str:
        lost = f"{self.lost} lost, " if self.lost else ""
        cost = ""
        if self.ran:
            cost = f"; {self.cpu_h:.3g} core-hours measured"
            if self.estimated_cpu_h:
                cost += f" against {self.estimated_cpu_h:.3g} estimated ({self.cpu_h / self.estimated_cpu_h:.2f}x)"
        return (
            f"{self.ok + self.failed + self.lost}/{self.planned} trials have a row ({self.ok} ok, {self.failed} "
            f"failed, {lost}{self.missing} missing); this run trained {self.ran} in {self.wall_s / 60:.1f} min{cost}"
        )


@dataclass(frozen=True)
class _Guard:
    """What each trial checks before it trains (see :func:`_train`)."""

    marker: str | None = None
    """The run's storage marker; a node that does not see it trains nothing. None: no check."""
    max_attempts: int | None = None
    """A trial already started this often over every run is lost, not started again."""
    lease_token: str | None = None
    """The driver's lease: a trial writes only while the folder's lease is this one. None: no check."""


def _train(
    config: dict[str, Any],
    plan: Mapping[str, Mapping[str, Any]],
    out: str,
    options: TrialOptions,
    guard: _Guard = _Guard(),
) -> None:
    """The Tune trainable: run one plan row and write its dataset row."""
    row = plan[config["trial_id"]]
    trial_id = row["trial_id"]
    store = ResultStore(out, lease_token=guard.lease_token)
    node = {"node_id": ray.get_runtime_context().get_node_id(), "hostname": socket.gethostname()}
    if guard.marker is not None and not store.sees_marker(guard.marker):
        # A node that joined after the up-front check and writes to a disk of its own: nothing
        # it wrote would reach the driver. Say so instead of training; UnsharedNodeStopper ends the run.
        tune.report({"status": UNSHARED, **node})
        return
    status = store.row_status(trial_id)
    if status in FINISHED:  # a retried trial whose earlier attempt got as far as writing
        logger.debug("trial %s already has a row; not training it again", trial_id)
        tune.report({"status": status, "skipped": True})
        return
    if guard.max_attempts is not None and store.attempts(trial_id) >= guard.max_attempts:
        lost = {**row, "provenance": PROVENANCE, "attempts": store.attempts(trial_id)}
        store.write_lost_row(lost, attempts_cap_message(guard.max_attempts), "attempts")
        tune.report({"status": "lost"})
        return
    attempts = store.begin_attempt(trial_id, {**node, "pid": os.getpid(), "time": time.time()})
    # The model is saved outside the folder first: put_model publishes it whole, then the row.
    with tempfile.TemporaryDirectory() as tmp:
        rows = run_trial(
            row,
            sb3=options.sb3.get(row["algorithm"]),
            threads=max(1, math.floor(options.resources.cpu)),
            device="cuda" if options.resources.gpu > 0 else "cpu",
            model_dir=tmp if options.save_models else None,
            sensitivity=options.sensitivity,
            protocol=options.protocol,
            checkpoints=options.checkpoints,
            backend=options.backend,
            testbed=options.testbed,
            tensorboard_dir=store.path(TENSORBOARD_DIR) if options.tracking.tensorboard else None,
        )
        for r in rows:
            r.update(node, attempts=attempts)
        result = rows[-1]
        if result.get("model_path"):
            result.update(store.put_model(result["model_path"], trial_id, options.model_key))
        if not store.write_trial(rows) and result.get("model_path"):
            store.remove_model(result["model_path"])  # another attempt finished first: its model stays
    gap = result["gap"] if result["gap"] is not None else math.nan
    tune.report({"status": result["status"], "gap": gap, "wall_s": result["wall_s"]})


def run_plan(
    rows: Sequence[Mapping[str, Any]],
    out: str | os.PathLike,
    trials: TrialOptions = TrialOptions(),
    run: RunOptions = RunOptions(),
    *,
    already_done: int = 0,
) -> int:
    """Train ``rows`` (plan rows) as Tune trials; each writes ``<out>/results/<trial_id>.parquet``.

    Before any training: the backend's check (:func:`~shaprl_ray.training.backends.check_backend`),
    the folder's lock (:func:`~shaprl_ray.training.lease.hold_folder`), the shared-storage check
    (:func:`~shaprl_ray.training.cluster.check_shared_storage`) and, with ``resources.gpu > 0``,
    the CUDA check (:func:`~shaprl_ray.training.cluster.check_cuda`); each raises
    :class:`StudyError` with one line.

    :param trials: what every trial shares (SB3 overrides, resources, models, S(theta))
    :param run: how the trials are scheduled (retries, concurrency, cluster, storage, progress)
    :param already_done: trials of the same study that had a row before this run (progress bar)
    :return: the number of trials trained to a row in this run (ok or failed; not those skipped
        because an earlier attempt had written theirs, nor lost ones)
    """
    if not rows:
        return 0
    check_backend(trials.backend, trials.sb3)
    store = ResultStore(out)
    refuse_client_mode(run.address, store.location)
    if trials.save_models and trials.model_key is None:
        trials = replace(trials, model_key=model_key(create=True))
    # A lost trial's row names its testbed, which a declared testbed's ids cannot tell.
    named = {"testbed": trials.testbed.name} if trials.testbed is not None else {}
    plan = {row["trial_id"]: {**row, **named} for row in rows}
    started = connect_ray(run.address, quiet=run.progress == "bar")
    # Without the auto loggers Tune finds no result.json per trial and says so for every trial.
    logging.getLogger("ray.tune.analysis.experiment_analysis").setLevel(logging.ERROR)
    try:
        with hold_folder(store, trials.resources, embedded=started and not run.address) as hold:
            store.lease_token = hold.token
            if trials.resources.gpu > 0:
                check_cuda(trials.resources.gpu, run.gpu_wait_s)
            bar = Progress(len(rows) + already_done, done=already_done, mode=run.progress)
            watch = UnsharedNodeStopper()
            try:
                size = chunk_size(ray.cluster_resources().get("CPU", 1) / max(trials.resources.cpu, 1e-9))
                guard = _Guard(marker=hold.marker, max_attempts=run.attempts_cap(), lease_token=hold.token)
                fit_in_chunks(
                    tune.with_parameters(_train, plan=plan, out=store.location, options=trials, guard=guard),
                    list(plan),
                    trials.resources.ray_resources(),
                    size,
                    storage_path=str(adopt_credentials(run.storage)) if run.storage else store.tune_dir,
                    name=run.name,
                    max_concurrent=run.max_concurrent,
                    retries=run.retries,
                    callbacks=[
                        bar,
                        RecordLostTrials(plan, store.location, hold.token),
                        *tune_callbacks(trials.tracking, store.location, run.name),
                    ],
                    stop=watch,
                    check=store.check_lease,
                )
            finally:
                bar.close()
            if watch.unshared:
                raise StudyError(
                    not_visible_message(store, watch.unshared, "joined during the run; the run was stopped")
                )
    finally:
        if started:
            ray.shutdown()
    return bar.trained


def chunk_size(slots: float) -> int:
    """Trials per Tuner run given ``slots`` trials at once now.

    Tune's driver grows by ~30 KiB per trial of a run (``benchmarks/bench_driver_memory.py``):
    20,000 trials are ~600 MiB, which a head holds easily, so studies up to that size run as one
    Tuner run, with one tail and no node churn between runs. Larger ones are split into runs of
    at least 50 trials per slot, which keeps each run's idle tail near 1% of it. The slots are
    those of the cluster when the run starts (on an autoscaling cluster, often none yet), which
    is why the floor, not the slots, decides at the paper's scale.
    """
    return max(TRIALS_PER_RUN, int(50 * slots))


def longest_first(rows: Sequence[PlanRow]) -> list[PlanRow]:
    """``rows`` with the longest trials first (:data:`STEP_COST` x ``train_steps``), the plan's
    order otherwise: the last trials of a run are then short ones, so its tail is short (LPT)."""
    return sorted(rows, key=lambda row: -STEP_COST.get(row["algorithm"], 1.0) * row["train_steps"])


def fit_in_chunks(
    trainable: Any,
    trial_ids: Sequence[str],
    resources: Mapping[str, float],
    size: int,
    *,
    name: str = "sweep",
    stop: UnsharedNodeStopper | None = None,
    check: Callable[[], None] = lambda: None,
    **tuner_kwargs: Any,
) -> None:
    """Run the trials ``size`` at a time, one :func:`build_tuner` run each (``<name>-part<k>``).

    Tune's driver keeps a Trial object per trial until ``fit()`` returns; a fresh Tuner per chunk
    lets the driver's memory stay flat however long the study. A run stopped by ``stop`` ends the
    loop, and ``check`` (the driver's lease, say) raises to end it before the next chunk.
    """
    for part, first in enumerate(range(0, len(trial_ids), size)):
        check()
        chunk = trial_ids[first : first + size]
        logger.debug("Tuner run %d: trials %d to %d", part + 1, first, first + len(chunk) - 1)
        tuner = build_tuner(
            trainable,
            chunk,
            resources,
            name=f"{name}-part{part + 1}" if len(trial_ids) > size else name,
            stop=stop,
            **tuner_kwargs,
        )
        tuner.fit()
        del tuner
        if stop is not None and stop.stop_all():
            return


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
    stop: tune.Stopper | None = None,
) -> tune.Tuner:
    """The Tune setup of every sweep: one trial of ``trainable`` per id (``config["trial_id"]``),
    started in the order of ``trial_ids``.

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
            stop=stop,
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
    retry_lost: bool = False,
) -> SweepOutcome:
    """Run ``study`` into ``out``, training only the planned trials that have no finished row yet.

    On a new folder it writes ``study.toml`` and ``plan.parquet`` first (create-only); on a folder
    that has them, the stored plan is the one trained, after checking that ``study`` is the
    stored study (only :data:`~shaprl_ray.study.study.SCHEDULING_KEYS` may differ). The command
    line goes to ``command.txt``. Lost trials are trained again while they have attempts left.

    :param retry_failed: also retrain the trials whose row says ``failed``
    :param retry_lost: give the lost trials a fresh allowance of attempts (after they reached the cap)
    """
    start = time.perf_counter()
    check_backend(study.backend, study.sb3)
    if not study.declared_testbed.builtin:
        # The built-in pybullet-gym testbed differs from MuJoCo's on purpose (the paper's environments,
        # envs/pybullet_gym/differences.py); a declared one must match its two sides.
        check_testbed(study.declared_testbed, study.tasks)
    store = ResultStore(out)
    check_tracking(study.tracking, store.local)
    refuse_client_mode(run.address, store.location)
    run = replace(run, retries=study.retries, name=study.name)
    cap = run.attempts_cap()
    # On a cluster, connect first: the folder's lock and the storage check come before anything
    # is written. An embedded Ray is started only if there is something to train (run_plan).
    started = connect_ray(run.address, quiet=run.progress == "bar") if run.address else False
    try:
        with hold_folder(store, study.resources, embedded=False) as hold:
            store.lease_token = hold.token
            study, rows = plan_of(study, store)
            store.record_command(sys.argv)
            before = store.inventory()
            have = _statuses(before)
            if retry_failed:
                failed = [trial_id for trial_id, status in have.items() if status == "failed"]
                store.remove_rows(failed)
                have = {k: v for k, v in have.items() if k not in failed}
            if retry_lost:
                store.clear_attempts([trial_id for trial_id, status in have.items() if status == "lost"])
            attempts = store.attempt_counts()
            todo = []
            for row in rows:
                trial_id = row["trial_id"]
                if have.get(trial_id) not in (None, "lost"):
                    continue
                if attempts.get(trial_id, 0) < cap:
                    todo.append(row)
                elif trial_id not in have:  # it kept being cut off (a driver killed each time)
                    lost = {
                        **row,
                        "provenance": PROVENANCE,
                        "attempts": attempts[trial_id],
                        "testbed": study.testbed_name,
                    }
                    store.write_lost_row(lost, attempts_cap_message(cap), "attempts")
            done = len(rows) - len(todo)
            forecast = estimate(study, trials=todo) if todo else None
            if forecast is not None:
                print(f"shaprl sweep: estimate: {forecast.line()}", flush=True)
            ran = run_plan(longest_first(todo), store.location, TrialOptions.of(study), run, already_done=done)
            after = store.inventory()
    finally:
        if started:
            ray.shutdown()
    drift = version_drift(before, after)
    if drift:
        logger.warning("%s: %s", store.location, drift)
        print(f"shaprl sweep: warning: {drift}", file=sys.stderr)
    now = _statuses(after)
    statuses = [now.get(row["trial_id"]) for row in rows]
    cpu_h, estimated_cpu_h = trained_cost(study, todo, before, after)
    return SweepOutcome(
        planned=len(rows),
        ok=statuses.count("ok"),
        failed=statuses.count("failed"),
        lost=statuses.count("lost"),
        missing=statuses.count(None),
        ran=ran,
        wall_s=time.perf_counter() - start,
        cpu_h=cpu_h,
        estimated_cpu_h=estimated_cpu_h,
    )


def trained_cost(
    study: Study, todo: Sequence[Mapping[str, Any]], before: pa.Table, after: pa.Table
) -> tuple[float, float | None]:
    """(measured, estimated) core-hours of the trials of ``todo`` that got a finished row between
    the inventories ``before`` and ``after``; estimated is None where a cell has no rate."""
    cpu_s = _trained_cpu_s(before, after)
    trained = [row for row in todo if row["trial_id"] in cpu_s]
    priced = estimate(study, trials=trained) if trained else None
    return sum(cpu_s.values()) / 3600, priced.cpu_h if priced is not None and not priced.unpriced else None


def _trained_cpu_s(before: pa.Table, after: pa.Table) -> dict[str, float]:
    """CPU seconds of each trial that got a finished row between ``before`` and ``after``."""
    old = set(zip(before.column("trial_id").to_pylist(), before.column("status").to_pylist(), strict=True))
    return {
        trial_id: cpu or 0.0
        for trial_id, status, cpu in zip(
            after.column("trial_id").to_pylist(),
            after.column("status").to_pylist(),
            after.column("cpu_s").to_pylist(),
            strict=True,
        )
        if status in FINISHED and (trial_id, status) not in old
    }


def _statuses(table: pa.Table) -> dict[str, str]:
    return dict(zip(table.column("trial_id").to_pylist(), table.column("status").to_pylist(), strict=True))


def plan_of(study: Study, store: ResultStore) -> tuple[Study, list[PlanRow]]:
    """The study and the plan to train into ``store``: the stored plan on a folder that has one,
    else a new one, written (create-only) with the study.

    The stored plan is the source of truth: re-deriving it through Ray Tune's sampling on a
    machine with another Ray or numpy could draw other configurations. ``study`` must be the
    stored study but for its :data:`~shaprl_ray.study.study.SCHEDULING_KEYS`; keys the folder
    predates take the values it was made with (:func:`~shaprl_ray.study.study.resumed_study`).
    """
    if not store.has_plan():
        rows = build_plan(study)
        store.write_plan(study.to_toml(), rows)  # create-only: a plan that won a race is checked
        return study, rows
    text = store.read_study_file()
    if text is None:  # a folder without its study (an import): the plan alone must match
        rows = build_plan(study)
        store.write_plan(study.to_toml(), rows)
        return study, rows
    study = resumed_study(text, study, store.location)
    rows = [PlanRow(**row) for row in store.read_plan_table().to_pylist()]  # type: ignore[typeddict-item]
    if build_plan(study) != rows:
        logger.warning(
            "%s: this installation would sample a different plan for the same study (another Ray or numpy); "
            "the stored plan is trained",
            store.location,
        )
    return study, rows


def version_drift(before: pa.Table, after: pa.Table) -> str | None:
    """A warning when rows new since ``before`` were trained with libraries that no earlier row
    was (another image mid-study); None when every new row matches some earlier row, or there
    were no earlier rows."""
    columns = list(TRACKED_LIBRARIES)

    def sets(table: pa.Table, keep: set[str] | None = None) -> set[tuple[Any, ...]]:
        ids = table.column("trial_id").to_pylist()
        values = zip(*(table.column(c).to_pylist() for c in columns), strict=True)
        return {v for i, v in zip(ids, values, strict=True) if (keep is None or i in keep) and any(v)}

    old = sets(before)
    old_rows = set(zip(before.column("trial_id").to_pylist(), before.column("status").to_pylist(), strict=True))
    new_ids = {
        i
        for i, s in zip(after.column("trial_id").to_pylist(), after.column("status").to_pylist(), strict=True)
        if (i, s) not in old_rows
    }
    new = sets(after, new_ids) - old
    if not old or not new:
        return None

    def show(versions: tuple[Any, ...]) -> str:
        return ", ".join(f"{c.removesuffix('_version')} {v}" for c, v in zip(columns, versions, strict=True))

    return (
        f"new rows were trained with other libraries ({'; '.join(sorted(show(v) for v in new))}) than the rows "
        f"already there ({'; '.join(sorted(show(v) for v in old))}): the study mixes versions"
    )
