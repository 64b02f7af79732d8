"""Study files, presets and the plan they produce; bad files end in one line and exit status 2."""

import subprocess
import sys
import tomllib
from dataclasses import fields
from pathlib import Path

import pandas as pd
import pytest

from shaprl_ray import cli
from shaprl_ray.errors import StudyError
from shaprl_ray.store.results import PLAN_FILE, STUDY_FILE, ResultStore
from shaprl_ray.study.plan import build_plan
from shaprl_ray.study.study import EXAMPLE_STUDY, Resources, Study, load_study, parse_study
from shaprl_ray.vocab import ALGORITHMS, DIRECTIONS, HYPERPARAMETERS, PAPER_TASKS, applicable


def test_paper_preset_is_the_papers_study():
    paper = load_study("paper")
    assert (paper.algorithms, paper.tasks, paper.directions) == (ALGORITHMS, PAPER_TASKS, tuple(DIRECTIONS))
    assert (paper.configs, paper.seeds, paper.train_steps, paper.eval_episodes) == (100, 3, 100_000, 10)
    assert paper.n_trials == 9600 and paper.space == {} and paper.sb3 == {}
    assert paper.resources == Resources(cpu=1, gpu=0)


@pytest.mark.parametrize("preset", ["small", "smoke"])
def test_small_presets_cover_the_whole_grid(preset):
    study = load_study(preset)
    assert (study.algorithms, study.tasks, study.directions) == (ALGORITHMS, PAPER_TASKS, tuple(DIRECTIONS))
    assert study.train_steps < 100_000 and study.name == preset
    if preset == "smoke":
        assert study.n_trials == 32 and study.train_steps <= 500


def test_a_file_starts_from_a_preset_and_omitted_keys_take_paper_values(write_study):
    path = write_study("mine.toml", preset="smoke", tasks=["Hopper"], sb3={"DDPG": {"action_noise_std": 0.1}})
    study = load_study(path)
    assert study.name == "mine" and study.tasks == ("Hopper",)
    assert study.train_steps == load_study("smoke").train_steps  # from the preset
    assert study.space == {"PPO": {"n_steps": [128]}}  # the preset's table survives a merge
    assert study.retries == load_study("paper").retries  # from paper, through the preset
    plain = load_study(write_study("plain.toml", configs=2))
    assert plain.train_steps == 100_000 and plain.algorithms == ALGORITHMS and plain.configs == 2


def test_yaml_and_toml_give_the_same_study(tmp_path, write_study):
    toml = load_study(write_study("s.toml", preset="smoke", seeds=2, resources={"cpu": 2}))
    (tmp_path / "s.yaml").write_text("preset: smoke\nseeds: 2\nresources:\n  cpu: 2\n")
    assert load_study(tmp_path / "s.yaml") == toml
    assert toml.resources == Resources(cpu=2, gpu=0)


def test_resolved_study_round_trips_through_toml():
    study = parse_study(
        {"preset": "smoke", "sb3": {"PPO": {"batch_size": 32, "policy_kwargs": {"net_arch": [32, 32]}}}}
    )
    import tomllib

    assert parse_study(tomllib.loads(study.to_toml()), default_name="other") == study


@pytest.mark.parametrize(
    "keys, field",
    [
        ({"algorithms": ["PPO", "TD3"]}, "algorithms: TD3 has no declared space"),
        ({"tasks": ["Ant"]}, "tasks: unknown name 'Ant'"),
        ({"directions": ["mj2mj"]}, "directions: unknown name 'mj2mj'"),
        ({"space": {"PPO": {"learning_rate": [1e-5, 1e-3]}}}, "space.PPO.learning_rate"),
        ({"space": {"SAC": {"clip_range": 0.2}}}, "space.SAC.clip_range"),
        ({"space": {"DDPG": {"buffer_size": [1234]}}}, "space.DDPG.buffer_size"),
        ({"train_steps": -100}, "train_steps: must be at least 1"),
        ({"eval_episodes": 0}, "eval_episodes: must be at least 1"),
        ({"configs": "ten"}, "configs: expected an integer, got str"),
        ({"seeds": 1.5}, "seeds: expected an integer, got float"),
        ({"save_models": "yes"}, "save_models: expected true or false"),
        ({"resources": {"cpu": -1}}, "resources.cpu"),
        ({"resources": {"tpu": 1}}, "resources.tpu: unknown key"),
        ({"epochs": 3}, "epochs: unknown key"),
        ({"sb3": {"PPO": {"n_steps": 64}}}, "sb3.PPO.n_steps: a Table 1 hyperparameter"),
        ({"sb3": {"PPO": {"seed": 1}}}, "sb3.PPO.seed"),
        ({"sb3": {"PPO": {"warp_factor": 9}}}, "sb3.PPO.warp_factor: not an argument"),
        ({"preset": "huge"}, "preset: unknown preset 'huge'"),
        ({"sensitivity": {"delta": 1.5}}, "sensitivity.delta"),
        ({"sensitivity": {"enabled": 1}}, "sensitivity.enabled: expected true or false"),
        ({"sensitivity": {"episodes": 1}}, "sensitivity.episodes: must be at least 2"),
        ({"sensitivity": {"epsilon": 0.1}}, "sensitivity.epsilon: unknown key"),
    ],
)
def test_bad_study_files_name_the_field_exit_2_and_write_nothing(tmp_path, write_study, capsys, keys, field):
    path = write_study("bad.toml", **keys)
    out = tmp_path / "out"
    assert cli.main(["sweep", "--study", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and field in err and err.startswith("shaprl sweep: error: bad.toml: ")
    assert not out.exists()


def test_unparsable_file_and_unknown_study_exit_2_from_the_real_command(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text("configs = [1,\n")
    for study in (str(bad), "no-such-study"):
        proc = subprocess.run(
            [sys.executable, "-m", "shaprl_ray", "sweep", "--study", study, "--out", str(tmp_path / "o")],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
        assert ("broken.toml: cannot parse" in proc.stderr) or ("no such file and no preset" in proc.stderr)
    assert not (tmp_path / "o").exists()


# --- the plan -----------------------------------------------------------------------------------
def test_plan_has_one_row_per_trial_with_table1_values_and_nulls_elsewhere():
    study = parse_study({"configs": 3, "seeds": 2, "train_steps": 100})
    rows = build_plan(study)
    assert len(rows) == study.n_trials == 4 * 4 * 2 * 3 * 2
    assert len({r["trial_id"] for r in rows}) == len(rows)
    frame = pd.DataFrame(rows)
    assert frame.groupby("config_id").size().eq(2).all()
    for row in rows:
        for name in HYPERPARAMETERS:
            assert (row[name] is not None) == (name in applicable(row["algorithm"]))
    assert frame.groupby("config_id")["learning_rate"].nunique().eq(1).all()  # seeds share the config
    assert frame.groupby("config_id")["seed"].nunique().eq(2).all()  # but not the seed
    mj2pb = frame[frame.direction == "mj2pb"].iloc[0]
    assert mj2pb.source_env == "InvertedPendulum-v5" and "PyBullet" in mj2pb.target_env


def test_plan_is_deterministic_given_the_study_seed():
    study = parse_study({"configs": 2, "algorithms": ["PPO", "SAC"]})
    assert build_plan(study) == build_plan(study)
    other = build_plan(parse_study({"configs": 2, "algorithms": ["PPO", "SAC"], "seed": 1}))
    assert [r["learning_rate"] for r in other] != [r["learning_rate"] for r in build_plan(study)]
    # a (algorithm, task, direction) cell is drawn from its own stream: dropping others keeps it
    hopper = build_plan(parse_study({"configs": 2, "algorithms": ["SAC"], "tasks": ["Hopper"]}))
    full = {r["trial_id"]: r for r in build_plan(study)}
    assert all(full[r["trial_id"]] == r for r in hopper)


def test_plan_is_written_next_to_the_results_and_guards_the_folder(tmp_path):
    study = load_study("smoke")
    rows = build_plan(study)
    ResultStore(tmp_path).write_plan(study.to_toml(), rows)
    assert (tmp_path / PLAN_FILE).is_file() and load_study(tmp_path / STUDY_FILE) == study
    assert ResultStore(tmp_path).read_plan()["trial_id"].tolist() == [r["trial_id"] for r in rows]
    ResultStore(tmp_path).write_plan(study.to_toml(), rows)  # same study again: fine (this is a resume)
    other = parse_study({"preset": "smoke", "seed": 7})
    with pytest.raises(StudyError, match="different study"):
        ResultStore(tmp_path).write_plan(other.to_toml(), build_plan(other))


def test_the_example_study_is_a_valid_study_with_every_key():
    # docs/studies.md renders this file; a key a study gains must be shown (and explained) there.
    study = load_study(Path(str(EXAMPLE_STUDY)))
    assert study.name == "my-study" and study.algorithms == ("PPO", "SAC") and study.sb3["DDPG"]["batch_size"] == 256
    written = set(tomllib.loads(EXAMPLE_STUDY.read_text()))
    assert written == {f.name for f in fields(Study)} | {"preset"}
