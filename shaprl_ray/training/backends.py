"""The learners a study trains with (its ``backend``): Stable-Baselines3's, or SBX's on JAX.

=========  =====================================================  ===============================
backend    agents                                                 installed by
=========  =====================================================  ===============================
``sb3``    ``stable_baselines3.PPO`` / ``A2C`` / ``DDPG`` / ``SAC``  the package itself
``sbx``    :mod:`shaprl_ray.training.sbx_agents` (SBX's, SB3's        the ``[jax]`` extra
           defaults and networks)
=========  =====================================================  ===============================

Both take SB3's constructor arguments and hand back an SB3 ``BaseAlgorithm`` (``learn``,
``predict``, ``save``), so the trial is the same code for both.

JAX on CPU runs its compiled code on a thread pool that it sizes, when its CPU backend starts, to
the CPUs the process may run on (its affinity mask); ``XLA_FLAGS``' thread options do not bound it
(JAX's maintainers: jax-ml/jax#1539). :func:`configure_jax` starts the backend with the mask
narrowed to the trial's CPUs and then gives every thread the whole mask back, so the pool has one
thread per trial CPU, free to run on any core, as torch's ``set_num_threads`` gives torch.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping
from importlib import metadata, util
from pathlib import Path
from typing import Any

from shaprl_ray.errors import StudyError
from shaprl_ray.vocab import BACKENDS, TABLE1, algorithm_class

#: The one line for a study with ``backend = "sbx"`` where the ``[jax]`` extra is missing.
SBX_MISSING = (
    'backend = "sbx": SBX and JAX (the [jax] extra) are not installed here; install them with '
    "pip install 'shaprl-ray[jax]' (make's venv has them), or set backend = \"sb3\""
)
#: Arguments SBX's classes accept but ignore or give another meaning than SB3 does, per algorithm.
SBX_REFUSED = {
    "PPO": {"clip_range_vf": "SBX ignores it", "target_kl": "SBX adapts the learning rate to it; SB3 stops the epoch"},
}
#: The name of XLA's CPU compute threads (``/proc/<pid>/task/*/comm``).
XLA_POOL_THREAD = "tf_XLAEigen"
_jax_setup: tuple[int, str] | None = None


def sbx_installed() -> bool:
    """Whether SBX and JAX can be imported here (found, not imported)."""
    return all(util.find_spec(name) is not None for name in ("sbx", "jax", "flax", "optax"))


def check_backend(backend: str, sb3: Mapping[str, Mapping[str, Any]] | None = None) -> None:
    """Raise :class:`StudyError` with one line unless ``backend``'s learners can train here with the
    study's ``[sb3.<ALGO>]`` overrides: its library installed, every override an argument of the
    backend's class of that algorithm. SB3's own overrides are checked with the study."""
    if backend not in BACKENDS:
        raise StudyError(f"backend: unknown value {backend!r}; expected one of {', '.join(BACKENDS)}")
    if backend != "sbx":
        return
    if not sbx_installed():
        raise StudyError(SBX_MISSING)
    import inspect

    from shaprl_ray.training.sbx_agents import AGENTS

    for algorithm, overrides in (sb3 or {}).items():
        params = inspect.signature(AGENTS[algorithm].__init__).parameters
        for key in overrides:
            where = f"sb3.{algorithm}.{key}"
            if key in SBX_REFUSED.get(algorithm, {}):
                raise StudyError(f'{where}: not with backend = "sbx" ({SBX_REFUSED[algorithm][key]})')
            if key not in params and key != "action_noise_std":
                raise StudyError(f'{where}: SBX\'s {algorithm} has no such argument; not with backend = "sbx"')


def agent_class(backend: str, algorithm: str) -> type[Any]:
    """The class that trains ``algorithm`` in ``backend``; SBX's imports JAX (configure it first)."""
    if backend == "sb3":
        found = algorithm_class(algorithm)  # the paper's four, or any SB3 or sb3-contrib class
        if found is None:
            raise ValueError(f"unknown algorithm {algorithm!r}")
        return found
    if algorithm not in TABLE1:
        raise ValueError(f"unknown algorithm {algorithm!r} for backend {backend!r}")
    if backend == "sbx":
        if not sbx_installed():
            raise StudyError(SBX_MISSING)
        from shaprl_ray.training.sbx_agents import AGENTS

        return AGENTS[algorithm]
    raise ValueError(f"unknown backend {backend!r}; expected one of {', '.join(BACKENDS)}")


def backend_versions(backend: str) -> dict[str, str | None]:
    """The dataset's ``backend``, ``backend_version`` (the version of the library that trained the
    policy) and ``jax_version`` (an ``sbx`` row's jax; None for ``sb3``)."""
    library = {"sb3": "stable-baselines3", "sbx": "sbx-rl"}[backend]
    return {
        "backend": backend,
        "backend_version": _version(library),
        "jax_version": _version("jax") if backend == "sbx" else None,
    }


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def configure_jax(threads: int, device: str = "cpu") -> None:
    """Start JAX's backend for a trial: ``threads`` CPU compute threads, on ``device``.

    ``device`` ``"cpu"`` keeps JAX on the CPU (``jax_platforms = "cpu"``); ``"cuda"`` puts the
    learner on the GPU (JAX's CUDA plugin, the CUDA image's) without reserving most of its memory at
    start, so trials holding fractions of one GPU fit side by side. JAX's backend starts once per
    process: a second call with other settings raises :class:`RuntimeError`, as does a backend that
    had started before this call with more threads.
    """
    global _jax_setup
    if _jax_setup is not None:
        if _jax_setup != (threads, device):
            raise RuntimeError(
                f"JAX in this process runs {_jax_setup[0]} CPU thread(s) on {_jax_setup[1]}; a trial asking for "
                f"{threads} on {device} needs a process of its own"
            )
        return
    gpu = device.startswith("cuda")
    if gpu:
        os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
    import jax

    jax.config.update("jax_platforms", "cuda,cpu" if gpu else "cpu")
    if not gpu:
        # SBX dispatches many tiny computations and reads each result back at once: run them on
        # the calling thread, not handed to the pool's thread and waited for (a third of the CPU
        # time of a small network's call here).
        jax.config.update("jax_cpu_enable_async_dispatch", False)
    allowed = os.sched_getaffinity(0)
    os.sched_setaffinity(0, sorted(allowed)[: max(1, threads)])
    try:
        jax.devices()  # starts the backend: its pool takes the narrowed mask's size
    finally:
        for task in Path("/proc/self/task").iterdir():
            with contextlib.suppress(OSError):  # a thread that ended meanwhile
                os.sched_setaffinity(int(task.name), allowed)
    pool = xla_pool_threads()
    if pool > threads:
        raise RuntimeError(f"JAX runs {pool} CPU threads, wanted {threads}: its backend had started before the trial")
    _jax_setup = (threads, device)


def xla_pool_threads() -> int:
    """How many of this process's threads are XLA's CPU compute threads."""
    count = 0
    for task in Path("/proc/self/task").iterdir():
        with contextlib.suppress(OSError):
            count += (task / "comm").read_text().strip() == XLA_POOL_THREAD
    return count


def nonfinite_parameter(model: Any) -> str | None:
    """The name of the first parameter of ``model``'s networks that is not finite; None if all are.
    SB3's policies are torch modules; SBX's keep their parameters in JAX train states."""
    if not hasattr(model.policy, "named_parameters"):
        from shaprl_ray.training.sbx_agents import nonfinite_parameter as sbx_nonfinite

        return sbx_nonfinite(model)
    import torch

    return next((name for name, p in model.policy.named_parameters() if not torch.isfinite(p).all()), None)
