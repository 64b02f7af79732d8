"""Run a study with Ray Tune: one Tune trial per plan row, each writing its own dataset row.

The row file ``<out>/results/<trial_id>.parquet`` is the only record of "done": a trial writes it
atomically from inside its Tune worker before it reports, so killing the driver at any moment
loses at most the trials that were running, and running the same sweep again trains exactly the
plan rows without a finished row. Tune's own experiment state (under ``<out>/tune/`` or
``storage``) is kept for inspection, not for resuming. The output folder's layout belongs to
:class:`~shaprl_ray.store.results.ResultStore`.

What a cluster adds, and how the sweep meets it:

- **Shared storage, checked before training.** Trials write their rows from whichever node runs
  them. A local ``out`` is used only if every node sees it: the driver writes a marker with a
  nonce, a zero-CPU probe pinned to each node reads it back, and a node that joins later checks
  it before its first trial (:func:`check_shared_storage`). Otherwise one line names the nodes,
  and nothing is trained.
- **Infrastructure is not the trial's fault.** A trial whose worker or node died is retried by
  Tune; if it never finishes it gets a ``lost`` row with its ``error_kind``, never a ``failed``
  one, and a finished row is never replaced. A rerun trains lost trials again, up to a cap on
  attempts over every run (``--max-attempts``); ``--retry-lost`` lifts the cap.
- **One driver per folder** (:class:`FolderLock`): a named actor on the cluster and a lease in
  the folder.
- **The stored plan is the source of truth** on resume, and the longest trials (SAC, DDPG) run
  first so the tail of a run is made of short ones.

The same :func:`run_plan` serves an embedded local Ray (``shaprl sweep``), a cluster job
(``jobs/sweep.py``) and ``shaprl validate`` (explicit plan rows with ``row_kind = "validation"``).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import math
import os
import re
import socket
import sys
import tempfile
import threading
import time
import tomllib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import pyarrow as pa
import ray
from ray import tune
from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

from shaprl_ray.common import TRACKED_LIBRARIES
from shaprl_ray.errors import StudyError
from shaprl_ray.store.results import LOCK_TTL_S, STUDY_FILE, Lease, ResultStore, is_uri
from shaprl_ray.study.plan import PlanRow, build_plan
from shaprl_ray.study.study import SCHEDULING_KEYS, Resources, SensitivityOptions, Study, parse_study
from shaprl_ray.training.backends import check_backend
from shaprl_ray.training.progress import Progress
from shaprl_ray.training.trial import PROVENANCE, run_trial

logger = logging.getLogger(__name__)

#: Trials per Tuner run at least (see :func:`chunk_size`): the paper's 9,600 run as one.
TRIALS_PER_RUN = 20_000
#: CPU time of one training step relative to PPO's (``benchmarks/results/core_hours.json``: SAC
#: and DDPG trials take about ten times PPO's and A2C's); :func:`longest_first` orders by it.
STEP_COST = {"SAC": 9.9, "DDPG": 8.7, "PPO": 1.0, "A2C": 0.94}
#: A trial's report when its node cannot see ``out``: it trained nothing, and the run stops.
UNSHARED = "unshared"
#: How long the up-front probes wait, seconds: a node's first task starts a Ray worker process.
PROBE_TIMEOUT_S = 60.0
#: Ray's native code logs INFO lines (such as its notice that it generated an authentication
#: token) straight to the driver's stderr while it starts; :func:`connect_ray` keeps them off it.
_NATIVE_INFO = re.compile(r"^\[\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} I \d+ \d+\] ")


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
    backend: str = "sb3"
    """Whose learners train (the study's ``backend``)."""

    @classmethod
    def of(cls, study: Study) -> TrialOptions:
        """The trial settings of ``study``."""
        return cls(
            sb3=study.sb3,
            resources=study.resources,
            save_models=study.save_models,
            sensitivity=study.sensitivity if study.sensitivity.enabled else None,
            protocol=study.protocol,
            backend=study.backend,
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
class Summary:
    """Counts of a sweep's output folder after a run."""

    planned: int
    ok: int
    failed: int
    missing: int
    ran: int
    wall_s: float
    lost: int = 0

    def line(self) -> str:
        lost = f"{self.lost} lost, " if self.lost else ""
        return (
            f"{self.ok + self.failed + self.lost}/{self.planned} trials have a row ({self.ok} ok, {self.failed} "
            f"failed, {lost}{self.missing} missing); this run trained {self.ran} in {self.wall_s / 60:.1f} min"
        )


@dataclass(frozen=True)
class _Guard:
    """What each trial checks before it trains (see :func:`_train`)."""

    marker: str | None = None
    """The run's storage marker; a node that does not see it trains nothing. None: no check."""
    max_attempts: int | None = None
    """A trial already started this often over every run is lost, not started again."""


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
    store = ResultStore(out)
    node = {"node_id": ray.get_runtime_context().get_node_id(), "hostname": socket.gethostname()}
    if guard.marker is not None and not store.sees_marker(guard.marker):
        # A node that joined after the up-front check and writes to a disk of its own: nothing
        # it wrote would reach the driver. Say so instead of training; the run stops (_Watch).
        tune.report({"status": UNSHARED, **node})
        return
    status = store.row_status(trial_id)
    if status in ("ok", "failed"):  # a retried trial whose earlier attempt got as far as writing
        logger.debug("trial %s already has a row; not training it again", trial_id)
        tune.report({"status": status, "skipped": True})
        return
    if guard.max_attempts is not None and store.attempts(trial_id) >= guard.max_attempts:
        lost = {**row, "provenance": PROVENANCE, "attempts": store.attempts(trial_id)}
        store.write_lost_row(lost, _cap_message(guard.max_attempts), "attempts")
        tune.report({"status": "lost"})
        return
    attempts = store.begin_attempt(trial_id, {**node, "pid": os.getpid(), "time": time.time()})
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
            backend=options.backend,
        )
        result.update(node, attempts=attempts)
        if result.get("model_path"):
            result["model_path"] = store.put_model(result["model_path"])
        store.write_row(result)
    gap = result["gap"] if result["gap"] is not None else math.nan
    tune.report({"status": result["status"], "gap": gap, "wall_s": result["wall_s"]})


def _cap_message(cap: int) -> str:
    return f"started {cap} times over the runs on this folder (the cap); shaprl sweep --retry-lost tries it again"


def error_kind(error: BaseException | None, text: str = "") -> str:
    """Why the infrastructure lost a trial (:data:`~shaprl_ray.vocab.ERROR_KINDS`), from the error
    Tune recorded for its last attempt, or from its text where Tune could not unpickle it."""
    from ray import exceptions as rex

    if error is None:
        return _error_kind_of_text(text)

    if isinstance(error, rex.RayTaskError):
        cause = getattr(error, "cause", None)
        if isinstance(cause, BaseException) and not isinstance(cause, rex.RayTaskError):
            return error_kind(cause)
        return "exception"
    if isinstance(error, rex.OutOfMemoryError):
        return "oom"
    if isinstance(error, rex.RayActorError):
        if error.preempted:
            return "preempted"
        return _death_named(str(error)) or "worker_died"
    if isinstance(error, rex.NodeDiedError):
        return "node_died"
    if isinstance(error, (rex.WorkerCrashedError, rex.LocalRayletDiedError)):
        return "worker_died"
    if isinstance(error, OSError):
        return "io"
    return "exception"


def _last_error(trial: Any) -> tuple[BaseException | None, str]:
    """The error of a trial's last attempt and its text. Tune writes both to the trial's local
    folder first and syncs them to the storage (a URI) later, so the local copies come first."""
    from ray import cloudpickle

    error: BaseException | None = None
    try:
        if trial.pickled_error_file and os.path.isfile(trial.pickled_error_file):
            with open(trial.pickled_error_file, "rb") as f:
                error = cloudpickle.load(f)
        else:
            error = trial.get_pickled_error()
    except Exception:  # an error Ray could not pickle: its text is all there is
        error = None
    if trial.error_file and os.path.isfile(trial.error_file):
        text = Path(trial.error_file).read_text(errors="replace")
    else:
        text = str(trial.get_error() or "")
    return error, text or (str(error) if error else "unknown error")


def _death_named(text: str) -> str | None:
    """``oom`` or ``node_died`` where Ray's own words (its GCS and raylet) say so, else None. A plain
    worker death's message lists the kernel's OOM killer among possible causes, so "OOM" alone
    says nothing."""
    if "running low on memory" in text or "killed due to memory pressure" in text:
        return "oom"
    return "node_died" if "because its node has died" in text else None


def _error_kind_of_text(text: str) -> str:
    """:func:`error_kind` from an error's text alone (Tune could not unpickle the error)."""
    actor_died = "ActorDiedError" in text or "worker process has died" in text or "actor died unexpectedly" in text
    return _death_named(text) or ("worker_died" if actor_died else "exception")


class _RecordLostTrials(tune.Callback):
    """A trial Tune gave up on (its worker or node kept dying) gets a ``lost`` row, never a
    ``failed`` one, and never in place of a finished row."""

    def __init__(self, plan: Mapping[str, Mapping[str, Any]], out: str) -> None:
        self.plan, self.store = plan, ResultStore(out)

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        trial_id = trial.config["trial_id"]
        error, text = _last_error(trial)
        message = " ".join(text.split())[-1500:]
        row = {**self.plan[trial_id], "provenance": PROVENANCE, "attempts": self.store.attempts(trial_id)}
        kind = error_kind(error, text)
        self.store.write_lost_row(row, f"lost after {trial.num_failures} failure(s) of its worker: {message}", kind)


class _Watch(tune.Stopper):
    """Stops the whole run when a trial reports that its node cannot see ``out``."""

    def __init__(self) -> None:
        self.unshared: dict[str, str] = {}

    def __call__(self, trial_id: str, result: dict[str, Any]) -> bool:
        if result.get("status") == UNSHARED:
            self.unshared[result["node_id"]] = result["hostname"]
        return False

    def stop_all(self) -> bool:
        return bool(self.unshared)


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
    the folder's lock (:class:`FolderLock`), the shared-storage check
    (:func:`check_shared_storage`) and, with ``resources.gpu > 0``, the CUDA check
    (:func:`check_cuda`); each raises :class:`StudyError` with one line.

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
    plan = {row["trial_id"]: row for row in rows}
    started = connect_ray(run.address, quiet=run.progress == "bar")
    # Without the auto loggers Tune finds no result.json per trial and says so for every trial.
    logging.getLogger("ray.tune.analysis.experiment_analysis").setLevel(logging.ERROR)
    try:
        with hold_folder(store, trials.resources, embedded=started and not run.address) as marker:
            if trials.resources.gpu > 0:
                check_cuda(trials.resources.gpu, run.gpu_wait_s)
            bar = Progress(len(rows) + already_done, done=already_done, mode=run.progress)
            watch = _Watch()
            try:
                size = chunk_size(ray.cluster_resources().get("CPU", 1) / max(trials.resources.cpu, 1e-9))
                guard = _Guard(marker=marker, max_attempts=run.attempts_cap())
                fit_in_chunks(
                    tune.with_parameters(_train, plan=plan, out=store.location, options=trials, guard=guard),
                    list(plan),
                    trials.resources.ray_resources(),
                    size,
                    storage_path=run.storage or store.tune_dir,
                    name=run.name,
                    max_concurrent=run.max_concurrent,
                    retries=run.retries,
                    callbacks=[bar, _RecordLostTrials(plan, store.location)],
                    stop=watch,
                )
            finally:
                bar.close()
            if watch.unshared:
                raise StudyError(_not_visible(store, watch.unshared, "joined during the run; the run was stopped"))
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
    stop: _Watch | None = None,
    **tuner_kwargs: Any,
) -> None:
    """Run the trials ``size`` at a time, one :func:`build_tuner` run each (``<name>-part<k>``).

    Tune's driver keeps a Trial object per trial until ``fit()`` returns; a fresh Tuner per chunk
    lets the driver's memory stay flat however long the study. A run stopped by ``stop`` ends the
    loop.
    """
    for part, first in enumerate(range(0, len(trial_ids), size)):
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
) -> Summary:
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
    store = ResultStore(out)
    refuse_client_mode(run.address, store.location)
    run = replace(run, retries=study.retries, name=study.name)
    cap = run.attempts_cap()
    # On a cluster, connect first: the folder's lock and the storage check come before anything
    # is written. An embedded Ray is started only if there is something to train (run_plan).
    started = connect_ray(run.address, quiet=run.progress == "bar") if run.address else False
    try:
        with hold_folder(store, study.resources, embedded=False):
            rows = plan_of(study, store)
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
                    lost = {**row, "provenance": PROVENANCE, "attempts": attempts[trial_id]}
                    store.write_lost_row(lost, _cap_message(cap), "attempts")
            done = len(rows) - len(todo)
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
    return Summary(
        planned=len(rows),
        ok=statuses.count("ok"),
        failed=statuses.count("failed"),
        lost=statuses.count("lost"),
        missing=statuses.count(None),
        ran=ran,
        wall_s=time.perf_counter() - start,
    )


def _statuses(table: pa.Table) -> dict[str, str]:
    return dict(zip(table.column("trial_id").to_pylist(), table.column("status").to_pylist(), strict=True))


def plan_of(study: Study, store: ResultStore) -> list[PlanRow]:
    """The plan to train into ``store``: the stored one on a folder that has one, else a new one,
    written (create-only) with the study.

    The stored plan is the source of truth: re-deriving it through Ray Tune's sampling on a
    machine with another Ray or numpy could draw other configurations. ``study`` must be the
    stored study but for its :data:`~shaprl_ray.study.study.SCHEDULING_KEYS`.
    """
    if not store.has_plan():
        rows = build_plan(study)
        store.write_plan(study.to_toml(), rows)  # create-only: a plan that won a race is checked
        return rows
    text = store.read_study_file()
    if text is None:  # a folder without its study (an import): the plan alone must match
        rows = build_plan(study)
        store.write_plan(study.to_toml(), rows)
        return rows
    stored = parse_study(tomllib.loads(text), source=f"{store.location}/{STUDY_FILE}")
    for f in fields(Study):
        if f.name not in SCHEDULING_KEYS and getattr(stored, f.name) != getattr(study, f.name):
            raise StudyError(
                f"{store.location}: holds a different study ({f.name} is {getattr(stored, f.name)!r} there, "
                f"{getattr(study, f.name)!r} here); choose another --out"
            )
    rows = [PlanRow(**row) for row in store.read_plan_table().to_pylist()]  # type: ignore[typeddict-item]
    if build_plan(study) != rows:
        logger.warning(
            "%s: this installation would sample a different plan for the same study (another Ray or numpy); "
            "the stored plan is trained",
            store.location,
        )
    return rows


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


# --- the cluster: one driver, shared storage, CUDA --------------------------------------------


def refuse_client_mode(address: str | None, location: str) -> None:
    """Ray Client (``ray://``) runs Tune's driver side on the head, not here: its callbacks would
    write where this process cannot see, so a local ``out`` (``location``) is refused."""
    if address and address.startswith("ray://") and not is_uri(location):
        raise StudyError(
            f"--address {address}: in Ray Client mode Tune runs on the head, not here, so a local --out "
            f"({location}) would be read and written in two places; submit a Ray job instead "
            "(jobs/sweep.py), or give a URI --out"
        )


@ray.remote(num_cpus=0, max_restarts=0)
class _FolderHolder:
    """The named actor that says, cluster-wide, which driver runs a folder; it dies with its driver."""

    def __init__(self, holder: dict[str, Any]) -> None:
        self.holder = holder

    def who(self) -> dict[str, Any]:
        return self.holder


class FolderLock:
    """One driver per output folder.

    Two holds, because drivers meet in two ways. Drivers of one cluster meet at a named actor
    (``shaprl-lock-<hash of the folder>`` in namespace ``shaprl``), created by the driver and
    pinned to its node: a second driver's creation fails while it lives, and Ray ends it with its
    driver, so a killed driver's folder is free as soon as Ray notices. Drivers of different
    clusters (a laptop's embedded Ray, another head, a resubmitted RayJob on a fresh cluster) meet
    at the folder's lease (:meth:`~shaprl_ray.store.results.ResultStore.acquire_lock`), which a
    thread renews; a lease whose holder is seen dead (its process on this host, or its actor on
    this cluster, is gone) is taken over at once, any other only once it expires.

    The actor is not detached on purpose: a detached one would outlive a killed driver and hold
    the folder until someone removed it by hand.
    """

    def __init__(self, store: ResultStore, ttl_s: float = LOCK_TTL_S) -> None:
        self.store, self.ttl_s = store, ttl_s
        self.name = "shaprl-lock-" + hashlib.sha1(store.location.encode()).hexdigest()[:16]
        self.actor: Any = None
        self.lease: Lease | None = None
        self.lost: StudyError | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _holder(self) -> dict[str, Any]:
        pid = os.getpid()
        stat = _proc_stat(pid)
        holder: dict[str, Any] = {"host": socket.gethostname(), "pid": pid, "started": stat[1] if stat else None}
        if ray.is_initialized():
            context = ray.get_runtime_context()
            holder.update(cluster=context.gcs_address, job=context.get_job_id())
        return holder

    def _alive(self, lease: Mapping[str, Any]) -> bool | None:
        """Whether the holder of ``lease`` is alive: False if it is seen dead, None if it cannot be told."""
        if lease.get("host") == socket.gethostname() and isinstance(lease.get("pid"), int):
            stat = _proc_stat(lease["pid"])
            if stat is not None:  # a zombie is dead; the same pid but a later process is not the holder
                return stat[0] != "Z" and lease.get("started") in (None, stat[1])
            if Path("/proc/self/stat").exists():
                return False  # /proc lists every process, and not this one
            try:
                os.kill(lease["pid"], 0)
            except ProcessLookupError:
                return False
            except PermissionError:  # another user's process: alive
                pass
            return True
        if self.actor is not None and lease.get("cluster") == ray.get_runtime_context().gcs_address:
            return False  # this driver holds the cluster's actor, so the lease's holder here is gone
        return None

    def acquire(self) -> FolderLock:
        holder = self._holder()
        if ray.is_initialized():
            self.actor = self._claim_actor(holder)
        try:
            self.lease = self.store.acquire_lock(holder, alive=self._alive, ttl_s=self.ttl_s)
        except BaseException:
            self._end_actor()
            raise
        self._thread = threading.Thread(target=self._renew, name="shaprl-lease", daemon=True)
        self._thread.start()
        return self

    def _claim_actor(self, holder: dict[str, Any], patience_s: float = 30.0) -> Any:
        """Create the folder's named actor. A name that is taken by an actor that answers means a
        live driver: refused at once. One that does not answer is a dead driver's, which Ray
        removes a moment after it notices the death: try again for up to ``patience_s`` seconds."""
        strategy = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
        deadline = time.monotonic() + patience_s
        while True:
            try:
                actor = _FolderHolder.options(  # type: ignore[attr-defined]
                    name=self.name, namespace="shaprl", scheduling_strategy=strategy
                ).remote(holder)
                ray.get(actor.who.remote(), timeout=PROBE_TIMEOUT_S)
                return actor
            except (ValueError, ray.exceptions.RayActorError):  # the name is taken (or was, a moment ago)
                pass
            try:
                other: Any = ray.get(ray.get_actor(self.name, namespace="shaprl").who.remote(), timeout=5)
            except Exception:  # gone, or going: its driver died
                if time.monotonic() > deadline:
                    raise StudyError(
                        f"{self.store.location}: the lock actor {self.name} of a dead driver is still registered "
                        f"after {patience_s:.0f} s; try again in a minute"
                    ) from None
                time.sleep(1.0)
                continue
            who = ", ".join(f"{k} {other[k]}" for k in ("host", "pid", "job") if other.get(k))
            raise StudyError(f"{self.store.location}: another driver of this cluster is running this folder ({who})")

    def _renew(self) -> None:
        while not self._stop.wait(self.ttl_s / 4):
            try:
                assert self.lease is not None
                self.lease.renew()
            except StudyError as exc:
                self.lost = exc
                logger.error("%s", exc)
                return
            except OSError as exc:  # a storage hiccup: the lease lives on until the next try
                logger.warning("%s: could not renew the lease: %s", self.store.location, exc)

    def _end_actor(self) -> None:
        if self.actor is not None and ray.is_initialized():
            with contextlib.suppress(Exception):
                ray.kill(self.actor)
        self.actor = None

    def release(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self.lease is not None:
            with contextlib.suppress(OSError):
                self.lease.release()
        self._end_actor()


def _proc_stat(pid: int) -> tuple[str, int] | None:
    """(state, start time in clock ticks since boot) of process ``pid`` from Linux's /proc; None
    where there is no such entry (no such process, or no /proc)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat.rsplit(")", 1)[1].split()  # after the name in parentheses, which may hold spaces
    return fields[0], int(fields[19])  # fields 3 and 22 of proc(5)


_HELD: dict[str, str | None] = {}


@contextlib.contextmanager
def hold_folder(store: ResultStore, resources: Resources, *, embedded: bool) -> Iterator[str | None]:
    """Hold ``store``'s folder for this driver: its :class:`FolderLock` and, on a cluster, a checked
    storage marker (:func:`check_shared_storage`), yielded for the trials to check. Re-entrant:
    :func:`sweep` holds the folder, and its :func:`run_plan` reuses the hold.

    :param embedded: Ray is the single-node Ray this process started: no storage check
    """
    if store.location in _HELD:
        yield _HELD[store.location]
        return
    lock = FolderLock(store).acquire()
    marker = None
    try:
        if ray.is_initialized() and not embedded:
            marker = check_shared_storage(store, resources)
        _HELD[store.location] = marker
        try:
            yield marker
        finally:
            del _HELD[store.location]
        if lock.lost is not None:
            raise lock.lost
    finally:
        if marker is not None:
            with contextlib.suppress(OSError):
                store.remove_marker(marker)
        lock.release()


def _sees(location: str, marker: str) -> tuple[bool, str]:
    """The probe: whether this node sees ``marker`` in ``location``, and the node's host name."""
    return ResultStore(location).sees_marker(marker), socket.gethostname()


def check_shared_storage(store: ResultStore, resources: Resources, timeout_s: float = PROBE_TIMEOUT_S) -> str:
    """Check that every node that can run a trial sees ``store``'s folder; return the marker's name.

    The driver writes a marker with a nonce; a zero-CPU task pinned to each alive node with room
    for a trial reads it back. A node with a disk of its own (a
    local ``out`` without a shared file system) does not see it: :class:`StudyError` names every
    such node, and the marker is removed. Nodes that join later check the marker before their
    first trial (:func:`_train`). Object storage (a URI) is checked the same way, which also
    catches a node without credentials for it.
    """
    marker = store.write_marker()
    # The driver's own node is probed too: on one host with several nodes (or a driver attached
    # to a node with a mount of its own) the driver's view proves nothing about the node's.
    nodes = [
        n
        for n in ray.nodes()
        if n["Alive"]
        and n["Resources"].get("CPU", 0) >= resources.cpu
        and n["Resources"].get("GPU", 0) >= resources.gpu
    ]
    probe = ray.remote(num_cpus=0, max_retries=0)(_sees)
    refs = {
        n["NodeID"]: probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote(
            store.location, marker
        )
        for n in nodes
    }
    blind: dict[str, str] = {}
    for node in nodes:
        try:
            seen, host = ray.get(refs[node["NodeID"]], timeout=timeout_s)
        except Exception as exc:  # a node that cannot even run the probe cannot be trusted with rows
            seen, host = False, f"{node['NodeManagerHostname']}, unreachable: {type(exc).__name__}"
        if not seen:
            blind[node["NodeID"]] = host
    if blind:
        store.remove_marker(marker)
        raise StudyError(_not_visible(store, blind, "nothing was trained"))
    return marker


def _not_visible(store: ResultStore, nodes: Mapping[str, str], then: str) -> str:
    named = ", ".join(f"{host} (node {node_id[:12]})" for node_id, host in sorted(nodes.items(), key=lambda kv: kv[1]))
    return (
        f"--out {store.location} is not visible on node(s) {named}: every node that trains must see it "
        f"(a shared file system mounted at the same path, or a URI such as s3://bucket/study); {then}"
    )


def _cuda_probe() -> dict[str, Any]:
    import torch

    return {
        "cuda": torch.cuda.is_available(),
        "torch": torch.__version__,
        "torch_cuda": torch.version.cuda,
        "devices": torch.cuda.device_count(),
        "host": socket.gethostname(),
    }


def check_cuda(gpu: float, wait_s: float) -> dict[str, Any]:
    """Check, before any trial, that torch sees CUDA on a node where a trial holding ``gpu`` GPUs runs.

    A task holding the trial's GPUs asks torch there. It raises :class:`StudyError` when no node
    with a GPU takes it within ``wait_s`` seconds (the cluster has none and cannot launch one),
    or when torch there does not see CUDA (a CPU build of torch, as the CPU image has, or no
    driver). Returns what torch said.
    """
    probe = ray.remote(num_cpus=0, num_gpus=gpu, max_retries=0)(_cuda_probe)
    if not ray.cluster_resources().get("GPU"):
        logger.warning("no GPU in the cluster yet; waiting up to %.0f s for a node with one", wait_s)
    ref = probe.remote()
    try:
        info = ray.get(ref, timeout=wait_s)
    except ray.exceptions.GetTimeoutError:
        ray.cancel(ref, force=True)
        raise StudyError(
            f"resources.gpu = {gpu:g}: no node with a GPU took a task within {wait_s:.0f} s; the cluster has "
            "none and launched none (cluster.yaml's gpu_worker type, or the RayJob's GPU group)"
        ) from None
    if not info["cuda"]:
        build = f"a CPU build of torch ({info['torch']})" if not info["torch_cuda"] else f"torch {info['torch']}"
        raise StudyError(
            f"resources.gpu = {gpu:g}: on node {info['host']}, {build} does not see CUDA; run the CUDA "
            "image there (cluster.yaml's gpu_worker type) or set resources.gpu = 0"
        )
    return info


def connect_ray(address: str | None, quiet: bool) -> bool:
    """Connect to Ray; True if this call started it (and should shut it down).

    :param address: a cluster to attach to; None starts an embedded local Ray
    :param quiet: keep the workers' output off the driver's terminal (a progress bar owns it)
    """
    if ray.is_initialized():
        if address and address != "auto":
            context = ray.get_runtime_context()
            if address.removeprefix("ray://").split(":")[0] not in context.gcs_address:
                logger.warning("Ray is already connected to %s; not to --address %s", context.gcs_address, address)
        return False
    with _without_rays_native_info():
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


@contextlib.contextmanager
def _without_rays_native_info() -> Iterator[None]:
    """Hold this process's stderr (file descriptor 2) in a file while Ray starts, then pass on all
    but Ray's native INFO lines: they come from C++ before any log level applies (setting
    ``RAY_BACKEND_LOG_LEVEL`` only adds a line saying so)."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            held.seek(0)
            lines = held.read().decode(errors="replace").splitlines(True)
            kept = [line for line in lines if not _NATIVE_INFO.match(line)]
            if kept:
                sys.stderr.write("".join(kept))
                sys.stderr.flush()


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]
