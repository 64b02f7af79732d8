"""``shaprl watch`` films a saved policy offscreen in both engines, and loads only models it may."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import imageio.v2 as imageio
import numpy as np
import pytest

import shaprl_ray.envs as envs
from shaprl_ray.envs.twin import default_camera
from shaprl_ray.watch import frame_stride

WIDTH, HEIGHT, STEPS = 64, 48, 12


def _watch(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    # A fresh process: MuJoCo chooses its OpenGL backend when it is first imported.
    return subprocess.run(
        [sys.executable, "-m", "shaprl_ray", "watch", *args], cwd=cwd, capture_output=True, text=True, timeout=600
    )


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real (untrained) SB3 PPO policy of the Hopper: its actions still differ frame to frame."""
    from stable_baselines3 import PPO

    path = tmp_path_factory.mktemp("watch") / "hopper-ppo.zip"
    env = envs.make_env("Hopper", "mujoco")
    PPO("MlpPolicy", env, seed=0, n_steps=64, device="cpu").save(path)
    env.close()
    return path


def _frames(path: Path) -> list[np.ndarray]:
    reader: Any = imageio.get_reader(path)
    with reader:
        return [np.asarray(frame) for frame in reader]


@pytest.mark.slow
def test_both_engines_side_by_side_to_mp4(model: Path) -> None:
    size = ["--width", str(WIDTH), "--height", str(HEIGHT), "--max-steps", str(STEPS)]
    done = _watch(str(model), "--trust-model", "--task", "Hopper", "--out", "both.mp4", *size, cwd=model.parent)
    assert done.returncode == 0, done.stderr
    frames = _frames(model.parent / "both.mp4")
    # Hopper steps at 125 Hz, filmed every 4th step: the reset frame plus one per 4 steps.
    assert frame_stride(125) == 4 and len(frames) == 1 + STEPS // 4
    assert frames[0].shape == (HEIGHT, 2 * WIDTH, 3)
    assert np.abs(frames[-1].astype(int) - frames[0].astype(int)).mean() > 0.1  # the robot moved
    left, right = frames[0][:, :WIDTH], frames[0][:, WIDTH:]
    assert np.abs(left.astype(int) - right.astype(int)).mean() > 1  # two renderers, two pictures
    assert "mujoco: return" in done.stdout and "pybullet: return" in done.stdout
    assert f"{1 + STEPS // 4} frames, {2 * WIDTH}x{HEIGHT}" in done.stdout
    assert not list(model.parent.glob(".*partial*")), "a temporary file was left behind"


@pytest.mark.slow
@pytest.mark.parametrize("engine", ["mujoco", "pybullet"])
def test_one_engine_to_gif(model: Path, engine: str) -> None:
    out = f"{engine}.gif"
    size = ["--width", str(WIDTH), "--height", str(HEIGHT), "--max-steps", str(STEPS)]
    done = _watch(
        str(model), "--trust-model", "--task", "Hopper", "--engine", engine, "--out", out, *size, cwd=model.parent
    )
    assert done.returncode == 0, done.stderr
    frames = _frames(model.parent / out)
    assert len(frames) == 1 + STEPS // 4 and frames[0].shape[:2] == (HEIGHT, WIDTH)
    assert len({frame.tobytes() for frame in frames}) > 1, "every frame is the same"


def _robot_pixels(frame: np.ndarray) -> int:
    """Pixels in the robot's colour (MuJoCo's 0.8 0.6 0.4 brown; PyBullet's floor is blue and white)."""
    r, b = frame[..., 0].astype(int), frame[..., 2].astype(int)
    return int(((r - b) > 40).sum())


def test_the_twin_renders_what_the_camera_follows() -> None:
    env = envs.make_env("Hopper", "pybullet", render_mode="rgb_array", width=WIDTH, height=HEIGHT)
    env.reset(seed=0)
    twin = envs.base_env(env)
    first = twin.render()
    assert first is not None and first.shape == (HEIGHT, WIDTH, 3) and first.dtype == np.uint8
    qpos, qvel = twin.state()
    qpos[0] += 5.0  # the robot 5 m down the track: a camera that follows it sees the same robot
    twin.set_state(qpos, qvel)
    moved = twin.render()
    assert moved is not None
    assert np.isclose(twin._tracked_point()[0] - 5.0, 0.0, atol=0.05)
    seen, still_seen = _robot_pixels(first), _robot_pixels(moved)
    assert seen > 20 and 0.5 < still_seen / seen < 2, (seen, still_seen)  # in view, at the same size
    env.close()
    plain = envs.make_env("Hopper", "pybullet")
    plain.reset(seed=0)
    assert plain.render() is None  # no render mode: nothing drawn
    plain.close()


def test_one_camera_for_both_engines() -> None:
    env = envs.make_env("Walker2d", "mujoco")
    camera = default_camera("Walker2d", envs.base_env(env).model)
    env.close()
    # gymnasium's Walker2d-v5 view: body 2, 4 m, 20 degrees down, from the side.
    assert (camera.track_body, camera.distance, camera.elevation, camera.azimuth) == (2, 4.0, -20.0, 90.0)
    assert np.allclose(camera.eye(np.zeros(3)), [0.0, -4 * np.cos(np.radians(20)), 4 * np.sin(np.radians(20))])


def test_a_bad_render_mode_is_refused() -> None:
    from shaprl_ray.errors import UnknownNameError

    with pytest.raises(UnknownNameError, match="render mode"):
        envs.make_env("Hopper", "pybullet", render_mode="depth_array")


def test_a_model_is_loaded_only_from_its_study_or_when_trusted(model: Path, tmp_path: Path) -> None:
    done = _watch(str(model), cwd=tmp_path)
    assert done.returncode == 2 and "one of the arguments --study-dir --trust-model is required" in done.stderr
    study = tmp_path / "study"
    (study / "results").mkdir(parents=True)
    done = _watch(str(model), "--study-dir", str(study), cwd=tmp_path)
    assert done.returncode == 2 and "only models the study wrote are loaded" in done.stderr
    assert done.stderr.count("\n") == 1, done.stderr  # one line, no traceback
    done = _watch(str(model), "--trust-model", "--task", "Hopper", "--out", "x.avi", cwd=tmp_path)
    assert done.returncode == 2 and "x.avi: a video name ends in .mp4 or .gif" in done.stderr
    assert not list(tmp_path.glob("*.avi")) and not list(tmp_path.glob("*.mp4"))


def _study_with_models(folder: Path, model: Path) -> Path:
    """A study folder whose three PPO trials saved copies of ``model``, with known gaps and returns,
    their ``model_path`` relative to the folder as a sweep records it."""
    import shutil

    from synthetic_results import synthetic_rows

    from shaprl_ray.store.results import ResultStore
    from shaprl_ray.store.trust import model_fields, model_key

    rows = synthetic_rows(configs=3, seeds=1, algorithms=("PPO",), contexts=(("Hopper", "mj2pb"),))
    (folder / "models").mkdir(parents=True)
    for row, gap, j_target in zip(rows, (50.0, -5.0, 20.0), (10.0, 30.0, 20.0), strict=True):
        path = folder / "models" / f"{row['trial_id']}.zip"
        shutil.copy(model, path)
        # Sealed under the user's key, as a sweep seals the models it saves.
        sealed = model_fields(path.name, path.read_bytes(), model_key(create=True))
        row.update(gap=gap, j_target=j_target, model_path=f"models/{path.name}", **sealed)
    rows.append({**rows[0], "trial_id": "failed-one", "status": "failed", "gap": -99.0, "model_path": None})
    ResultStore(folder).write_rows(rows, name="all")
    return folder


def test_best_picks_the_saved_policy_by_a_column(model: Path, tmp_path: Path) -> None:
    from shaprl_ray.errors import ShaprlError
    from shaprl_ray.watch import best_row

    study = _study_with_models(tmp_path / "study", model)
    best = best_row(study, "gap:min")
    assert best["gap"] == -5.0  # the failed trial's -99 has no policy
    assert Path(best["model_path"]) == study / "models" / f"{best['trial_id']}.zip"  # not under the cwd
    assert best_row(study, "j_target")["j_target"] == 30.0
    assert best_row(study, "gap:max")["gap"] == 50.0
    for bad, message in (("algorithm", "not a numeric column"), ("gap:best", "expected COLUMN"), ("nope", "nope")):
        with pytest.raises(ShaprlError, match=message):
            best_row(study, bad)


@pytest.mark.slow
def test_watch_best_films_the_chosen_policy(model: Path, tmp_path: Path) -> None:
    study = _study_with_models(tmp_path / "study", model)
    args = ["--best", "gap:min", "--study-dir", str(study), "--engine", "mujoco", "--out", "best.gif"]
    done = _watch(*args, "--max-steps", str(STEPS), "--width", str(WIDTH), "--height", str(HEIGHT), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "PPO-Hopper-mj2pb-1" in done.stdout and "gap -5" in done.stdout and (tmp_path / "best.gif").is_file()
    both = _watch(str(study / "models" / "x.zip"), "--best", "gap", "--study-dir", str(study), cwd=tmp_path)
    assert both.returncode == 2 and "not both" in both.stderr
