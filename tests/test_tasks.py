"""Every task is declared once (``shaprl_ray/tasks/``), and everything else reads the declaration."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import pytest

import shaprl_ray.envs  # noqa: F401  (registers both testbeds)
from shaprl_ray.analysis.targets import RANDOM_RETURNS
from shaprl_ray.envs.pybullet_gym import DIFFERENCES
from shaprl_ray.envs.task import mujoco_model, random_return
from shaprl_ray.tasks import SPECS, get_task
from shaprl_ray.vocab import PAPER_TASKS, TASKS, TESTBEDS, env_id


def test_the_vocabulary_and_the_tables_derive_from_the_declarations() -> None:
    assert tuple(SPECS) == TASKS and [spec.code for spec in SPECS.values()] == list(range(len(TASKS)))
    assert PAPER_TASKS == ("InvertedPendulum", "HalfCheetah", "Hopper", "Walker2d")  # the paper's, in its order
    assert {name: spec.random_return for name, spec in SPECS.items()} == RANDOM_RETURNS
    rows = {row.task for row in DIFFERENCES}
    assert rows == {"all"} | {name for name, spec in SPECS.items() if spec.pybullet_gym is not None}
    for name, spec in SPECS.items():
        assert set(spec.pybullet_ids) <= set(TESTBEDS) and spec.pybullet_ids["twin"] == env_id(name, "pybullet")
        for gym_id in (spec.mujoco_id, *spec.pybullet_ids.values()):
            assert gym_id in gym.registry, gym_id
        # The twin keeps gymnasium's time limit of the task.
        assert gym.spec(spec.twin.id).max_episode_steps == gym.spec(spec.mujoco_id).max_episode_steps


@pytest.mark.parametrize("task", TASKS)
def test_each_declaration_fits_its_model(task: str) -> None:
    spec, model = get_task(task), mujoco_model(task)
    regimes = spec.regimes
    assert set(regimes.joint_dofs) <= set(range(model.nv)) and regimes.joint_dofs
    assert (regimes.lift_dof is not None) == regimes.contact  # a robot that reaches the floor can be lifted off it
    assert all(model.body(name).id > 0 for name in spec.bodies)
    assert (spec.twin.substeps * spec.frame_skip) % spec.twin.hold == 0  # a step spans whole stepSimulation calls
    assert spec.frame_skip == gym.make(spec.mujoco_id).unwrapped.frame_skip  # type: ignore[attr-defined]


@pytest.mark.parametrize("task", TASKS)
def test_the_declared_random_return_is_measured(task: str) -> None:
    assert round(random_return(task), 1) == get_task(task).random_return


def test_declarations_load_no_engine() -> None:
    """The vocabulary reads the declarations: importing it must not load an engine or gymnasium."""
    code = "import sys, shaprl_ray.vocab; print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))"
    loaded = set(
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    )
    assert "shaprl_ray" in loaded and not loaded & {"mujoco", "pybullet", "gymnasium", "torch"}, loaded
