"""``shaprl twins``: the datasheet's measurements at a smoke-test budget, and its command line."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from shaprl_ray import cli
from shaprl_ray.envs import datasheet, twins_report
from shaprl_ray.envs.twin import TWIN_VERSION
from shaprl_ray.errors import ShaprlError


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    cli._twins(parser)
    return parser.parse_args(list(argv))


@pytest.mark.slow
def test_fast_datasheet_writes_both_files(tmp_path: Path) -> None:
    assert twins_report.run(_args("--fast", "--tasks", "InvertedPendulum", "Hopper", "--out", str(tmp_path))) == 0
    sheet = json.loads((tmp_path / "twins_datasheet.json").read_text())
    assert sheet["twin_version"] == TWIN_VERSION
    hopper = sheet["tasks"]["Hopper"]
    assert hopper["free_motion_error"] < 1e-7
    assert set(hopper["divergence"]) == {"air", "contact"} and set(
        sheet["tasks"]["InvertedPendulum"]["divergence"]
    ) == {"air"}
    assert hopper["divergence"]["contact"]["20"]["qpos"] > 0.0  # two engines, not one run twice
    assert len(hopper["fall_time"]["mujoco"]) == datasheet.FAST.fall_seeds
    assert set(hopper["transfer"]) == {"mujoco", "pybullet"}
    mj = hopper["transfer"]["mujoco"]
    assert len(mj["mujoco"]["values"]) == len(mj["pybullet"]["values"]) == datasheet.FAST.transfer_seeds
    assert mj["gap"]["values"] == pytest.approx(
        [a - b for a, b in zip(mj["mujoco"]["values"], mj["pybullet"]["values"], strict=True)]
    )
    assert mj["gap"]["low"] <= mj["gap"]["mean"] <= mj["gap"]["high"]
    table = (tmp_path / "twins_datasheet.md").read_text()
    assert f"Twin version {TWIN_VERSION}" in table and "| Hopper |" in table and "MuJoCo → twin" in table


def test_a_transfer_cell_is_the_seeds_mean_and_its_t_interval() -> None:
    cell = datasheet.seed_interval([1.0, 2.0, 3.0])
    assert cell["mean"] == 2.0 and cell["high"] - 2.0 == pytest.approx(4.3027 / 3**0.5, rel=1e-4)
    assert datasheet.seed_interval([5.0])["low"] is None  # one seed has no interval
    old = {"mujoco": {"mujoco": 10.0, "pybullet": 4.0}, "pybullet": {"pybullet": 8.0, "mujoco": 2.0}}
    row = twins_report._interval(old["mujoco"]["mujoco"])
    assert row == "10.0 (one seed)"  # a sheet measured before seeds still renders


def test_bad_input_is_a_user_error_and_writes_nothing(tmp_path: Path) -> None:
    with pytest.raises(
        ShaprlError, match=r"unknown task 'hopper' \(did you mean 'Hopper'\?\); valid: InvertedPendulum"
    ):
        twins_report.run(_args("--tasks", "hopper", "--out", str(tmp_path)))
    with pytest.raises(ShaprlError, match="--ppo-steps must be positive, not 0"):
        twins_report.run(_args("--ppo-steps", "0", "--out", str(tmp_path)))
    assert not list(tmp_path.iterdir())
    # Through the command line: one line on stderr, exit status 2, no traceback.
    argv = [sys.executable, "-m", "shaprl_ray", "twins", "--tasks", "Ant", "--out", str(tmp_path)]
    done = subprocess.run(argv, capture_output=True, text=True, check=False)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().startswith("shaprl twins: error: unknown task 'Ant'") and "Traceback" not in done.stderr
    assert not list(tmp_path.iterdir())


@pytest.mark.slow
def test_merge_measures_the_tasks_asked_and_keeps_the_others(tmp_path: Path) -> None:
    out = str(tmp_path)
    assert twins_report.run(_args("--fast", "--tasks", "InvertedPendulum", "--out", out)) == 0
    first = json.loads((tmp_path / "twins_datasheet.json").read_text())
    assert twins_report.run(_args("--fast", "--merge", "--tasks", "Hopper", "--out", out)) == 0
    merged = json.loads((tmp_path / "twins_datasheet.json").read_text())
    assert list(merged["tasks"]) == ["InvertedPendulum", "Hopper"]  # in the vocabulary's order
    assert merged["tasks"]["InvertedPendulum"] == first["tasks"]["InvertedPendulum"]  # kept, not measured again
    assert merged["seconds"] == pytest.approx(sum(t["seconds"] for t in merged["tasks"].values()), abs=0.2)
    assert "| Hopper |" in (tmp_path / "twins_datasheet.md").read_text()


def test_merge_refuses_a_sheet_measured_otherwise_before_measuring(tmp_path: Path) -> None:
    with pytest.raises(ShaprlError, match=r"--merge: .* is missing or measured another"):
        twins_report.run(_args("--fast", "--merge", "--out", str(tmp_path)))
    sheet = {"twin_version": TWIN_VERSION, "budget": datasheet.FAST.__dict__, "seed": 0, "versions": {}, "tasks": {}}
    (tmp_path / "twins_datasheet.json").write_text(json.dumps(sheet))
    for argv in (["--ppo-steps", "1000"], ["--fast", "--seed", "1"]):  # another budget, another seed
        with pytest.raises(ShaprlError, match="measured another twin version, budget, seed or libraries"):
            twins_report.run(_args(*argv, "--merge", "--out", str(tmp_path)))
    assert [p.name for p in tmp_path.iterdir()] == ["twins_datasheet.json"]


def test_a_task_without_a_floor_or_an_end_is_measured_in_its_own_regimes() -> None:
    """Reacher never touches anything and never ends: "air" states only, no fall time, its two arm joints."""
    sheet = datasheet.task_datasheet("Reacher", datasheet.FAST, ppo=False)
    assert set(sheet["divergence"]) == {"air"} and sheet["fall_time"] == {"mujoco": None, "pybullet": None}
    assert sheet["free_motion_error"] < 1e-7 and len(sheet["peak_velocity"]["pybullet"]["per_joint_max"]) == 2
    assert 0.0 < sheet["divergence"]["air"]["1"]["qpos"] < sheet["mujoco_other_integrator"]["air"]["1"]["qpos"]


def test_divergence_is_zero_between_identical_engines_and_not_otherwise() -> None:
    states = datasheet.start_states("Hopper", 2)
    twin = {regime: datasheet.rollouts("Hopper", s) for regime, s in states.items()}
    again = {regime: datasheet.rollouts("Hopper", s) for regime, s in states.items()}
    assert all(
        v == 0.0
        for regime in states
        for h in datasheet.compare(twin[regime], again[regime]).values()
        for v in h.values()
    )
    mujoco = datasheet.rollouts("Hopper", states["contact"], "mujoco")
    assert datasheet.compare(mujoco, twin["contact"])["20"]["qpos"] > 1e-3


@pytest.mark.slow
def test_a_sheet_measured_by_two_workers_is_the_sheet_one_process_measures(tmp_path: Path) -> None:
    one, two = tmp_path / "one", tmp_path / "two"
    for out, workers in ((one, "1"), (two, "2")):
        assert (
            twins_report.run(_args("--fast", "--tasks", "InvertedPendulum", "--workers", workers, "--out", str(out)))
            == 0
        )

    def without_timing(folder: Path) -> dict:
        sheet = json.loads((folder / "twins_datasheet.json").read_text())
        for task in sheet["tasks"].values():
            assert task.pop("seconds") > 0
        return {k: v for k, v in sheet.items() if k != "seconds"}

    parallel = without_timing(two)
    assert parallel == without_timing(one)  # every job seeded by itself: the same measurements
    cell = parallel["tasks"]["InvertedPendulum"]["transfer"]["pybullet"]
    assert len(cell["mujoco"]["values"]) == datasheet.FAST.transfer_seeds
    with pytest.raises(ShaprlError, match="--workers must be positive, not 0"):
        twins_report.run(_args("--fast", "--workers", "0", "--out", str(tmp_path / "none")))
    assert not (tmp_path / "none").exists()
