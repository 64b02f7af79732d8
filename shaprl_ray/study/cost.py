"""What a study costs before it runs: CPU core-hours, wall time, disk and memory, from measured rates.

:func:`estimate` prices a :class:`~shaprl_ray.study.study.Study` trial by trial, from the rates in
``rates.json`` beside this module (written by ``python benchmarks/rates.py`` from the benchmarks'
measurements on the machine they name):

==================  ================================================================================
Part                How it is priced (per trial of algorithm A, task T, source engine S)
==================  ================================================================================
training            ``train_steps`` / (A's training steps per CPU second in T on S, for the
                    study's backend): gradient updates and the source engine together
evaluation          every budget (the checkpoints and the final one) x ``eval_episodes`` episodes in
                    each engine E, at A's evaluation steps per CPU second there (deterministic
                    ``predict`` + ``step``), plus making the two environments. An episode is as long
                    as A's were in T and E in this project's committed studies, else as long as a
                    policy that has learned nothing stands (the twins' datasheet's zero-action
                    episode), else the 1,000-step time limit; :attr:`Estimate.cpu_h_at_most` puts
                    every episode at the limit
S(theta)            with ``[sensitivity]`` on: (1 + 2 x 3) x its episodes more, in S
overhead            building the agent and its environment, once per trial; SBX's JIT compilation
wall time           the trials in the sweep's order (longest first) on ``slots`` = cores / CPUs per
                    trial, each on the next slot that frees (LPT list scheduling), plus Ray's start
                    and each worker's first imports. Where ``slots`` is the number the rates'
                    machine was measured at (2 on its 2 cores), each trial runs at the measured
                    speed beside its neighbours and takes the measured extra CPU (shared caches and
                    memory bandwidth): the core-hours then include it
disk                each trial's row file (a row per budget) and, with ``save_models``, its SB3 zip
memory              a trial process's measured peak (libraries, both engines, the agent) plus the
                    replay buffer's transitions it fills: ``min(buffer_size, train_steps)``
==================  ================================================================================

A cell without a measured rate (a task or backend the benchmarks have not run) is named in
:attr:`Estimate.unpriced` and left out of the totals, never guessed.
"""

from __future__ import annotations

import heapq
import json
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cache
from importlib import resources
from typing import Any

from shaprl_ray.study.study import Study
from shaprl_ray.vocab import FINISHED, TESTBEDS, builtin_testbed, sides_of

#: S(theta)'s episodes per trial, in units of ``[sensitivity] episodes``: the unperturbed physics
#: and each of the three physics parameters scaled up and down.
SENSITIVITY_PHYSICS = 1 + 2 * 3


@cache
def load_rates() -> dict[str, Any]:
    """The measured rates (``rates.json``, see the module docstring)."""
    return json.loads(resources.files("shaprl_ray.study").joinpath("rates.json").read_text())


@dataclass(frozen=True)
class Cell:
    """The price of one (algorithm, task, direction) of a study."""

    algorithm: str
    task: str
    direction: str
    trials: int
    trial_cpu_s: float
    """CPU seconds of one trial: training, evaluation at every budget, S(theta), overhead."""
    train_cpu_s: float
    """Of which training."""
    eval_cpu_s: float
    """Of which evaluation (checkpoints and final), at most where episodes are at the time limit."""
    peak_mib: float
    """Memory one trial needs at most, MiB."""
    model_bytes: int
    """One SB3 zip (0 unless the study saves models)."""
    row_bytes: int
    """One trial's row file."""

    @property
    def cpu_h(self) -> float:
        return self.trials * self.trial_cpu_s / 3600


@dataclass(frozen=True)
class Estimate:
    """A study's cost (:func:`estimate`)."""

    study: str
    cells: list[Cell]
    unpriced: list[str]
    """Cells without a measured rate (``ALGO/Task/engine`` or a backend), left out of the totals."""
    cores: int
    """Cores the wall time is for."""
    slots: int
    """Trials at once on those cores."""
    wall_s: float
    """Wall seconds on ``cores`` cores."""
    cpu_h_at_most: float
    """Core-hours with every evaluation episode at the time limit (the evaluation's upper bound)."""
    parallel_speed: float
    """Each trial's speed beside its neighbours, relative to alone (measured, or 1)."""
    rates: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @property
    def trials(self) -> int:
        return sum(c.trials for c in self.cells)

    @property
    def cpu_h(self) -> float:
        return sum(c.cpu_h for c in self.cells)

    @property
    def eval_share(self) -> float:
        total = sum(c.trials * c.trial_cpu_s for c in self.cells)
        return sum(c.trials * c.eval_cpu_s for c in self.cells) / total if total else 0.0

    @property
    def disk_bytes(self) -> tuple[int, int]:
        """(rows, models) bytes of the whole study."""
        return sum(c.trials * c.row_bytes for c in self.cells), sum(c.trials * c.model_bytes for c in self.cells)

    @property
    def peak_mib(self) -> float:
        """Memory of the study's largest trial, MiB."""
        return max((c.peak_mib for c in self.cells), default=0.0)

    def line(self) -> str:
        """The estimate in one line (what ``shaprl sweep`` prints before it trains)."""
        rows, models = self.disk_bytes
        unpriced = f"; {len(self.unpriced)} cell(s) unpriced" if self.unpriced else ""
        return (
            f"{self.trials:,} trials, {_hours(self.cpu_h)} core-hours, about {_duration(self.wall_s)} on "
            f"{self.cores} core(s), {_size(rows + models)} on disk, {self.peak_mib / 1024:.1f} GiB a trial"
            f"{unpriced}"
        )


def _per_step(rates: Mapping[str, float], key: str) -> float | None:
    rate = rates.get(key)
    return 1.0 / rate if rate else None


def episode_steps(rates: Mapping[str, Any], algorithm: str, task: str, engine: str, at_limit: bool = False) -> float:
    """The length of an evaluation episode: measured in this project's studies for the algorithm in
    ``task`` and ``engine``, else the zero-action episode there, else (and with ``at_limit``) the
    time limit."""
    measured = {} if at_limit else rates.get("episode_steps", {})
    return float(measured.get(f"{algorithm}/{task}/{engine}", measured.get(f"{task}/{engine}", rates["episode_limit"])))


def rate_engine(study: Study, task: str, side: str) -> str | None:
    """The engine whose measured rates price ``side`` of ``task`` in ``study``'s testbed, or None.

    A built-in testbed's sides are its engines. A declared side that makes a built-in environment
    (MuJoCo's own ``<Task>-v5``, the task's PyBullet twin or port) without kwargs is priced as that
    engine, perturbed or not: physics scales change what a step computes, not how many steps an
    episode or a training run takes. Any other side (kwargs, an environment of the user's) has no
    measured rate.
    """
    testbed = study.declared_testbed
    if testbed.builtin:
        return side
    declared = testbed.side(task, side)
    if declared.kwargs:
        return None
    for name in TESTBEDS:
        for engine, builtin in builtin_testbed(name).tasks.get(task, {}).items():
            if builtin.id == declared.id:
                return engine
    return None


def trial_cost(
    study: Study, algorithm: str, task: str, direction: str, rates: Mapping[str, Any], at_limit: bool = False
) -> Cell | str:
    """One trial of the cell's price, or the name of the rate it lacks.

    :param at_limit: every evaluation episode at the time limit (the evaluation's upper bound)
    """
    sides = sides_of(direction)
    engines = [rate_engine(study, task, side) for side in sides]
    if None in engines:
        side = sides[engines.index(None)]
        return f"{study.backend} {algorithm}/{task}/{side} ({study.declared_testbed.side(task, side).describe()})"
    source, target = str(engines[0]), str(engines[1])
    backend = study.backend
    train = rates["train_steps_per_cpu_s"].get(backend, {})
    train_step = _per_step(train, f"{algorithm}/{task}/{source}")
    if train_step is None:
        return f"{backend} {algorithm}/{task}/{source}"
    evaluation = 0.0
    eval_rates = rates["eval_steps_per_cpu_s"].get(backend, {})
    for engine in (source, target):
        eval_step = _per_step(eval_rates, f"{algorithm}/{task}/{engine}")
        if eval_step is None:
            return f"evaluation {algorithm}/{task}/{engine}"
        episode = episode_steps(rates, algorithm, task, engine, at_limit)
        make = rates["env_cpu_s"].get(f"{task}/{engine}", 0.0)
        evaluation += len(study.budgets) * (study.eval_episodes * episode * eval_step + make)
    sensitivity = 0.0
    if study.sensitivity.enabled:
        eval_step = _per_step(eval_rates, f"{algorithm}/{task}/{source}") or 0.0
        episode = episode_steps(rates, algorithm, task, source, at_limit)
        sensitivity = SENSITIVITY_PHYSICS * study.sensitivity.episodes * episode * eval_step
    footprint = rates["footprint"].get(f"{algorithm}/{task}", {})
    training = study.train_steps * train_step
    jit = rates.get("jit_cpu_s", {}).get(backend, {}).get(f"{algorithm}/{task}", 0.0)
    overhead = footprint.get("build_cpu_s", 0.0) + rates["trial_overhead_cpu_s"] + jit
    cpu = training + evaluation + sensitivity + overhead
    transitions = min(replay_buffer(study, algorithm, footprint.get("default_buffer_size")), study.train_steps)
    buffer = transitions * footprint.get("transition_bytes", 0)
    rows = footprint.get("row_file_bytes", 0) + (len(study.budgets) - 1) * footprint.get("row_bytes_per_checkpoint", 0)
    return Cell(
        algorithm=algorithm,
        task=task,
        direction=direction,
        trials=study.configs * study.seeds,
        trial_cpu_s=cpu,
        train_cpu_s=training,
        eval_cpu_s=evaluation + sensitivity,
        peak_mib=footprint.get("peak_rss_mib", 0.0) + buffer / 2**20,
        model_bytes=int(footprint.get("model_bytes", 0)) if study.save_models else 0,
        row_bytes=int(rows),
    )


def replay_buffer(study: Study, algorithm: str, default: int | None) -> int:
    """The largest replay buffer a trial of ``algorithm`` in ``study`` allocates, transitions (0 for
    an on-policy algorithm): Table 1's largest ``buffer_size`` where it samples it, the study's
    ``[sb3]`` override, or SB3's default (``default``, read from its signature by the benchmark)."""
    sampled = study.search_space(algorithm)
    if "buffer_size" in sampled:
        return int(sampled["buffer_size"].high)
    return int(study.sb3.get(algorithm, {}).get("buffer_size", default or 0))


def estimate(
    study: Study,
    cores: int | None = None,
    rates: Mapping[str, Any] | None = None,
    trials: Sequence[Mapping[str, Any]] | None = None,
) -> Estimate:
    """The cost of running ``study`` on ``cores`` cores (default: this machine's).

    :param cores: CPU cores the trials share (the wall time's)
    :param rates: the measured rates; default :func:`load_rates`
    :param trials: plan rows to price (those a resumed run has left to train); default: the whole plan
    """
    rates = rates if rates is not None else load_rates()
    cores = cores or available_cores()
    counts: Counter[tuple[str, str, str]] | None = None
    if trials is not None:
        counts = Counter((r["algorithm"], r["task"], r["direction"]) for r in trials)
    cells: list[Cell] = []
    unpriced: list[str] = []
    at_most = 0.0
    for algorithm in study.algorithms:
        for task in study.tasks:
            for direction in study.directions:
                n = study.configs * study.seeds if counts is None else counts[(algorithm, task, direction)]
                if not n:
                    continue
                cell = trial_cost(study, algorithm, task, direction, rates)
                if isinstance(cell, str):
                    unpriced.append(cell)
                    continue
                cells.append(replace(cell, trials=n))
                longest = trial_cost(study, algorithm, task, direction, rates, at_limit=True)
                assert isinstance(longest, Cell)
                at_most += n * longest.trial_cpu_s / 3600
    slots = max(1, math.floor(cores / study.resources.cpu))
    speed, cpu_ratio = neighbours(rates, slots)
    if cpu_ratio != 1.0:
        cells = [replace(c, trial_cpu_s=c.trial_cpu_s * cpu_ratio) for c in cells]
    durations = [c.trial_cpu_s / cpu_ratio / speed for c in cells for _ in range(c.trials)]
    wall = schedule(durations, slots) + rates["run_overhead_s"] + rates["worker_start_cpu_s"]
    return Estimate(study.name, cells, unpriced, cores, slots, wall, at_most * cpu_ratio, speed, rates)


def measured(study: Study, rows: Sequence[Mapping[str, Any]]) -> tuple[float, int, Estimate]:
    """(measured core-hours, finished trials, the estimate of those same trials) of ``study``'s
    final rows: an unfinished study is compared cell by cell on the trials it has measured.

    :param rows: one record per trial with ``status``, ``cpu_s`` (CPU seconds), ``algorithm``,
        ``task`` and ``direction``
    """
    done = [r for r in rows if r["status"] in FINISHED]
    # A missing figure (None, or NaN from a DataFrame's records) counts as none, as a column sum skips it.
    cpu_h = sum(float(r["cpu_s"]) for r in done if r["cpu_s"] is not None and r["cpu_s"] == r["cpu_s"]) / 3600
    return cpu_h, len(done), estimate(study, trials=done)


def available_cores() -> int:
    """The cores this process may run on."""
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def neighbours(rates: Mapping[str, Any], slots: int) -> tuple[float, float]:
    """(each trial's speed, its CPU seconds) beside ``slots - 1`` others, relative to alone: as
    measured on the rates' machine for its own number of slots (two trials on two cores share
    caches and memory bandwidth), 1 and 1 otherwise (a core of its own per trial)."""
    measured = rates.get("parallel", {})
    if slots > 1 and slots == measured.get("slots"):
        return float(measured["per_trial_speed"]), float(measured["cpu_per_trial"])
    return 1.0, 1.0


def schedule(durations: Sequence[float], slots: int) -> float:
    """The makespan of ``durations`` run longest first, each on the next free slot (LPT)."""
    free = [0.0] * max(1, slots)
    for duration in sorted(durations, reverse=True):
        heapq.heappush(free, heapq.heappop(free) + duration)
    return max(free)


def _hours(h: float) -> str:
    return f"{h:,.0f}" if h >= 100 else f"{h:,.1f}" if h >= 1 else f"{h:.2f}"


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    if seconds < 48 * 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def _size(n: float) -> str:
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1000:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} TB"


def plan_table(study: Study, here: Estimate, there: Estimate | None = None) -> str:
    """``shaprl plan``'s text: the trials and CPU per cell, then the totals on this machine's cores
    and, with ``there``, on another number of cores."""
    budgets = ", ".join(f"{b:,}" for b in study.budgets)
    lines = [
        f"study {study.name}: {study.n_trials:,} trials of {study.train_steps:,} steps, {study.configs} "
        f"configuration(s) x {study.seeds} seed(s) per cell, evaluated at {budgets} steps with "
        f"{study.eval_episodes} episode(s) per engine ({study.testbed_name} testbed, {study.backend})",
        "",
        f"{'algorithm':9s}  {'task':16s}  {'direction':9s}  {'trials':>7s}  {'CPU s a trial':>13s}  "
        f"{'of which eval':>13s}  {'core-hours':>10s}",
    ]
    for c in here.cells:
        lines.append(
            f"{c.algorithm:9s}  {c.task:16s}  {c.direction:9s}  {c.trials:7,d}  {c.trial_cpu_s:13,.0f}  "
            f"{c.eval_cpu_s:13,.0f}  {_hours(c.cpu_h):>10s}"
        )
    lines += [f"{name}: no measured rate (run benchmarks/bench_core_hours.py for it)" for name in here.unpriced]
    rows, models = here.disk_bytes
    if here.cpu_h_at_most > here.cpu_h * 1.005:
        episodes = (
            "episodes as long as measured in this project's studies, or as a policy that learned nothing "
            f"stands; at most {_hours(here.cpu_h_at_most)} with every episode at the 1,000-step limit"
        )
    else:
        episodes = "episodes at the 1,000-step limit: at most"
    lines += ["", f"CPU: {_hours(here.cpu_h)} core-hours ({here.eval_share:.0%} of it evaluation; {episodes})"]
    for e in (here, there):
        if e is not None:
            lines.append(
                f"wall: about {_duration(e.wall_s)} on {e.cores} core(s) ({e.slots} trial(s) at once"
                + (f", each at {e.parallel_speed:.2f}x its speed alone" if e.parallel_speed != 1 else "")
                + ")"
            )
    lines += [
        f"disk: {_size(rows)} of rows"
        + (f", {_size(models)} of models" if study.save_models else " (no models saved)"),
        f"memory: {here.peak_mib / 1024:.2f} GiB a trial at most; {here.slots * here.peak_mib / 1024:.1f} GiB for "
        f"{here.slots} at once",
        f"rates: {_measured_where(here.rates)}",
    ]
    return "\n".join(lines)


def _measured_where(rates: Mapping[str, Any], here: str | None = None) -> str:
    """Where the rates were measured, and a warning when this machine's CPU (``here``, default:
    :func:`~shaprl_ray.common.cpu_model`) is another: a CPU's speed is in every rate."""
    from shaprl_ray.common import cpu_model

    origin = rates.get("sources", {}).get("core_hours", {})
    measured_on = origin.get("cpu_model")
    text = (
        f"measured on {measured_on or 'an unnamed CPU'} ({origin.get('nproc')} cores) at commit "
        f"{origin.get('commit')}, {str(origin.get('started', ''))[:10]} (benchmarks/rates.py)"
    )
    here = here if here is not None else cpu_model()
    if here and measured_on and here != measured_on:
        text += (
            f"; this machine's CPU is another ({here}), so its times may differ by the two CPUs' speed: "
            "`python benchmarks/bench_core_hours.py && python benchmarks/rates.py` measures them here"
        )
    return text
