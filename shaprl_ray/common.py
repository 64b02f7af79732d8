"""Helpers shared by every layer: library versions, seeded generators, plain-Python values."""

from __future__ import annotations

import math
import zlib
from importlib import metadata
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
