"""Watching training as it runs: a study's ``[tracking]`` (:class:`~shaprl_ray.study.study.TrackingOptions`).

- **TensorBoard**: each trial's SB3 logger (losses, episode returns, frames per second, at SB3's
  own intervals) writes TensorBoard events to ``<out>/tracking/tensorboard/<trial_id>/``.
- **MLflow, W&B**: Ray Tune's own logger callbacks on the driver, a run per trial with its
  configuration (the plan row) and its result (status, gap, wall time); MLflow's store is
  ``<out>/tracking/mlruns``.

All of it is off by default and changes nothing a trial computes. Where these logs go must be a
file system the nodes see: an ``s3://`` study folder takes none of them.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

from stable_baselines3.common import logger as sb3_logger

from shaprl_ray.errors import StudyError
from shaprl_ray.study.study import TrackingOptions

TRACKING_DIR = "tracking"
TENSORBOARD_DIR = f"{TRACKING_DIR}/tensorboard"
MLFLOW_DIR = f"{TRACKING_DIR}/mlruns"


class _TensorBoardXOutput(sb3_logger.TensorBoardOutputFormat):
    """SB3's TensorBoard output through tensorboardX's ``SummaryWriter``, the same API, which Ray
    Tune depends on: torch's own writer needs the ``tensorboard`` package, which is no dependency."""

    def __init__(self, folder: str) -> None:
        from tensorboardX import SummaryWriter

        self.writer = SummaryWriter(logdir=folder)
        self._is_closed = False


def tensorboard_logger(folder: str | Path) -> sb3_logger.Logger:
    """An SB3 logger writing TensorBoard events into ``folder`` (``model.set_logger`` takes it)."""
    folder = str(folder)
    Path(folder).mkdir(parents=True, exist_ok=True)
    output = sb3_logger.TensorBoardOutputFormat if sb3_logger.SummaryWriter is not None else _TensorBoardXOutput
    return sb3_logger.Logger(folder, [output(folder)])


def check_tracking(tracking: TrackingOptions, local: bool) -> None:
    """Refuse, in one line, a tracking its libraries or the study folder cannot serve."""
    wanted = tracking.tensorboard or tracking.mlflow
    if wanted and not local:
        raise StudyError(
            "tracking: TensorBoard and MLflow logs go under the study folder; use an --out on a file system"
        )
    for on, module, key in ((tracking.mlflow, "mlflow", "mlflow"), (tracking.wandb_project, "wandb", "wandb_project")):
        if on and importlib.util.find_spec(module) is None:
            raise StudyError(f"tracking.{key}: needs {module} on the driver (pip install {module})")


def tune_callbacks(tracking: TrackingOptions | None, out: str, study: str) -> list[Any]:
    """Ray Tune's logger callbacks that ``tracking`` asks for, writing under the local study folder ``out``."""
    callbacks: list[Any] = []
    if tracking is None:
        return callbacks
    if tracking.mlflow:
        from ray.air.integrations.mlflow import MLflowLoggerCallback

        uri = (Path(out) / MLFLOW_DIR).resolve().as_uri()
        callbacks.append(MLflowLoggerCallback(tracking_uri=uri, experiment_name=study, save_artifact=False))
    if tracking.wandb_project:
        from ray.air.integrations.wandb import WandbLoggerCallback

        callbacks.append(WandbLoggerCallback(project=tracking.wandb_project, group=study))
    return callbacks
