"""Physics sensitivity S(theta) = ||grad_omega J(pi_theta; omega)|| at the source physics.

The paper's Theorem 1 replaces the Lipschitz constant of J in the physics omega by S(theta); the
Taylor step it rests on is a first-order approximation for a small change of omega, not a bound
(a gradient norm at one point is a lower bound on the Lipschitz constant, not an upper one). This
module measures S(theta) for a trained policy by central finite differences over named physics
parameters of the source engine (:data:`PHYSICS_PARAMETERS`: body-mass, friction and actuator-gear
scales), each perturbed by a relative +-delta. omega is in relative units (1 = the task's own
physics), so dJ/domega_i is "return per 100% change".

Common random numbers: every evaluation (the unperturbed J_0, each +delta and -delta) uses the same
episode seeds and the deterministic policy, so a difference is the physics' effect, not evaluation
noise. What noise remains is estimated from the per-episode difference vectors, whose components
share their episodes and so are correlated: the standard error of S uses their covariance, and S
is also given debiased (noise inflates ``||g||^2`` by the trace of that covariance). The curvature
``(J_+ + J_- - 2 J_0) / delta^2`` says how far the first-order picture holds; a sweep over several
deltas (:func:`step_sweep`) says whether the estimate depends on the step (returns of terminating
tasks jump where a perturbation flips a fall).

SB3 model zips are pickles, so :func:`load_model` loads only a model a study wrote (under its
``models/`` folder and named by one of its rows) unless told to trust the file.
"""

from __future__ import annotations

import io
import json
import logging
import zipfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from shaprl_ray.envs import PHYSICS_PARAMETERS, make_env
from shaprl_ray.errors import ShaprlError
from shaprl_ray.store.results import MODELS_DIR, ResultStore, is_uri, read_results
from shaprl_ray.store.trust import check_model

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm

logger = logging.getLogger(__name__)

# Episode returns under physics scales, one return per evaluation seed (same seeds every call).
ReturnsFn = Callable[[Mapping[str, float]], np.ndarray]


@dataclass(frozen=True)
class Sensitivity:
    """Finite-difference estimate of grad_omega J at omega = 1.

    Attributes:
        norm: S(theta) = ||g||, the Euclidean norm of the estimated gradient g (return per unit
            relative change), as the paper defines it.
        gradient: dJ/domega_i for each physics parameter.
        stderr: standard error of each partial, from the paired per-episode differences.
        norm_stderr: delta-method standard error of ``norm`` with the partials' covariance
            Sigma: ``sqrt(g' Sigma g) / ||g||`` (``sqrt(trace Sigma)`` where g = 0).
        debiased: ``sqrt(max(||g||^2 - trace Sigma, 0))``; E||g||^2 = ||grad J||^2 + trace Sigma.
        covariance: Sigma, the covariance of the estimated partials (parameter order of ``gradient``).
        j0: mean return at the unperturbed physics (the same episodes).
        curvature: ``(J_+ + J_- - 2 J_0) / delta^2`` for each parameter (return per unit^2).
        curvature_stderr: standard error of each curvature, from the per-episode values.
        delta: relative perturbation used.
        episodes: evaluation episodes per physics.
    """

    norm: float
    gradient: dict[str, float]
    stderr: dict[str, float]
    norm_stderr: float
    debiased: float
    covariance: list[list[float]]
    j0: float
    curvature: dict[str, float]
    curvature_stderr: dict[str, float]
    delta: float
    episodes: int

    @property
    def curvature_norm(self) -> float:
        """Euclidean norm of the per-parameter curvatures (return per unit^2)."""
        return float(np.linalg.norm(list(self.curvature.values())))

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)


def finite_difference(
    returns: ReturnsFn, parameters: Sequence[str] = PHYSICS_PARAMETERS, delta: float = 0.05
) -> Sensitivity:
    """Central differences of ``returns`` at scale 1 for each parameter, with common random numbers.

    Costs ``1 + 2 x len(parameters)`` calls of ``returns``.

    :param returns: maps physics scales to per-episode returns (same seeds, same order each call).
    :param parameters: names of the physics parameters to perturb.
    :param delta: relative perturbation (0.05 = +-5%).
    """
    if not 0 < delta < 1:
        raise ShaprlError(f"delta must be in (0, 1), got {delta}")
    base = np.asarray(returns({}), dtype=float)
    plus = np.column_stack([np.asarray(returns({name: 1.0 + delta}), dtype=float) for name in parameters])
    minus = np.column_stack([np.asarray(returns({name: 1.0 - delta}), dtype=float) for name in parameters])
    n = len(base)
    per_episode = (plus - minus) / (2.0 * delta)  # (episodes, parameters): one gradient per episode
    second = (plus + minus - 2.0 * base[:, None]) / delta**2
    g = per_episode.mean(axis=0)
    if n > 1:
        sigma = np.atleast_2d(np.cov(per_episode, rowvar=False, ddof=1)) / n
        curvature_se = second.std(axis=0, ddof=1) / np.sqrt(n)
    else:
        sigma = np.full((len(parameters), len(parameters)), np.nan)
        curvature_se = np.full(len(parameters), np.nan)
    norm = float(np.linalg.norm(g))
    trace = float(np.trace(sigma))
    norm_se = float(np.sqrt(g @ sigma @ g) / norm) if norm > 0 else float(np.sqrt(trace))
    return Sensitivity(
        norm=norm,
        gradient=dict(zip(parameters, map(float, g), strict=True)),
        stderr=dict(zip(parameters, map(float, np.sqrt(np.diag(sigma))), strict=True)),
        norm_stderr=norm_se,
        debiased=float(np.sqrt(max(norm**2 - trace, 0.0))) if np.isfinite(trace) else norm,
        covariance=sigma.tolist(),
        j0=float(base.mean()),
        curvature=dict(zip(parameters, map(float, second.mean(axis=0)), strict=True)),
        curvature_stderr=dict(zip(parameters, map(float, curvature_se), strict=True)),
        delta=delta,
        episodes=n,
    )


def step_sweep(
    returns: ReturnsFn, deltas: Sequence[float], parameters: Sequence[str] = PHYSICS_PARAMETERS
) -> list[Sensitivity]:
    """:func:`finite_difference` at each of ``deltas``; the unperturbed episodes are run once."""
    cache: dict[tuple[tuple[str, float], ...], np.ndarray] = {}

    def cached(physics: Mapping[str, float]) -> np.ndarray:
        key = tuple(sorted(physics.items()))
        if key not in cache:
            cache[key] = returns(physics)
        return cache[key]

    return [finite_difference(cached, parameters, delta) for delta in deltas]


def policy_returns(model: BaseAlgorithm, task: str, engine: str, episodes: int = 10, seed: int = 0) -> ReturnsFn:
    """A :data:`ReturnsFn` that runs ``model``'s deterministic policy in ``task`` on ``engine``.

    Episode ``i`` always starts from reset seed ``seed + i``, whatever the physics.
    """

    def returns(physics: Mapping[str, float]) -> np.ndarray:
        env = make_env(task, engine, physics=physics)
        out = []
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            total, done = 0.0, False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, reward, terminated, truncated, _ = env.step(action)
                total += float(reward)
                done = terminated or truncated
            out.append(total)
        env.close()
        return np.array(out)

    return returns


def policy_sensitivity(
    model: BaseAlgorithm,
    task: str,
    engine: str,
    episodes: int = 10,
    delta: float = 0.05,
    seed: int = 0,
    parameters: Sequence[str] = PHYSICS_PARAMETERS,
) -> Sensitivity:
    """S(theta) of a trained SB3 ``model`` at the physics of ``engine`` (costs (1 + 2 x parameters) x episodes)."""
    return finite_difference(policy_returns(model, task, engine, episodes, seed), parameters, delta)


def study_row_of_model(path: str | Path, study_dir: str | Path) -> dict[str, Any]:
    """The row of the study in ``study_dir`` that names the model at ``path``.

    Raises :class:`ShaprlError` unless the file lies under ``<study_dir>/models/`` (links
    resolved) and one of the study's rows records it as its ``model_path``.
    """
    if is_uri(study_dir):
        raise ShaprlError(f"--study-dir {study_dir}: models are loaded from local files; give a (mounted) folder")
    model = Path(path).resolve()
    store = ResultStore(study_dir)
    models = Path(store.path(MODELS_DIR)).resolve()
    if not model.is_relative_to(models):
        raise ShaprlError(f"{path}: not under {models}; only models the study wrote are loaded (or --trust-model)")
    frame = read_results(study_dir)
    named = frame["model_path"].dropna()
    hits = [i for i, where in named.items() if Path(store.model_location(where)).resolve() == model]
    if not hits:
        raise ShaprlError(f"{path}: no row of {study_dir} names this model; only models the study wrote are loaded")
    return dict(frame.loc[hits[0]].to_dict())


def load_model(
    path: str | Path,
    algorithm: str | None = None,
    *,
    study_dir: str | Path | None = None,
    trust: bool = False,
) -> BaseAlgorithm:
    """Load an SB3 zip; ``algorithm`` (PPO, A2C, DDPG, SAC) is read from the file when not given.

    An SB3 zip holds pickles, which run code when loaded: the file must be one that a sweep of
    this user wrote into the study in ``study_dir`` (:func:`study_row_of_model`, and its row's
    seal: :func:`~shaprl_ray.store.trust.check_model`), unless ``trust`` is set, which loads any
    file and logs a warning. The bytes checked are the bytes loaded.
    """
    from shaprl_ray.training.backends import agent_class

    row = None
    if trust:
        logger.warning("loading %s unchecked: an SB3 zip holds pickles, which run code when loaded", path)
    elif study_dir is None:
        raise ShaprlError(f"{path}: name the study that wrote it (--study-dir OUT), or pass --trust-model")
    else:
        row = study_row_of_model(path, study_dir)
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ShaprlError(f"{path}: cannot read the model: {exc.strerror or exc}") from None
    if row is not None:
        check_model(data, Path(path).resolve().name, row, str(study_dir))
    if not zipfile.is_zipfile(io.BytesIO(data)):
        raise ShaprlError(f"{path}: not an SB3 model zip")
    backend = "sbx" if _policy_module(data).startswith("shaprl_ray.training.sbx_agents") else "sb3"
    if algorithm is None:
        algorithm = str(row["algorithm"]) if row is not None else _algorithm_of(data, path)
    return agent_class(backend, algorithm).load(io.BytesIO(data), device="cpu")


def _zip_data(zipped: bytes) -> dict[str, Any]:
    """The ``data`` member of an SB3 zip (JSON), {} where it has none that parses."""
    try:
        with zipfile.ZipFile(io.BytesIO(zipped)) as archive:
            data = json.loads(archive.read("data"))
    except (KeyError, ValueError, zipfile.BadZipFile):
        return {}
    return data if isinstance(data, dict) else {}


def _policy_module(zipped: bytes) -> str:
    """The module of the policy class a zip was saved with (SB3's, or an SBX agent's of this package)."""
    policy = _zip_data(zipped).get("policy_class")
    return str(policy.get("__module__", "")) if isinstance(policy, dict) else ""


def _algorithm_of(zipped: bytes, path: str | Path) -> str:
    data = _zip_data(zipped)
    module = _policy_module(zipped)
    if module.startswith("shaprl_ray.training.sbx_agents"):
        raise ShaprlError(f"{path}: an SBX agent's zip; pass --algorithm or --study-dir")
    if ".sac." in module:
        return "SAC"
    if ".td3." in module:  # SB3's DDPG is TD3 without delay and target smoothing
        return "DDPG" if data.get("policy_delay") == 1 else "TD3"
    if "clip_range" in data:
        return "PPO"
    if "gae_lambda" in data:
        return "A2C"
    raise ShaprlError(f"{path}: cannot tell the SB3 algorithm; pass --algorithm")
