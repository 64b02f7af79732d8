"""A study's ``[tracking]``: TensorBoard events per trial from a real sweep, and the refusals."""

from __future__ import annotations

import importlib.util
import struct
from pathlib import Path

import pytest

from shaprl_ray.errors import StudyError
from shaprl_ray.study.study import TrackingOptions, parse_study
from shaprl_ray.training.tracking import TENSORBOARD_DIR, check_tracking, tensorboard_logger


def scalar_tags(folder: Path) -> set[str]:
    """The scalar tags of every TensorBoard event file under ``folder`` (TFRecords of ``Event`` protos)."""
    from tensorboardX.proto.event_pb2 import Event

    tags = set()
    for path in folder.rglob("events.out.tfevents.*"):
        data, at = path.read_bytes(), 0
        while at < len(data):
            (length,) = struct.unpack("<Q", data[at : at + 8])
            event = Event.FromString(data[at + 12 : at + 12 + length])  # past the length and its CRC
            tags |= {value.tag for value in event.summary.value}
            at += 12 + length + 4  # the record and its CRC
    return tags


def test_tracking_is_off_by_default_and_checked() -> None:
    assert parse_study({"preset": "smoke"}).tracking == TrackingOptions()
    assert parse_study({"tracking": {"tensorboard": True}}).tracking.tensorboard
    for bad, message in (
        ({"tensorboard": "yes"}, "tracking.tensorboard: expected true or false"),
        ({"tensorbord": True}, "tracking.tensorbord: unknown key"),
        ({"wandb_project": 3}, "tracking.wandb_project"),
    ):
        with pytest.raises(StudyError, match=message):
            parse_study({"tracking": bad})
    with pytest.raises(StudyError, match="--out on a file system"):
        check_tracking(TrackingOptions(tensorboard=True), local=False)
    check_tracking(TrackingOptions(), local=False)  # nothing asked, nothing refused
    for module, options in (("mlflow", TrackingOptions(mlflow=True)), ("wandb", TrackingOptions(wandb_project="p"))):
        if importlib.util.find_spec(module) is None:  # where it is installed, the callback is made instead
            with pytest.raises(StudyError, match=f"needs {module} on the driver"):
                check_tracking(options, local=True)


def test_the_logger_writes_scalars_sb3_records(tmp_path: Path) -> None:
    logger = tensorboard_logger(tmp_path / "t")
    logger.record("rollout/ep_rew_mean", 12.5)
    logger.dump(step=64)
    logger.close()
    assert scalar_tags(tmp_path / "t") == {"rollout/ep_rew_mean"}


@pytest.mark.slow
def test_a_tiny_sweep_with_tensorboard_writes_each_trials_events(ray_local, tmp_path: Path) -> None:
    from shaprl_ray.training.sweep import RunOptions, sweep

    study = parse_study(
        {
            "preset": "smoke",
            "algorithms": ["PPO", "A2C"],
            "tasks": ["InvertedPendulum"],
            "directions": ["mj2pb"],
            "checkpoints": [1.0],
            "tracking": {"tensorboard": True},
        }
    )
    summary = sweep(study, tmp_path, RunOptions(progress="off"))
    assert summary.ok == summary.planned == 2
    runs = sorted(p.name for p in (tmp_path / TENSORBOARD_DIR).iterdir())
    assert len(runs) == 2 and all(run.startswith(("PPO-", "A2C-")) for run in runs)  # one folder per trial
    for run in runs:  # SB3's own records: its losses, and PPO's log of every rollout
        tags = scalar_tags(tmp_path / TENSORBOARD_DIR / run)
        assert "train/value_loss" in tags and any(t.startswith("train/policy") for t in tags), (run, tags)
        assert "time/fps" in tags or not run.startswith("PPO"), (run, tags)
