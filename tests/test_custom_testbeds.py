"""Custom testbeds: any two gymnasium environments per task, a perturbed MuJoCo side, and the
guarantee that the built-in presets plan exactly what they planned before testbeds were declared."""

from __future__ import annotations

import hashlib
import json
import tomllib
from pathlib import Path
from typing import Any, cast

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest

import shaprl_ray.envs as envs
from shaprl_ray.envs.physics import PHYSICS_PARAMETERS
from shaprl_ray.envs.testbed import check_testbed, make_side, resolve
from shaprl_ray.errors import StudyError
from shaprl_ray.study.plan import build_plan
from shaprl_ray.study.study import PRESETS, load_study, parse_study, resumed_study
from shaprl_ray.vocab import Side, builtin_testbed
from shaprl_ray.vocab import Testbed as Declared  # not a test class

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "preset-plans"


# --- the built-in presets are unchanged -----------------------------------------------------------------
@pytest.mark.parametrize("preset", PRESETS)
def test_each_preset_plans_the_stored_configurations_and_seeds(preset: str) -> None:
    """plans.json holds each preset's plan as computed before testbeds were declarations (its columns
    then, in order): the same trials, ids, environments, hyperparameters and seeds now."""
    stored = json.loads((DATA / "plans.json").read_text())
    rows = build_plan(load_study(preset))
    text = json.dumps([[row[c] for c in stored["columns"]] for row in rows], sort_keys=True)  # type: ignore[literal-required]
    assert len(rows) == stored["plans"][preset]["trials"]
    assert hashlib.sha256(text.encode()).hexdigest() == stored["plans"][preset]["sha256"]


def test_a_folder_written_before_declared_testbeds_resumes_as_the_same_study() -> None:
    """The twin pilot's folder stores this study.toml (written before): it still loads, and equals the preset."""
    stored = (DATA / "twin-pilot.study.toml").read_text()
    assert resumed_study(stored, load_study("twin-pilot"), "pilot") == load_study("twin-pilot")


# --- a testbed declared in the study file ------------------------------------------------------------
POINT_MASS = "shaprl_ray.envs.point_mass:PointMassEnv"
PERTURBED_HOPPER = {
    "name": "hopper-perturbed",
    "Hopper": {"a": "Hopper-v5", "b": {"id": "Hopper-v5", "perturbed": {"friction": 0.5, "mass": 1.2}}},
}


def test_a_declared_testbed_brings_its_tasks_and_sides_and_survives_its_own_toml() -> None:
    study = parse_study({"testbed": PERTURBED_HOPPER, "algorithms": ["PPO"], "configs": 2, "seeds": 1})
    assert study.tasks == ("Hopper",) and study.directions == ("a2b", "b2a")
    assert study.testbed_name == "hopper-perturbed"
    b = study.declared_testbed.side("Hopper", "b")
    assert b == Side("Hopper-v5", {}, {"friction": 0.5, "mass": 1.2}) and b.digest() != Side("Hopper-v5").digest()
    assert parse_study(tomllib.loads(study.to_toml())) == study
    rows = build_plan(study)
    assert {(r["direction"], r["source_env"], r["target_env"]) for r in rows} == {
        ("a2b", "Hopper-v5", "Hopper-v5"),
        ("b2a", "Hopper-v5", "Hopper-v5"),
    }


@pytest.mark.parametrize(
    ("testbed", "message"),
    [
        ({"name": "twin", "Hopper": {"a": "Hopper-v5", "b": "Hopper-v5"}}, r"testbed.name: expected a new"),
        ({"name": "x", "Hopper": {"a": "Hopper-v5"}}, r"testbed.Hopper: expected a table with the two sides a and b"),
        (
            {"name": "x", "Hopper": {"a": "Hopper-v5", "b": {"id": "Hopper-v5", "perturbed": {"mass": 0}}}},
            r"testbed.Hopper.b.perturbed.mass: a scale must be a positive number, got 0",
        ),
        (
            {"name": "x", "Hopper": {"a": "Hopper-v5", "b": {"id": "Hopper-v5", "perturbed": {"frction": 0.5}}}},
            r"testbed.Hopper.b.perturbed.frction: no such physics parameter \(did you mean 'friction'\?\)",
        ),
        (
            {"name": "x", "Hopper": {"a": "Hopper-v5", "b": {"id": "Hopper-v5", "kwarg": {}}}},
            r"testbed.Hopper.b.kwarg: unknown key \(did you mean 'kwargs'\?\)",
        ),
    ],
)
def test_a_malformed_testbed_is_refused_in_one_line_naming_the_field(testbed: dict, message: str) -> None:
    with pytest.raises(StudyError, match=message) as caught:
        parse_study({"testbed": testbed})
    assert "\n" not in str(caught.value)


def test_a_declared_testbed_refuses_protocols_and_tasks_it_cannot_run() -> None:
    with pytest.raises(StudyError, match="tasks: unknown name 'Walker2d'; expected one of Hopper"):
        parse_study({"testbed": PERTURBED_HOPPER, "tasks": ["Hopper", "Walker2d"]})
    with pytest.raises(StudyError, match="directions: unknown name 'mj2pb'"):
        parse_study({"testbed": PERTURBED_HOPPER, "directions": ["mj2pb"]})
    with pytest.raises(StudyError, match=r"sensitivity\.enabled"):
        parse_study({"testbed": PERTURBED_HOPPER, "sensitivity": {"enabled": True}})


@pytest.mark.parametrize(
    ("a", "b", "message"),
    [
        (
            Side("Hopper-v5"),
            Side("Hoper-v5"),
            r"testbed.Hopper.b: Hoper-v5: not a registered gymnasium id .*close names: Hopper-v5",
        ),
        (
            Side("Hopper-v5"),
            Side("no_such_module:Env"),
            r"testbed.Hopper.b: no_such_module:Env: cannot import 'no_such_module'",
        ),
        (
            Side("Hopper-v5"),
            Side("Walker2d-v5"),
            r"testbed.Hopper: the observation_spaces differ: shape \(11,\) against \(17,\)",
        ),
        (
            Side(POINT_MASS),
            Side(POINT_MASS, {"integrator": "rk45"}),
            r"testbed.Hopper.b: .* cannot be made: unknown integrator 'rk45'",
        ),
        (
            Side("Hopper-v5"),
            Side(POINT_MASS, perturbed={"mass": 2.0}),
            r"testbed.Hopper.b: .*perturbed needs a MuJoCo environment",
        ),
        (
            Side("Swimmer-v5"),
            Side("Swimmer-v5", perturbed={"damping": 2.0}),  # its joints have no damping
            r"testbed.Hopper.b: .*has no damping to scale",
        ),
    ],
)
def test_before_training_each_side_is_made_and_the_spaces_compared(a: Side, b: Side, message: str) -> None:
    with pytest.raises(StudyError, match=message) as caught:
        check_testbed(Declared("x", {"Hopper": {"a": a, "b": b}}), ["Hopper"])
    assert "\n" not in str(caught.value)


def test_the_space_check_finds_the_papers_own_task_differences() -> None:
    """The built-in pybullet-gym testbed differs from MuJoCo's on purpose (so the check is not run
    there); the check sees it."""
    paper = builtin_testbed("pybullet-gym")
    with pytest.raises(StudyError, match=r"observation_spaces differ: dtype float64 against float32"):
        check_testbed(Declared("x", {"InvertedPendulum": paper.tasks["InvertedPendulum"]}), ["InvertedPendulum"])
    check_testbed(builtin_testbed("twin"), ["Hopper", "Reacher"])  # the twins match MuJoCo's spaces exactly


def test_an_entry_point_is_registered_under_its_own_name_and_both_integrators_match() -> None:
    check_testbed(
        Declared("x", {"PointMass": {"a": Side(POINT_MASS), "b": Side(POINT_MASS, {"integrator": "rk4"})}}),
        ["PointMass"],
    )
    assert resolve(POINT_MASS).id == POINT_MASS
    euler, rk4 = make_side(Side(POINT_MASS)), make_side(Side(POINT_MASS, {"integrator": "rk4"}))
    np.testing.assert_array_equal(euler.reset(seed=3)[0], rk4.reset(seed=3)[0])  # one start, seeded
    steps = [env.step(np.array([0.5, -0.5], dtype=np.float32))[0] for env in (euler, rk4)]
    assert not np.allclose(*steps)  # the same state and action, two integrators, two next states


# --- a perturbed MuJoCo side ------------------------------------------------------------------------
SCALES = {"mass": 1.2, "friction": 0.5, "gear": 0.8, "damping": 1.5, "gravity": 0.9, "timestep": 1.1}


def test_a_perturbed_side_scales_the_mujoco_model_at_every_reset_without_compounding() -> None:
    nominal = cast(Any, gym.make("Hopper-v5").unwrapped).model
    env = make_side(Side("Hopper-v5", perturbed=SCALES))
    model = cast(Any, env.unwrapped).model
    for _ in range(2):  # a second reset scales from the model's own values again
        env.reset(seed=0)
        np.testing.assert_allclose(model.body_mass, nominal.body_mass * 1.2)
        np.testing.assert_allclose(model.body_inertia, nominal.body_inertia * 1.2)
        np.testing.assert_allclose(model.geom_friction[:, 0], nominal.geom_friction[:, 0] * 0.5)
        np.testing.assert_allclose(model.geom_friction[:, 1:], nominal.geom_friction[:, 1:])
        np.testing.assert_allclose(model.actuator_gear[:, 0], nominal.actuator_gear[:, 0] * 0.8)
        np.testing.assert_allclose(model.dof_damping, nominal.dof_damping * 1.5)
        np.testing.assert_allclose(model.opt.gravity, nominal.opt.gravity * 0.9)
        assert model.opt.timestep == pytest.approx(nominal.opt.timestep * 1.1)
        np.testing.assert_allclose(model.body_subtreemass[0], nominal.body_subtreemass[0] * 1.2)  # mj_setConst
    assert env.unwrapped.dt == pytest.approx(gym.make("Hopper-v5").unwrapped.dt * 1.1)  # type: ignore[attr-defined]


def test_each_perturbation_changes_what_the_same_actions_do() -> None:
    def after(side: Side) -> np.ndarray:
        env = make_side(side)
        env.reset(seed=1)
        for _ in range(20):
            obs, *_ = env.step(np.full(3, 0.7, dtype=np.float32))
        return obs

    plain = after(Side("Hopper-v5"))
    np.testing.assert_array_equal(plain, after(Side("Hopper-v5")))
    for name, scale in SCALES.items():
        assert not np.allclose(plain, after(Side("Hopper-v5", perturbed={name: scale}))), name


def test_a_perturbed_twin_side_is_refused_but_the_sensitivity_parameters_stay_three() -> None:
    assert PHYSICS_PARAMETERS == ("mass", "friction", "gear")  # S(theta)'s partials: unchanged
    with pytest.raises(ValueError, match="unknown physics parameter 'gravity'"):
        envs.make_env("Hopper", "pybullet", physics={"gravity": 0.9})


# --- the two worked studies of docs/custom-testbeds.md, end to end at a tiny budget ---------------------
TINY = {
    "algorithms": ["PPO"],
    "configs": 4,  # the fast analysis's 3 folds need 3 configurations
    "seeds": 1,
    "train_steps": 256,
    "eval_episodes": 2,
    "checkpoints": [1.0],
    "directions": ["a2b"],
    "space": {"PPO": {"n_steps": [128]}},
}


def _sweep_worked(study_file: str, out: Path, **overrides: Any) -> tuple[Any, pd.DataFrame]:
    """The worked study ``docs/studies/<study_file>`` at the tiny budget, swept into ``out``: the
    study and its rows."""
    from shaprl_ray.store.results import read_results
    from shaprl_ray.training.sweep import RunOptions, sweep

    path = ROOT / "docs" / "studies" / study_file
    study = parse_study({**tomllib.loads(path.read_text()), **TINY, **overrides}, default_name=path.stem)
    outcome = sweep(study, out, RunOptions(progress="off"))
    assert outcome.ok == outcome.planned == 4
    return study, read_results(out)


def _assert_real_ids(study: Any, rows: pd.DataFrame, ids: tuple[str, str], testbed: str) -> None:
    declared = study.declared_testbed.tasks[study.tasks[0]]
    assert set(rows["testbed"]) == {testbed} and set(rows["direction"]) == {"a2b"}
    assert (set(rows["source_env"]), set(rows["target_env"])) == ({ids[0]}, {ids[1]})
    assert set(rows["source_env_digest"]) == {declared["a"].digest()}
    assert set(rows["target_env_digest"]) == {declared["b"].digest()} != {declared["a"].digest()}
    assert rows["gap"].notna().all() and rows["twin_version"].isna().all()


@pytest.mark.slow
def test_the_point_mass_study_sweeps_analyses_and_reports_with_its_real_ids(ray_local: Any, tmp_path: Path) -> None:
    from shaprl_ray.analysis.options import fast
    from shaprl_ray.analysis.pipeline import run_analysis
    from shaprl_ray.report.page import render_report

    study, rows = _sweep_worked("point-mass.toml", tmp_path / "out")
    _assert_real_ids(study, rows, (POINT_MASS, POINT_MASS), "point-mass-integrators")
    summary = run_analysis(tmp_path / "out", tmp_path / "analysis", fast())
    assert summary.study.tasks == list(study.tasks) and summary.study.versions["testbed"] == ["point-mass-integrators"]
    assert summary.testbeds is None  # one testbed: nothing side by side
    render_report(summary, tmp_path / "analysis")
    page = (tmp_path / "analysis" / "report.html").read_text()
    assert "point-mass-integrators (declared by the study" in page and "Testbeds side by side" not in page


@pytest.mark.slow
def test_perturbed_hopper_beside_the_twin_compares_a_parameter_change_with_an_engine_change(
    ray_local: Any, tmp_path: Path
) -> None:
    """docs/custom-testbeds.md's first study and its twin study: the same configurations and seeds
    train the same MuJoCo policies, and the report sets the two gaps side by side, paired."""
    from shaprl_ray.analysis.options import fast
    from shaprl_ray.analysis.pipeline import run_analysis
    from shaprl_ray.report.page import render_report

    study, perturbed = _sweep_worked("perturbed-hopper.toml", tmp_path / "perturbed")
    _assert_real_ids(study, perturbed, ("Hopper-v5", "Hopper-v5"), "hopper-friction-mass")
    _, twin = _sweep_worked("twin-hopper.toml", tmp_path / "twin", directions=["mj2pb"])
    assert set(twin["target_env"]) == {"shaprl/HopperPyBullet-v5"}
    hyperparameters = ["seed", "learning_rate", "gamma", "clip_range", "n_steps"]
    drawn = [rows[hyperparameters].sort_values("seed").to_numpy(dtype=float) for rows in (perturbed, twin)]
    np.testing.assert_array_equal(*drawn)  # the plan drew the twin's mj2pb configurations and seeds for a2b
    # `shaprl analyze runs/perturbed-hopper runs/twin-hopper --pool testbed`: two study folders read as one
    summary = run_analysis([tmp_path / "perturbed", tmp_path / "twin"], tmp_path / "analysis", fast(pool=("testbed",)))
    assert summary.space_source == "study.toml" and summary.dataset == f"{tmp_path}/perturbed, {tmp_path}/twin"
    side = summary.testbeds
    assert side is not None and side.target == "gap"
    changes = {(a.testbed, a.direction): a.change for a in side.arms}
    assert changes == {("hopper-friction-mass", "a2b"): "parameters", ("twin", "mj2pb"): "environment"}
    (pair,) = side.pairs
    assert (pair.arm_a, pair.arm_b, pair.n_pairs, pair.n_configs) == ("hopper-friction-mass a2b", "twin mj2pb", 4, 4)
    assert pair.same_training and pair.flips == 16 and pair.p_sign_flip is not None and pair.p_sign_flip >= 2 / 16
    assert pair.j_source_difference == pytest.approx(0.0, abs=1e-6)  # the very same policies
    gaps = {a.testbed: _value(a.mean) for a in side.arms}
    assert pair.difference == pytest.approx(gaps["hopper-friction-mass"] - gaps["twin"])
    assert _value(pair.ci_low) <= _value(pair.difference) <= _value(pair.ci_high)
    render_report(summary, tmp_path / "analysis")
    page = (tmp_path / "analysis" / "report.html").read_text()
    assert "Testbeds side by side" in page and 'id="testbed-pairs"' in page
    assert (tmp_path / "analysis" / "figures" / "testbeds.svg").exists()
    assert (tmp_path / "analysis" / "figures" / "testbed_arms.svg").exists()


def _value(number: float | None) -> float:
    """A summary's number that must have been measured."""
    assert number is not None
    return number


def _engine_and_parameters(shift: float) -> pd.DataFrame:
    """Twin rows (Hopper mj2pb: a change of engine) and the same configurations and seeds against
    perturbed Hopper (a2b: a change of parameters), whose gap is the twin's minus ``shift``."""
    from synthetic_results import synthetic_rows

    twin = pd.DataFrame(synthetic_rows(configs=8, seeds=2, algorithms=("PPO",), contexts=(("Hopper", "mj2pb"),)))
    perturbed = Side("Hopper-v5", perturbed={"friction": 0.5})
    noise = np.random.default_rng(1).normal(0, 1.0, len(twin))
    declared = twin.assign(
        testbed="hopper-friction",
        direction="a2b",
        config_id=twin["config_id"].str.replace("mj2pb", "a2b"),
        trial_id=twin["trial_id"].str.replace("mj2pb", "a2b"),
        target_env="Hopper-v5",
        target_env_digest=perturbed.digest(),
        source_env_digest=Side("Hopper-v5").digest(),
        gap=twin["gap"] - shift + noise,
    )
    return pd.concat([twin.assign(target_env="shaprl/HopperPyBullet-v5"), declared], ignore_index=True)


def test_an_engine_change_and_a_parameter_change_are_compared_on_the_same_policies(tmp_path: Path) -> None:
    from shaprl_ray.analysis.testbeds import TESTBEDS_FILE, compare_testbeds

    rows = _engine_and_parameters(shift=30.0)
    section = compare_testbeds(rows, rows["gap"], "gap", tmp_path, n_boot=500, permutations=99)
    assert section is not None
    arms = {(a.testbed, a.direction): a for a in section.arms}
    assert arms[("twin", "mj2pb")].change == "environment"  # twin rows written before digests: made from the id
    assert arms[("hopper-friction", "a2b")].change == "parameters"
    assert all(a.n_configs == 8 and _value(a.ci_low) < _value(a.mean) < _value(a.ci_high) for a in arms.values())
    (pair,) = section.pairs
    assert (pair.arm_a, pair.arm_b, pair.algorithm) == ("hopper-friction a2b", "twin mj2pb", "all")
    assert pair.n_pairs == 16 and pair.n_configs == 8 and pair.same_training and pair.j_source_difference == 0
    assert pair.difference == pytest.approx(-30.0, abs=1.0)
    assert _value(pair.ci_low) < -30 < _value(pair.ci_high) < 0
    assert pair.flips == 2**8 and pair.p_sign_flip == pytest.approx(2 / 2**8) and pair.p_holm == pair.p_sign_flip
    paired = pd.read_parquet(tmp_path / TESTBEDS_FILE)
    assert len(paired) == 16 and np.allclose(paired["difference"], paired["value_a"] - paired["value_b"])
    # No difference: the sign-flip p is no longer small, and the interval covers 0.
    same = _engine_and_parameters(shift=0.0)
    (null,) = compare_testbeds(same, same["gap"], "gap", tmp_path, n_boot=500, permutations=99).pairs  # type: ignore[union-attr]
    assert _value(null.p_sign_flip) > 0.05 and _value(null.ci_low) < 0 < _value(null.ci_high)
    assert compare_testbeds(rows[rows["testbed"] == "twin"], rows["gap"], "gap", tmp_path) is None


def test_rows_written_before_the_digests_still_read_and_pool_with_a_declared_testbeds(tmp_path: Path) -> None:
    """Today's schema added nullable digest columns: a file without them reads (null digests), and
    its rows pool with a declared testbed's rows when asked, with the testbed as a feature."""
    from synthetic_results import synthetic_rows

    from shaprl_ray.analysis.pooling import pool
    from shaprl_ray.analysis.surrogate import design_matrix, feature_set, forest_matrix
    from shaprl_ray.errors import DatasetError
    from shaprl_ray.store.results import read_results

    old = pd.DataFrame(synthetic_rows(configs=3, seeds=1))  # the columns the rows had before
    assert set(old["testbed"]) == {"twin"} and "source_env_digest" not in old
    declared = old.assign(testbed="hopper-friction-mass", direction="a2b", task="Hopper")
    (tmp_path / "d").mkdir()
    old.to_parquet(tmp_path / "d" / "old.parquet")
    both = pd.concat([read_results(tmp_path / "d" / "old.parquet"), declared], ignore_index=True)
    assert both["source_env_digest"].isna().all()
    with pytest.raises(DatasetError, match="testbed"):
        pool(both)
    pooled = pool(both, ["testbed"])
    features = feature_set(pooled)
    assert "testbed" in features.categorical and "direction" in features.categorical
    codes = forest_matrix(design_matrix(pooled, features), features)
    direction = codes[:, features.names.index("direction")]
    assert set(direction) == {0.0, 1.0, 2.0}  # mj2pb, pb2mj, then a2b after them: a code, not NaN


# --- algorithms beyond the paper's four ------------------------------------------------------------
TD3_SPACE = {
    "learning_rate": {"loguniform": [1e-4, 1e-2]},
    "gamma": {"uniform": [0.9, 0.999]},
    "tau": {"uniform": [0.001, 0.02]},
    "buffer_size": {"choice": [1000, 10000]},
}
TD3_STUDY = {
    "algorithms": ["TD3"],
    "tasks": ["InvertedPendulum"],
    "directions": ["mj2pb"],
    "configs": 4,  # its own scope's 3 folds train on at least 2 configurations
    "seeds": 1,
    "train_steps": 300,
    "eval_episodes": 2,
    "checkpoints": [1.0],
    "space": {"TD3": TD3_SPACE},
    "sb3": {"TD3": {"learning_starts": 100}},
}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"space": {}}, r"algorithms: TD3 has no declared space; add \[space\.TD3\]"),
        ({"algorithms": ["TD4"], "space": {}}, r"algorithms: TD4 .*is neither one of the paper's nor a class of"),
        (
            {"space": {"TD3": {"gamma": {"uniform": [0.9, 1.5]}}}},
            r"space.TD3.gamma: 1.5 lies outside what TD3 accepts, \(0, 1\]",
        ),
        ({"space": {"TD3": {"learning_rate": {"uniform": [0.0, 0.01]}}}}, r"space.TD3.learning_rate: 0.0 lies outside"),
        ({"space": {"TD3": {"buffer_size": {"choice": [1e4]}}}}, r"space.TD3.buffer_size: buffer_size is an integer"),
        (
            {"space": {"TD3": {"clip_range": {"uniform": [0.1, 0.2]}}}},
            r"space.TD3.clip_range: not a hyperparameter of TD3",
        ),
        ({"space": {"TD3": {"tau": [0.001, 0.02]}}}, r"space.TD3.tau: expected one of \{ loguniform"),
        (
            {"space": {"TD3": {"tau": {"uniform": [0.02, 0.001]}}}},
            r"space.TD3.tau: expected \[low, high\] with low < high",
        ),
        ({"backend": "sbx"}, r'algorithms: TD3 is trained by its own library\'s class; set backend = "sb3"'),
    ],
)
def test_an_algorithm_beyond_the_four_needs_a_declared_space_its_constructor_accepts(
    change: dict, message: str
) -> None:
    with pytest.raises(StudyError, match=message) as caught:
        parse_study({**TD3_STUDY, **change})
    assert "\n" not in str(caught.value)


def test_a_declared_algorithm_is_planned_from_its_space_and_built_with_its_class_defaults_elsewhere() -> None:
    import inspect

    import sb3_contrib
    import stable_baselines3

    from shaprl_ray.training.trial import build_agent
    from shaprl_ray.vocab import algorithm_class, class_defaults

    study = parse_study(TD3_STUDY)
    assert parse_study(tomllib.loads(study.to_toml())) == study
    rows = build_plan(study)
    assert rows == build_plan(study) and len(rows) == 4
    for row in rows:
        assert 1e-4 <= row["learning_rate"] <= 1e-2 and row["buffer_size"] in (1000, 10000)  # type: ignore[operator]
        assert row["clip_range"] is None and row["ent_coef"] is None
    signature = inspect.signature(stable_baselines3.TD3.__init__).parameters
    assert class_defaults("TD3") == {h: signature[h].default for h in class_defaults("TD3")}
    assert class_defaults("TD3")["tau"] == 0.005 and class_defaults("TQC")["ent_coef"] == "auto"
    assert algorithm_class("TQC") is sb3_contrib.TQC and algorithm_class("CrossQ") is sb3_contrib.CrossQ
    envs_made: list = []
    model: Any = build_agent({**rows[0], "testbed": "twin"}, study.sb3["TD3"], "cpu", envs_made)
    try:
        assert isinstance(model, stable_baselines3.TD3)
        assert (model.tau, model.gamma, model.buffer_size) == (rows[0]["tau"], rows[0]["gamma"], rows[0]["buffer_size"])
        assert model.learning_starts == 100 and model.policy_delay == signature["policy_delay"].default
    finally:
        for env in envs_made:
            env.close()


@pytest.mark.slow
def test_a_td3_study_trains_and_is_analysed_as_the_papers_four_are(tmp_path: Path) -> None:
    """Its rows enter the pooled analysis beside the paper's four, and TD3 gets its own scope over
    its declared hyperparameters: importance with nulls and p, tunability from its class's
    defaults, and the first screen's selections inside its declared space."""
    from synthetic_results import synthetic_rows

    from shaprl_ray.analysis.options import fast
    from shaprl_ray.analysis.pipeline import run_analysis
    from shaprl_ray.report.findings import findings
    from shaprl_ray.report.page import render_report
    from shaprl_ray.store.results import ResultStore
    from shaprl_ray.training.trial import run_trial
    from shaprl_ray.vocab import class_defaults

    study = parse_study(TD3_STUDY)
    plan = build_plan(study)
    rows = [row for plan_row in plan for row in run_trial(plan_row, sb3=study.sb3["TD3"])]
    assert [r["status"] for r in rows] == ["ok"] * 4, [r["error"] for r in rows]
    assert {r["algorithm"] for r in rows} == {"TD3"} and all(np.isfinite(r["gap"]) for r in rows)
    # The paper's four beside them (synthetic rows at the same budgets), as a study of five would have.
    four = synthetic_rows(configs=6, seeds=1)
    budgets = {k: four[0].get(k) for k in ("train_steps", "eval_episodes", "twin_version", "backend")}
    budgets["budget"] = budgets["train_steps"]
    store = ResultStore(tmp_path / "d")
    store.write_plan(study.to_toml(), plan)  # the folder's study.toml declares TD3's space
    store.write_rows([*four, *({**r, **budgets} for r in rows)], name="all")
    summary = run_analysis(tmp_path / "d", tmp_path / "a", fast(scopes=("pooled", "algorithm")))
    pooled = summary.surrogate("pooled")
    assert pooled is not None and pooled.n_rows == len(four) + 4
    assert "algorithm" in {entry.feature for entry in summary.rankings["pooled"]}
    assert summary.study.algorithms == ["PPO", "A2C", "DDPG", "SAC", "TD3"]

    declared = list(TD3_SPACE)
    td3 = summary.surrogate("TD3")
    assert td3 is not None and td3.scope_type == "algorithm" and td3.n_rows == 4 and td3.shap_method == "path_dependent"
    assert summary.space_source == "study.toml"
    assert {h: r.kind for h, r in summary.spaces["TD3"].items()} == {
        h: next(iter(cast(dict, v))) for h, v in TD3_SPACE.items()
    }
    ranking = {entry.feature: entry for entry in summary.rankings["TD3"]}
    assert set(ranking) == set(declared)  # its own hyperparameters, no other algorithm's
    for entry in ranking.values():
        assert entry.null_draws == 5 and entry.p_null is not None and 0 < entry.p_null <= 1
        assert entry.p_heldout is not None and entry.mean_abs_shap is not None
    assert summary.practice is not None
    defaults = {d.hyperparameter: d for d in summary.practice.defaults["TD3"]}
    assert set(defaults) == set(declared)
    assert defaults["tau"].sb3 == class_defaults("TD3")["tau"] == 0.005  # read from the class
    assert defaults["buffer_size"].treatment == "nearest"  # its 1,000,000 lies outside choice[1000, 10000]
    tunability = [t for t in summary.practice.tunability if t.algorithm == "TD3"]
    assert tunability and set(tunability[0].single) == set(tunability[0].shapley) == set(declared)
    screen = [s for s in summary.selections if s.scope == "TD3"]
    assert {s.goal for s in screen} >= {"best", "worst"}
    for selection in screen:
        assert set(selection.config) == set(declared) and selection.config["buffer_size"] in (1000, 10000)
        assert 1e-4 <= selection.config["learning_rate"] <= 1e-2
    render_report(summary, tmp_path / "a")  # the report presents TD3 as it does the paper's four
    assert (tmp_path / "a" / "figures" / "beeswarm_TD3.svg").exists()
    assert {f.question for f in findings(summary) if "TD3" in f.text} >= {"matters", "recommend"}
