"""Physics sensitivity S(theta) = ||grad_omega J(pi_theta; omega)|| at the source physics.

The paper's Theorem 1 bounds the transfer gap by S(theta) ||omega_S - omega_T||, and argues it
with plots only. This module measures S(theta) for a trained policy by central finite differences
over named physics parameters of the source engine (:data:`PHYSICS_PARAMETERS`: body-mass,
friction and actuator-gear scales), each perturbed by a relative +-delta. omega is measured in
relative units (1 = the task's own physics), so dJ/domega_i is "return per 100% change".

Common random numbers: the +delta and -delta evaluations use the same episode seeds and a
deterministic policy, so the difference is the physics' effect, not evaluation noise; the noise
that remains is reported as the standard error of the per-episode differences.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from shaprl_ray.envs import PHYSICS_PARAMETERS, make_env
from shaprl_ray.errors import ShaprlError

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm

# Episode returns under physics scales, one return per evaluation seed (same seeds every call).
ReturnsFn = Callable[[Mapping[str, float]], np.ndarray]


@dataclass(frozen=True)
class Sensitivity:
    """Finite-difference estimate of grad_omega J at omega = 1.

    Attributes:
        norm: S(theta), the Euclidean norm of the gradient (return per unit relative change).
        gradient: dJ/domega_i for each physics parameter.
        stderr: standard error of each partial from the paired per-episode differences.
        norm_stderr: first-order (delta-method) standard error of the norm.
        delta: relative perturbation used.
        episodes: evaluation episodes per perturbed physics.
    """

    norm: float
    gradient: dict[str, float]
    stderr: dict[str, float]
    norm_stderr: float
    delta: float
    episodes: int

    def to_json(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)


def finite_difference(
    returns: ReturnsFn, parameters: Sequence[str] = PHYSICS_PARAMETERS, delta: float = 0.05
) -> Sensitivity:
    """Central differences of ``returns`` at scale 1 for each parameter, with common random numbers.

    :param returns: maps physics scales to per-episode returns (same seeds, same order each call).
    :param parameters: names of the physics parameters to perturb.
    :param delta: relative perturbation (0.05 = +-5%).
    """
    if not 0 < delta < 1:
        raise ShaprlError(f"delta must be in (0, 1), got {delta}")
    gradient, stderr = {}, {}
    episodes = 0
    for name in parameters:
        plus = np.asarray(returns({name: 1.0 + delta}), dtype=float)
        minus = np.asarray(returns({name: 1.0 - delta}), dtype=float)
        per_episode = (plus - minus) / (2.0 * delta)
        episodes = len(per_episode)
        gradient[name] = float(per_episode.mean())
        stderr[name] = float(per_episode.std(ddof=1) / np.sqrt(episodes)) if episodes > 1 else float("nan")
    g = np.array(list(gradient.values()))
    se = np.array(list(stderr.values()))
    norm = float(np.linalg.norm(g))
    norm_se = float(np.sqrt(np.sum((g * se) ** 2)) / norm) if norm > 0 else float(np.linalg.norm(se))
    return Sensitivity(norm, gradient, stderr, norm_se, delta, episodes)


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
    """S(theta) of a trained SB3 ``model`` at the physics of ``engine`` (costs 2 x parameters x episodes)."""
    return finite_difference(policy_returns(model, task, engine, episodes, seed), parameters, delta)


def load_model(path: str, algorithm: str | None = None) -> BaseAlgorithm:
    """Load an SB3 zip; ``algorithm`` (PPO, A2C, DDPG, SAC) is read from the file when not given."""
    import zipfile

    import stable_baselines3 as sb3

    if algorithm is None:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
        module = data.get("policy_class", {}).get("__module__", "")
        if ".sac." in module:
            algorithm = "SAC"
        elif ".td3." in module:  # SB3's DDPG is TD3 without delay and target smoothing
            algorithm = "DDPG" if data.get("policy_delay") == 1 else "TD3"
        elif "clip_range" in data:
            algorithm = "PPO"
        elif "gae_lambda" in data:
            algorithm = "A2C"
        else:
            raise ShaprlError(f"{path}: cannot tell the SB3 algorithm; pass --algorithm")
    return getattr(sb3, algorithm).load(path, device="cpu")
