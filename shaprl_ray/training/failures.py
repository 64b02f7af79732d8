"""Why a trial was lost: the infrastructure's error kinds, and the ``lost`` rows Tune's give-ups get.

A trial whose worker or node died is retried by Tune; if it never finishes it gets a ``lost`` row
with its ``error_kind`` (:data:`~shaprl_ray.vocab.ERROR_KINDS`), never a ``failed`` one, and a
finished row is never replaced. A rerun trains lost trials again, up to a cap on attempts over
every run (``--max-attempts``); ``--retry-lost`` lifts the cap.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ray import tune

from shaprl_ray.store.results import ResultStore
from shaprl_ray.training.trial import PROVENANCE


def attempts_cap_message(cap: int) -> str:
    """The error of a ``lost`` row whose trial was started ``cap`` times (``error_kind`` ``attempts``)."""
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


class RecordLostTrials(tune.Callback):
    """The run's Tune callback for trials Tune gave up on (their worker or node kept dying): each
    gets a ``lost`` row with its :func:`error_kind`, never a ``failed`` one, and never in place of
    a finished row.

    :param plan: the run's plan rows by trial id (what a lost row records besides its error)
    :param out: the output folder (local path or URI) the rows go to
    :param lease_token: the driver's lease; rows are written only while it is the folder's
    """

    def __init__(self, plan: Mapping[str, Mapping[str, Any]], out: str, lease_token: str | None = None) -> None:
        self.plan, self.store = plan, ResultStore(out, lease_token=lease_token)

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        trial_id = trial.config["trial_id"]
        error, text = _last_error(trial)
        message = " ".join(text.split())[-1500:]
        row = {**self.plan[trial_id], "provenance": PROVENANCE, "attempts": self.store.attempts(trial_id)}
        kind = error_kind(error, text)
        self.store.write_lost_row(row, f"lost after {trial.num_failures} failure(s) of its worker: {message}", kind)
