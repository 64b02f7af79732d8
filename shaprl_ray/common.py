"""Helpers shared by every layer: library and code versions, seeded generators, plain-Python values,
Markdown tables."""

from __future__ import annotations

import functools
import math
import os
import subprocess
import zlib
from collections.abc import Iterable, Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

# Dataset column -> distribution name of the libraries whose versions shape a trial's numbers.
TRACKED_LIBRARIES = {
    "shaprl_version": "shaprl-ray",
    "sb3_version": "stable-baselines3",
    "torch_version": "torch",
    "gymnasium_version": "gymnasium",
    "mujoco_version": "mujoco",
    "pybullet_version": "pybullet",
}


def library_versions() -> dict[str, str | None]:
    """Installed versions of the libraries in :data:`TRACKED_LIBRARIES` (None if absent)."""
    versions: dict[str, str | None] = {}
    for column, dist in TRACKED_LIBRARIES.items():
        try:
            versions[column] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[column] = None
    return versions


@functools.cache
def code_provenance() -> dict[str, str | None]:
    """Which code and image this process runs: ``code_commit`` and ``image``, the dataset's columns.

    The commit is the checkout's that holds this package (a clone, or a job's ``--working-dir``,
    which Ray uploads with its ``.git``), with ``-dirty`` where tracked files differ from it; else
    ``SHAPRL_GIT_COMMIT``; else None (an installed wheel). The image is ``SHAPRL_IMAGE``, which
    ``cluster.yaml`` and ``k8s/rayjob-paper.yaml`` set in every container to the image it runs.
    Rows from an image built at one commit and code from another then say so. Once per process.
    """
    checkout = Path(__file__).resolve().parents[1]
    commit = os.environ.get("SHAPRL_GIT_COMMIT") or None
    if (checkout / ".git").exists():
        git = ["git", "-C", str(checkout)]
        try:
            head = subprocess.run([*git, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
            changed = subprocess.run(
                [*git, "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, timeout=10
            )
        except (OSError, subprocess.TimeoutExpired):
            pass  # no git on this node: the environment's commit, if any
        else:
            if head.returncode == 0:
                commit = head.stdout.strip()[:12] + ("-dirty" if changed.stdout.strip() else "")
    return {"code_commit": commit, "image": os.environ.get("SHAPRL_IMAGE") or None}


def cpu_model() -> str | None:
    """This machine's CPU model as Linux names it (``/proc/cpuinfo``), or None where it does not say."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def seeded_rng(seed: int, *names: str) -> np.random.Generator:
    """A generator seeded by ``seed`` and a name, so that adding a name never reshuffles the others.

    ``seeded_rng(0, "PPO/Hopper/mj2pb")`` is the plan's generator of that triple.
    """
    return np.random.default_rng([seed, *(zlib.crc32(name.encode()) for name in names)])


def to_python(value: Any) -> Any:
    """A numpy scalar as the Python scalar it holds; NaN (pandas' and numpy's "missing") as None."""
    if value is None:
        return None
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and math.isnan(value):
        return None
    return value


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]], align: str | None = None) -> str:
    """A Markdown table; ``align`` has one ``l`` or ``r`` per column (default: the first column
    left, the others right, as numbers read best)."""
    align = align or "l" + "r" * (len(header) - 1)
    if len(align) != len(header):
        raise ValueError(f"align {align!r} has {len(align)} columns, the header {len(header)}")
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---:" if a == "r" else "---" for a in align) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)
