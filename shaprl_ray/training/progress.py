"""Progress of a sweep as a Tune callback: a tqdm bar locally, periodic log lines in a Ray job."""

from __future__ import annotations

import sys
import time
from typing import Any

from ray import tune
from tqdm import tqdm


class Progress(tune.Callback):
    """Counts finished trials (of the whole plan, including those done before a resume), the failed
    ones (the trial's own failure) and the lost ones (the infrastructure's).

    :param total: planned trials of the study
    :param done: trials that already had a row file when this run started
    :param mode: ``"bar"`` (a tqdm bar on stderr), ``"log"`` (a line every ``every_s`` seconds, for
        job logs) or ``"off"``
    """

    def __init__(self, total: int, done: int = 0, mode: str = "bar", every_s: float = 30.0) -> None:
        self.total, self.done, self.failed, self.lost, self.mode, self.every_s = total, done, 0, 0, mode, every_s
        #: Trials trained to a row in this run (not those that found their row already written).
        self.trained = 0
        self._start, self._start_done, self._last_log = time.monotonic(), done, 0.0
        self._bar = (
            tqdm(total=total, initial=done, unit="trial", file=sys.stderr, dynamic_ncols=True)
            if mode == "bar"
            else None
        )

    def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        # A trial reports once, at its end; counting completions (not results) keeps the count right
        # should a trial ever report intermediate results. A trial skipped because it already had
        # a row reports that row's status.
        result = trial.last_result or {}
        status = result.get("status")
        if status in ("ok", "failed", "lost"):
            self.trained += status != "lost" and not result.get("skipped")
            self._count(status)

    def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
        self._count("lost")  # Tune gave up on its worker: the sweep records the trial as lost

    def _count(self, status: str) -> None:
        self.failed += status == "failed"
        self.lost += status == "lost"
        self.done += 1
        if self._bar is not None:
            self._bar.set_postfix(failed=self.failed, lost=self.lost, refresh=False)
            self._bar.update(1)
        elif self.mode == "log" and (time.monotonic() - self._last_log >= self.every_s or self.done == self.total):
            self._last_log = time.monotonic()
            print(self.line(), flush=True)

    def line(self) -> str:
        """``done/total (pct), failed, lost, elapsed, ETA`` for logs."""
        elapsed = time.monotonic() - self._start
        rate = (self.done - self._start_done) / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        return (
            f"shaprl sweep: {self.done}/{self.total} trials ({100 * self.done / max(self.total, 1):.1f}%), "
            f"{self.failed} failed, {self.lost} lost, {elapsed / 60:.1f} min elapsed, ETA {eta / 60:.1f} min"
        )

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
