"""What every benchmark records beside its figures: the machine, the libraries, and where it wrote.

Benchmarks are measurements, not tests: none of them passes or fails on timing. Each prints a
table and writes ``benchmarks/results/<name>.json`` through :func:`write_result`. The machine they
run on may be shared with other work, so every figure that matters is a ratio against a baseline
measured in the same run; absolute times are recorded for context.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

from shaprl_ray.common import cpu_model

REPO = Path(__file__).resolve().parents[1]
RESULTS = Path(__file__).resolve().parent / "results"
EXTRA_LIBRARIES = ("ray", "catboost", "shap", "scikit-learn", "numpy", "pandas", "pyarrow")


def _memory_gib() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) / 2**20, 1)
    except OSError:
        pass
    return None


def _git() -> dict[str, Any]:
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True, timeout=10
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=10,
        )
        return {"commit": head.stdout.strip() or None, "dirty": bool(dirty.stdout.strip())}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def machine_info(shared: bool = True) -> dict[str, Any]:
    """nproc, CPU, memory, load, Python, the tracked libraries' versions and a few more."""
    from shaprl_ray.common import library_versions

    versions: dict[str, Any] = dict(library_versions())
    for dist in EXTRA_LIBRARIES:
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    return {
        "nproc": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "cpu_count": os.cpu_count(),
        "cpu_model": cpu_model(),
        "memory_gib": _memory_gib(),
        "loadavg_at_start": list(os.getloadavg()),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "versions": versions,
        "git": _git(),
        "shared": shared,
        "note": (
            "the machine was shared with other work while this ran; compare the ratios, "
            "which are measured against a baseline in the same run, not the absolute times"
        )
        if shared
        else None,
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def write_result(name: str, data: dict[str, Any]) -> Path:
    """Write ``benchmarks/results/<name>.json`` (with the load average at the end added) and return its path."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    data = dict(data)
    if "machine" in data:
        data["machine"] = {**data["machine"], "loadavg_at_end": list(os.getloadavg())}
    path = RESULTS / f"{name}.json"
    path.write_text(json.dumps(data, indent=2, default=_default) + "\n")
    return path


def _default(value: Any) -> Any:
    if hasattr(value, "item"):  # numpy scalars
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def rss_mib(pid: int | str = "self") -> float:
    """Resident set size of a process in MiB (from ``/proc/<pid>/statm``; 0 when it is gone)."""
    try:
        pages = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return 0.0
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far, MiB (``getrusage``: KiB on Linux)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def descendants(pid: int | None = None) -> list[int]:
    """Process ids of every descendant of ``pid`` (default: this process), from ``/proc``."""
    pid = os.getpid() if pid is None else pid
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def median(values: Sequence[float]) -> float:
    v = sorted(values)
    n = len(v)
    return float(v[n // 2] if n % 2 else (v[n // 2 - 1] + v[n // 2]) / 2)


class CpuSampler:
    """CPU seconds this process and each of its descendants (Ray's processes) use over a window.

    A thread reads ``/proc/<pid>/stat`` every ``interval`` s and keeps each process's last seen
    user+system time, so processes that start and end inside the window (Ray workers) still count.
    CPU time is much less sensitive than wall time to other work on a shared machine. Use as a
    context manager; :meth:`by_kind` then sums the window's CPU seconds as ``driver``,
    ``ray workers`` (``ray::`` processes: trials, idle workers) and ``ray system`` (raylet, GCS, ...).
    """

    def __init__(self, interval: float = 0.2) -> None:
        import threading

        self.interval, self._stop = interval, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.start: dict[int, float] = {}
        self.last: dict[int, float] = {}
        self.names: dict[int, str] = {}
        self.first_seen: dict[tuple[int, str], float] = {}  # (pid, title) -> CPU s when first seen with it
        self._tick = os.sysconf("SC_CLK_TCK")

    def _cpu(self, pid: int) -> float | None:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / self._tick
        except (OSError, IndexError, ValueError):
            return None

    def _name(self, pid: int) -> str:
        if pid == os.getpid():
            return "driver"
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            return "?"
        words = [c.decode(errors="replace") for c in cmd if c]
        if words and words[0].startswith("ray::"):
            return words[0]
        return " ".join(Path(w).name for w in words[:2]) if words else "?"

    def _sample(self, first: bool = False) -> None:
        for pid in [os.getpid(), *descendants()]:
            cpu = self._cpu(pid)
            if cpu is None:
                continue
            if pid not in self.last:
                self.start[pid] = cpu if first else 0.0
                self.names[pid] = self._name(pid)
                self.first_seen.setdefault((pid, self.names[pid]), cpu)
            elif self.names[pid] != "driver" and not self.names[pid].startswith(("gcs_server", "raylet")):
                # A worker retitles itself: ray::IDLE, then ray::ImplicitFunc (the actor), then
                # ray::ImplicitFunc.train while it runs a trial. Keep the last title but ray::IDLE.
                name = self._name(pid)
                if name not in ("?", "ray::IDLE") or self.names[pid].startswith("python"):
                    self.names[pid] = name
                self.first_seen.setdefault((pid, name), cpu)
            self.last[pid] = cpu

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            self._sample()

    def __enter__(self) -> CpuSampler:
        self._sample(first=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self._sample()

    def per_process(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for pid, cpu in self.last.items():
            name = self.names[pid]
            out[name] = out.get(name, 0.0) + cpu - self.start[pid]
        return {k: round(v, 3) for k, v in sorted(out.items(), key=lambda kv: -kv[1])}

    def before_title(self, suffix: str) -> float:
        """CPU seconds workers used in the window before first showing a title ending in ``suffix``.

        With ``".train"`` that is each trial actor's start-up (the trainable's imports included)
        before its first trial runs, summed over the actors (at the sampling interval's resolution).
        """
        first: dict[int, float] = {}
        for (pid, name), cpu in self.first_seen.items():
            if name.endswith(suffix):
                first[pid] = min(cpu, first.get(pid, cpu))
        return sum(cpu - self.start[pid] for pid, cpu in first.items())

    def by_kind(self) -> dict[str, float]:
        kinds = {"driver": 0.0, "ray workers": 0.0, "ray system": 0.0}
        for name, cpu in self.per_process().items():
            worker = name.startswith("ray::") or "default_worker" in name
            kind = "driver" if name == "driver" else "ray workers" if worker else "ray system"
            kinds[kind] += cpu
        return kinds


def trial_arguments(parser: argparse.ArgumentParser, episodes: int, rounds: int = 3) -> None:
    """The options every trial benchmark shares: which trial (task, direction, budget) and how often."""
    parser.add_argument("--task", default="Hopper")
    parser.add_argument("--direction", default="mj2pb")
    parser.add_argument("--steps", type=int, default=4096, help="training steps per trial")
    parser.add_argument("--episodes", type=int, default=episodes, help="evaluation episodes per engine")
    parser.add_argument("--rounds", type=int, default=rounds, help="each round runs every setting (order alternates)")
