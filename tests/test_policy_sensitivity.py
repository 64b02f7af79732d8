"""Finite-difference physics sensitivity: recovers known gradients, curvatures and its own noise,
is deterministic in the real engines, and loads only the models a study wrote."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from shaprl_ray.cli import main
from shaprl_ray.envs import base_env, make_env
from shaprl_ray.envs.bullet import pybullet
from shaprl_ray.errors import ShaprlError
from shaprl_ray.store.results import ResultStore
from shaprl_ray.store.trust import model_key
from shaprl_ray.training.policy_sensitivity import (
    finite_difference,
    load_model,
    policy_returns,
    policy_sensitivity,
    step_sweep,
    study_row_of_model,
)
from shaprl_ray.vocab import ENGINES, env_id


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
    assert s.curvature == pytest.approx({"mass": 0.0, "friction": -80.0, "gear": 0.0}, abs=1e-6)
    assert s.j0 == pytest.approx(300.0 - 40.0 + episode_noise.mean())
    # Common random numbers cancel the episode noise exactly here.
    assert max(s.stderr.values()) == pytest.approx(0.0, abs=1e-9)
    assert s.norm_stderr == pytest.approx(0.0, abs=1e-9) and s.debiased == pytest.approx(s.norm)
    assert json.loads(s.to_json())["episodes"] == 8


def _correlated(g: np.ndarray, noise: float, episodes: int, rng: np.random.Generator):
    """Returns whose per-episode gradient is g + eps_e * (1, 1, 0): the partials share their noise."""
    eps = rng.normal(0, noise, size=episodes)
    shared = rng.normal(0, 50.0, size=episodes)  # common to every physics: CRN cancels it
    names = ("mass", "friction", "gear")

    def returns(physics):
        slope = g[:, None] + np.array([1.0, 1.0, 0.0])[:, None] * eps[None, :]
        return 100.0 + shared + sum((physics.get(n, 1.0) - 1.0) * slope[i] for i, n in enumerate(names))

    return returns


def test_the_standard_error_of_s_accounts_for_correlated_partials() -> None:
    """Over repeated measurements the reported SE matches the actual spread of S; ignoring the
    partials' covariance (a diagonal-only formula) would understate it by a factor sqrt(2) here."""
    rng = np.random.default_rng(0)
    g = np.array([100.0, 100.0, 0.0])
    runs = [finite_difference(_correlated(g, 30.0, 10, rng)) for _ in range(400)]
    spread = np.std([r.norm for r in runs], ddof=1)
    reported = np.mean([r.norm_stderr for r in runs])
    assert reported == pytest.approx(spread, rel=0.15)
    uncorrelated = np.mean([np.linalg.norm([r.gradient[k] * r.stderr[k] for k in r.gradient]) / r.norm for r in runs])
    assert uncorrelated < 0.8 * spread
    assert np.all([abs(r.covariance[0][1]) > 0 for r in runs])


def test_debiased_s_removes_the_noise_that_inflates_a_null_gradient() -> None:
    rng = np.random.default_rng(1)
    runs = [finite_difference(_correlated(np.zeros(3), 30.0, 10, rng)) for _ in range(400)]
    # E||g_hat||^2 = ||g||^2 + trace(Sigma): with g = 0 the plain norm is all noise.
    assert np.mean([r.norm**2 for r in runs]) == pytest.approx(
        np.mean([np.trace(np.array(r.covariance)) for r in runs]), rel=0.2
    )
    assert np.mean([r.debiased for r in runs]) < 0.5 * np.mean([r.norm for r in runs])
    assert np.mean([r.norm < 2 * r.norm_stderr for r in runs]) > 0.5  # flagged as noise


def test_a_step_sweep_measures_the_unperturbed_episodes_once() -> None:
    calls = []

    def returns(physics):
        calls.append(dict(physics))
        return np.array([200.0 * physics.get("mass", 1.0) ** 2, 100.0])

    sweep = step_sweep(returns, [0.02, 0.05, 0.1], parameters=["mass"])
    assert [s.delta for s in sweep] == [0.02, 0.05, 0.1]
    assert sum(1 for c in calls if not c) == 1 and len(calls) == 1 + 3 * 2
    # A quadratic: central differences are exact at any step, the curvature is 2 x 200 / 2 episodes.
    assert {round(s.gradient["mass"], 9) for s in sweep} == {200.0}
    assert {round(s.curvature["mass"], 6) for s in sweep} == {200.0}


def test_reports_evaluation_noise_when_episodes_disagree() -> None:
    rng = np.random.default_rng(1)
    s = finite_difference(lambda physics: rng.normal(0, 10.0, size=20), parameters=["mass"], delta=0.1)
    assert s.stderr["mass"] > 1.0


class _ZeroPolicy:
    def __init__(self, shape):
        self.shape = shape

    def predict(self, obs, deterministic=True):
        return np.zeros(self.shape, np.float32), None


def _ppo(task: str, engine: str):
    """An untrained SB3 PPO: a fixed, seeded network whose deterministic actions are not zero."""
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", make_env(task, engine), seed=3, n_steps=64, device="cpu")


@pytest.mark.parametrize("engine", ENGINES)
def test_s_theta_of_a_real_policy_is_deterministic(engine: str) -> None:
    """Same seeds, deterministic policy, deterministic physics: the same numbers every time."""
    model = _ppo("Hopper", engine)
    returns = policy_returns(model, "Hopper", engine, episodes=2, seed=7)
    once = returns({"mass": 1.0})
    np.testing.assert_array_equal(once, returns({"mass": 1.0}))
    np.testing.assert_array_equal(once, returns({}))  # a scale of 1 is the task's own physics
    assert not np.array_equal(once, returns({"mass": 1.1}))
    first = policy_sensitivity(model, "Hopper", engine, episodes=2, delta=0.1, seed=7)
    assert first.to_json() == policy_sensitivity(model, "Hopper", engine, episodes=2, delta=0.1, seed=7).to_json()
    assert first.j0 == pytest.approx(once.mean())


@pytest.mark.parametrize("engine", ENGINES)
def test_real_engines_feel_mass_but_not_gear_without_action(engine: str) -> None:
    """With zero actions the gear cannot matter (exactly 0); the body masses do."""
    policy = _ZeroPolicy(make_env("Hopper", engine).action_space.shape)
    s = policy_sensitivity(policy, "Hopper", engine, episodes=2, delta=0.1, parameters=["mass", "gear"])  # type: ignore[arg-type]  # duck-typed: only predict()
    assert s.gradient["gear"] == 0.0
    assert s.gradient["mass"] != 0.0
    assert s.norm == pytest.approx(abs(s.gradient["mass"]))


def test_physics_scales_reach_both_engines() -> None:
    for engine in ENGINES:
        # the twin exposes its MuJoCo model as gymnasium's MujocoEnv does
        model = base_env(make_env("Hopper", engine, physics={"mass": 2.0})).model
        base_model = base_env(make_env("Hopper", engine)).model
        np.testing.assert_allclose(model.body_mass, 2.0 * base_model.body_mass)
    bullet = base_env(make_env("Hopper", "pybullet", physics={"mass": 2.0})).bullet
    torso = bullet.body_links()["torso"]
    mass = pybullet.getDynamicsInfo(bullet.robot, torso, physicsClientId=bullet.client)[0]
    assert mass == pytest.approx(2.0 * 3.6652, rel=1e-3)
    with pytest.raises(ValueError, match="mass, friction, gear"):
        make_env("Hopper", "mujoco", physics={"gravity": 1.1})


def _study_with_model(out: Path) -> Path:
    """A study folder whose one row names a saved (untrained) PPO under ``out/models/``."""
    store = ResultStore(out)
    out.mkdir(parents=True)
    _ppo("Hopper", "pybullet").save(out / "saved.zip")
    model = store.put_model(out / "saved.zip", "t-s0", model_key(create=True))  # as a sweep publishes it
    row = {
        "study": "t",
        "trial_id": "t-s0",
        "config_id": "t",
        "row_kind": "study",
        "algorithm": "PPO",
        "task": "Hopper",
        "direction": "pb2mj",
        "source_env": env_id("Hopper", "pybullet"),
        "target_env": env_id("Hopper", "mujoco"),
        "seed": 0,
        "learning_rate": 3e-4,
        "gamma": 0.99,
        "clip_range": 0.2,
        "n_steps": 64,
        "train_steps": 0,
        "status": "ok",
        **model,
        "provenance": "shaprl-ray",
        "testbed": "twin",
    }
    store.write_rows([row], name="all")
    return Path(store.model_location(model["model_path"]))


def test_only_models_the_study_wrote_are_loaded(tmp_path: Path, caplog) -> None:
    model = _study_with_model(tmp_path / "study")
    assert study_row_of_model(model, tmp_path / "study")["direction"] == "pb2mj"
    stray = tmp_path / "elsewhere.zip"
    stray.write_bytes(model.read_bytes())
    with pytest.raises(ShaprlError, match="not under"):
        load_model(stray, study_dir=tmp_path / "study")
    unnamed = model.with_name("other.zip")
    unnamed.write_bytes(model.read_bytes())
    with pytest.raises(ShaprlError, match="no row"):
        load_model(unnamed, study_dir=tmp_path / "study")
    (tmp_path / "link.zip").symlink_to(stray)
    with pytest.raises(ShaprlError, match="not under"):  # a link is judged by where it points
        load_model(model.parent / ".." / ".." / "link.zip", study_dir=tmp_path / "study")
    with pytest.raises(ShaprlError, match="--trust-model"):
        load_model(stray)
    with caplog.at_level(logging.WARNING):
        trusted: Any = load_model(stray, trust=True)  # a PPO: its n_steps says the right file loaded
        assert trusted.n_steps == 64
    assert "pickles" in caplog.text
    owned: Any = load_model(model, study_dir=tmp_path / "study")
    assert owned.n_steps == 64


def test_a_tampered_zip_and_a_foreign_folder_are_not_loaded(tmp_path: Path, monkeypatch) -> None:
    """--study-dir loads a zip only if its row's digest and this user's seal match its bytes: a
    changed zip, another user's folder and an unsealed row are refused in one line."""
    import zipfile

    model = _study_with_model(tmp_path / "study")
    good = model.read_bytes()
    # the zip changed after its sweep wrote it (one member rewritten): its digest no longer matches
    with zipfile.ZipFile(model, "a") as archive:
        archive.writestr("payload.txt", "not what the sweep wrote")
    with pytest.raises(ShaprlError, match="not those its sweep wrote"):
        load_model(model, study_dir=tmp_path / "study")
    model.write_bytes(good)
    assert load_model(model, study_dir=tmp_path / "study") is not None
    # the same folder received by another user (another model key): every row names its zip, its
    # digests match, and still nothing loads, as the seals are not this user's
    monkeypatch.setenv("SHAPRL_MODEL_KEY_FILE", str(tmp_path / "another-users-key"))
    model_key(create=True)
    with pytest.raises(ShaprlError, match="not written by a sweep with your model key"):
        load_model(model, study_dir=tmp_path / "study")
    # a row without a seal (written by hand beside a zip), refused in one line
    store = ResultStore(tmp_path / "study")
    frame = store.read().to_dict("records")[0]
    store.write_rows([{**frame, "model_sha256": None, "model_seal": None}], name="all")
    with pytest.raises(ShaprlError, match="records no sealed digest"):
        load_model(model, study_dir=tmp_path / "study")
    (tmp_path / "notes.txt").write_text("no zip")
    with pytest.raises(ShaprlError, match="not an SB3 model zip"):
        load_model(tmp_path / "notes.txt", trust=True)


def test_cli_measures_a_study_model_over_several_steps(tmp_path: Path, capsys) -> None:
    model = _study_with_model(tmp_path / "study")
    with pytest.raises(SystemExit, match="2"):
        main(["sensitivity", str(model)])  # neither --study-dir nor --trust-model
    assert "--study-dir" in capsys.readouterr().err
    args = ["sensitivity", str(model), "--study-dir", str(tmp_path / "study"), "--episodes", "2"]
    assert main([*args, "--deltas", "0.02,0.05,0.1", "--json"]) == 0
    out = capsys.readouterr().out
    assert "(Hopper, pybullet, delta 0.02" in out and "delta 0.1," in out and "(max - min) / mean" in out
    results = json.loads(out[out.index("[") :])
    assert [r["delta"] for r in results] == [0.02, 0.05, 0.1]
    assert len({r["j0"] for r in results}) == 1  # one unperturbed measurement for every step
    with pytest.raises(SystemExit, match="2"):
        main([*args, "--deltas", "0.1,x"])
