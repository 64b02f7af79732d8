"""Finite-difference physics sensitivity: recovers known gradients, and perturbs the real engines."""

from __future__ import annotations

import json

import numpy as np
import pytest

from shaprl_ray.envs import make_env
from shaprl_ray.envs.bullet import pybullet
from shaprl_ray.training.sensitivity import finite_difference, policy_sensitivity
from shaprl_ray.vocab import ENGINES


def test_recovers_a_known_gradient_despite_episode_noise() -> None:
    episode_noise = np.random.default_rng(0).normal(0, 50.0, size=8)  # same seeds -> same noise

    def returns(physics):
        mass, friction = physics.get("mass", 1.0), physics.get("friction", 1.0)
        return 300.0 * mass - 40.0 * friction**2 + episode_noise

    s = finite_difference(returns, delta=0.05)
    assert s.gradient["mass"] == pytest.approx(300.0)
    assert s.gradient["friction"] == pytest.approx(-80.0)
    assert s.gradient["gear"] == pytest.approx(0.0)
    assert s.norm == pytest.approx(np.hypot(300.0, 80.0))
    # Common random numbers cancel the episode noise exactly here.
    assert max(s.stderr.values()) == pytest.approx(0.0, abs=1e-9)
    assert json.loads(s.to_json())["episodes"] == 8


def test_reports_evaluation_noise_when_episodes_disagree() -> None:
    rng = np.random.default_rng(1)
    s = finite_difference(lambda physics: rng.normal(0, 10.0, size=20), parameters=["mass"], delta=0.1)
    assert s.stderr["mass"] > 1.0


class _ZeroPolicy:
    def __init__(self, shape):
        self.shape = shape

    def predict(self, obs, deterministic=True):
        return np.zeros(self.shape, np.float32), None


@pytest.mark.parametrize("engine", ENGINES)
def test_real_engines_feel_mass_but_not_gear_without_action(engine: str) -> None:
    """With zero actions the gear cannot matter (exactly 0); the body masses do."""
    policy = _ZeroPolicy(make_env("Hopper", engine).action_space.shape)
    s = policy_sensitivity(policy, "Hopper", engine, episodes=2, delta=0.1, parameters=["mass", "gear"])
    assert s.gradient["gear"] == 0.0
    assert s.gradient["mass"] != 0.0
    assert s.norm == pytest.approx(abs(s.gradient["mass"]))


def test_physics_scales_reach_both_engines() -> None:
    for engine in ENGINES:
        heavy = make_env("Hopper", engine, physics={"mass": 2.0}).unwrapped
        model = heavy.model  # the twin exposes its MuJoCo model as gymnasium's MujocoEnv does
        base = make_env("Hopper", engine).unwrapped
        base_model = base.model
        np.testing.assert_allclose(model.body_mass, 2.0 * base_model.body_mass)
    bullet = make_env("Hopper", "pybullet", physics={"mass": 2.0}).unwrapped.bullet
    torso = bullet.body_links()["torso"]
    mass = pybullet.getDynamicsInfo(bullet.robot, torso, physicsClientId=bullet.client)[0]
    assert mass == pytest.approx(2.0 * 3.6652, rel=1e-3)
    with pytest.raises(ValueError, match="mass, friction, gear"):
        make_env("Hopper", "mujoco", physics={"gravity": 1.1})
