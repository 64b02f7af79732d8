"""``shaprl watch``: film a saved policy in MuJoCo, in its PyBullet twin, or in both side by side.

RL Zoo's ``enjoy`` for this project: the policy acts deterministically from the same reset seed
in each engine, and the frames go to a video file without a display:

- MuJoCo draws through :class:`mujoco.Renderer`, which needs an offscreen OpenGL context:
  ``MUJOCO_GL=egl`` (the default set here; Debian's ``libegl1`` and ``libgl1-mesa-dri`` give a
  software one) or ``MUJOCO_GL=osmesa`` (``libosmesa6``).
- The twin draws with PyBullet's software TinyRenderer (``render_mode="rgb_array"``), no OpenGL.

Both engines use one camera (:func:`shaprl_ray.envs.twin.default_camera`: gymnasium's view of
the task, following the robot), so a difference between the halves of a frame is the policy's
behaviour in the other physics. The engines step in lockstep and the frames stream to the file,
about 30 per second of simulated time, as MP4 (H.264 through imageio-ffmpeg) or, for a ``.gif``
name, as a GIF (Pillow, which holds every frame in memory: keep it small). A model is loaded only through the guard of
:func:`shaprl_ray.training.policy_sensitivity.load_model`: an SB3 zip is a pickle.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from shaprl_ray.errors import ShaprlError

# MuJoCo picks its OpenGL backend when it is first imported, so before anything here imports it:
# offscreen EGL unless the user chose another (osmesa; glfw needs a display).
os.environ.setdefault("MUJOCO_GL", "egl")

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm

#: Frames kept per second of simulated time (fewer where the task's control rate is lower).
TARGET_FPS = 30
VIDEO_SUFFIXES = (".mp4", ".gif")


@dataclass(frozen=True)
class Episode:
    """What one engine's episode did."""

    engine: str
    seed: int
    """Its reset seed."""
    ret: float
    """Undiscounted return."""
    steps: int
    """Environment steps until termination, truncation or the step cap."""


@dataclass(frozen=True)
class Video:
    """A written video: where, how many frames, their size and rate, and the episodes it shows."""

    path: Path
    frames: int
    width: int
    height: int
    fps: float
    episodes: list[Episode]


def best_row(study_dir: str | Path, best: str) -> dict[str, Any]:
    """The row of the study in ``study_dir`` whose saved policy is best by ``best``: ``COLUMN`` (its
    highest value, as for ``j_target``) or ``COLUMN:min`` (its lowest, as for ``gap``), over the
    trials that finished (``status`` ok) and saved a model; a tie goes to the first trial id.

    Its ``model_path`` is resolved against the study folder, where rows record it relative to
    (so that a copied folder still works), not against the working directory."""
    import pandas as pd

    from shaprl_ray.store.results import ResultStore, read_results
    from shaprl_ray.store.schema import COLUMN_NAMES

    column, _, direction = best.partition(":")
    if direction not in ("", "min", "max"):
        raise ShaprlError(f"--best {best}: expected COLUMN, COLUMN:max or COLUMN:min")
    frame = read_results(study_dir)
    if column not in COLUMN_NAMES or not pd.api.types.is_numeric_dtype(frame[column]):
        numeric = [c for c in frame.columns if pd.api.types.is_numeric_dtype(frame[c])]
        raise ShaprlError(f"--best {column}: not a numeric column of the dataset; e.g. {', '.join(numeric[:12])}")
    saved = frame[(frame["status"] == "ok") & frame["model_path"].notna() & frame[column].notna()]
    if saved.empty:
        raise ShaprlError(f"{study_dir}: no finished trial with a saved model and a {column} (save_models = true?)")
    ranked = saved.sort_values([column, "trial_id"], ascending=[direction == "min", True], kind="stable")
    row = dict(ranked.iloc[0].to_dict())
    row["model_path"] = ResultStore(study_dir).model_location(str(row["model_path"]))
    return row


def frame_stride(control_fps: float) -> int:
    """Keep every n-th environment step's frame so the video runs at about :data:`TARGET_FPS`."""
    return max(1, round(control_fps / TARGET_FPS))


class _MujocoCamera:
    """Renders a gymnasium MuJoCo env with the twin's camera (gymnasium's own camera does not follow)."""

    def __init__(self, env: Any, task: str, width: int, height: int) -> None:
        import mujoco

        from shaprl_ray.envs.twin import default_camera

        self.model, self.data = env.unwrapped.model, env.unwrapped.data
        self.spec = default_camera(task, self.model)
        try:
            self.renderer = mujoco.Renderer(self.model, height, width)
        except Exception as exc:  # MuJoCo raises a bare Exception or FatalError without a GL context
            gl = os.environ.get("MUJOCO_GL", "")
            raise ShaprlError(
                f"MuJoCo cannot render offscreen (MUJOCO_GL={gl}): {' '.join(str(exc).split())}; install "
                "libegl1 and libgl1-mesa-dri (MUJOCO_GL=egl) or libosmesa6 (MUJOCO_GL=osmesa)"
            ) from None
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self.camera.distance, self.camera.azimuth = self.spec.distance, self.spec.azimuth
        self.camera.elevation = self.spec.elevation

    def __call__(self) -> np.ndarray:
        self.camera.lookat[:] = self.data.subtree_com[self.spec.track_body]
        self.renderer.update_scene(self.data, camera=self.camera)
        return np.asarray(self.renderer.render())

    def close(self) -> None:
        self.renderer.close()


class _Player:
    """One engine's episode, stepped by the caller; once it ends, its last frame stays on screen."""

    def __init__(self, model: BaseAlgorithm, task: str, engine: str, seed: int, width: int, height: int) -> None:
        from shaprl_ray.envs import base_env, make_env

        self.model, self.engine, self.seed = model, engine, seed
        self.camera: _MujocoCamera | None = None
        self._render: Callable[[], np.ndarray]
        if engine == "mujoco":
            self.env = make_env(task, engine)
            self.camera = _MujocoCamera(self.env, task, width, height)
            self._render = self.camera
        else:
            self.env = make_env(task, engine, render_mode="rgb_array", width=width, height=height)
            self._render = base_env(self.env).render
        self.dt = float(base_env(self.env).dt)
        self.obs, _ = self.env.reset(seed=seed)
        self.ret, self.steps, self.done = 0.0, 0, False
        self.last = self._render()

    def step(self) -> None:
        if self.done:
            return
        action, _ = self.model.predict(self.obs, deterministic=True)
        self.obs, reward, terminated, truncated, _ = self.env.step(action)
        self.ret, self.steps = self.ret + float(reward), self.steps + 1
        if terminated or truncated:
            self.done = True
            self.last = self._render()  # the final state, held while the other engine plays on

    def frame(self) -> np.ndarray:
        if not self.done:
            self.last = self._render()
        return self.last

    def episode(self) -> Episode:
        return Episode(self.engine, self.seed, self.ret, self.steps)

    def close(self) -> None:
        if self.camera is not None:
            self.camera.close()
        self.env.close()


def film(
    model: BaseAlgorithm,
    task: str,
    engines: list[str],
    seeds: list[int],
    max_steps: int,
    width: int,
    height: int,
    played: list[Episode],
) -> Iterator[np.ndarray]:
    """Frames of one episode per seed, the engines stepped in lockstep and drawn left to right.

    Each finished episode is appended to ``played``. A frame is kept every :func:`frame_stride`
    steps, and at the step where the last engine's episode ends.
    """
    for seed in seeds:
        players = [_Player(model, task, engine, seed, width, height) for engine in engines]
        try:
            stride = frame_stride(1.0 / players[0].dt)
            yield np.concatenate([p.last for p in players], axis=1)
            step = 0
            while step < max_steps and not all(p.done for p in players):
                step += 1
                for p in players:
                    p.step()
                if step % stride == 0 or all(p.done for p in players):
                    yield np.concatenate([p.frame() for p in players], axis=1)
            played += [p.episode() for p in players]
        finally:
            for p in players:
                p.close()


def write_video(frames: Iterator[np.ndarray], path: Path, fps: float) -> int:
    """Write ``frames`` to ``path`` (MP4 or GIF by its suffix) atomically; return how many were written."""
    import imageio.v2 as imageio

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")  # beside it, so the rename is atomic
    count = 0
    try:
        if path.suffix == ".gif":
            kept: list[Any] = list(frames)
            imageio.mimwrite(tmp, kept, format="GIF", duration=1000.0 / fps, loop=0)  # Pillow: ms per frame
            count = len(kept)
        else:
            # H.264 in yuv420p plays in every browser; imageio pads a frame to 16-pixel blocks.
            writer: Any = imageio.get_writer(tmp, format="FFMPEG", fps=fps, codec="libx264", pixelformat="yuv420p")
            with writer as w:
                for frame in frames:
                    w.append_data(frame)
                    count += 1
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return count


def watch(
    model: BaseAlgorithm,
    task: str,
    engines: list[str],
    out: str | os.PathLike,
    *,
    episodes: int = 1,
    seed: int = 0,
    max_steps: int = 1000,
    width: int = 480,
    height: int = 480,
) -> Video:
    """Film ``episodes`` of ``model`` in each of ``engines`` (one, or both side by side) into ``out``.

    :param engines: ``["mujoco"]``, ``["pybullet"]`` or both (drawn left to right).
    :param seed: reset seed of the first episode; episode i starts from ``seed + i`` in every engine.
    :param max_steps: cap on the steps of an episode (the task's own time limit may end it first).
    :param width: width of one engine's frame, pixels.
    :param height: height of a frame, pixels.
    """
    from shaprl_ray.envs.task import mujoco_model
    from shaprl_ray.tasks import get_task

    path = Path(out)
    if path.suffix not in VIDEO_SUFFIXES:
        raise ShaprlError(f"{path}: a video name ends in {' or '.join(VIDEO_SUFFIXES)}")
    if episodes < 1 or max_steps < 1 or width < 16 or height < 16:
        raise ShaprlError("--episodes and --max-steps must be at least 1, --width and --height at least 16 pixels")
    control_fps = 1.0 / (mujoco_model(task).opt.timestep * get_task(task).frame_skip)
    fps = control_fps / frame_stride(control_fps)
    played: list[Episode] = []
    frames = film(model, task, engines, [seed + i for i in range(episodes)], max_steps, width, height, played)
    count = write_video(frames, path, fps)
    return Video(path, count, width * len(engines), height, fps, played)


def describe(video: Video) -> str:
    """What ``shaprl watch`` prints: each episode's return and length, then the file."""
    lines = [f"{e.engine}: return {e.ret:.1f} in {e.steps} steps" for e in video.episodes]
    seconds = video.frames / video.fps
    lines.append(
        f"wrote {video.path} ({video.frames} frames, {video.width}x{video.height}, "
        f"{video.fps:g} fps, {math.floor(seconds * 10) / 10:g} s)"
    )
    return "\n".join(lines)
