"""The tasks on MuJoCo's side: a declared task's compiled model, and the state its definitions read.

The tasks are declared in :mod:`shaprl_ray.tasks`, their definitions as functions of MuJoCo's
generalized state (:class:`~shaprl_ray.tasks.spec.State`). Both engines take their model from
:func:`mujoco_model`, MuJoCo's compiler reading the very MJCF file gymnasium ships. A MuJoCo
environment's state is read as gymnasium reads it (:func:`mujoco_state`); the twin, which has
only ``(qpos, qvel)``, gets the body positions a task reads from MuJoCo's forward kinematics of its
own model (:class:`Kinematics`). The test suite proves that the definitions reproduce gymnasium's
own observations, rewards, terminations and ``info``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from shaprl_ray.tasks import TaskSpec, get_task
from shaprl_ray.tasks.spec import State


def xml_path(task: str) -> Path:
    """The MJCF file of ``task`` that gymnasium ships (``gymnasium/envs/mujoco/assets``)."""
    import gymnasium.envs.mujoco as gym_mujoco

    return Path(gym_mujoco.__file__).parent / "assets" / get_task(task).xml_file


def mujoco_model(task: str) -> mujoco.MjModel:
    """MuJoCo's compiled model of ``task``, from :func:`xml_path`."""
    return mujoco.MjModel.from_xml_path(str(xml_path(task)))


def random_return(task: str, episodes: int = 30) -> float:
    """Mean return of uniform random actions in gymnasium's ``<Task>-v5``, the way the declarations'
    :attr:`~shaprl_ray.tasks.spec.TaskSpec.random_return` was measured: reset seeds 0..episodes-1,
    the actions from one ``numpy.random.default_rng(0)`` across all episodes."""
    import gymnasium as gym

    env = gym.make(get_task(task).mujoco_id)
    space = env.action_space
    assert isinstance(space, gym.spaces.Box)  # every task here: joint torques
    rng = np.random.default_rng(0)
    returns = []
    for seed in range(episodes):
        env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(rng.uniform(space.low, space.high).astype(np.float32))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    return float(np.mean(returns))


def mujoco_state(spec: TaskSpec, data: Any) -> State:
    """The state of a MuJoCo environment's ``data`` as gymnasium's task reads it.

    The body positions are MuJoCo's ``xpos`` as they stand: after ``mj_step`` they are those of the
    integrator's last evaluation, not of the final ``qpos`` (RK4: its fourth stage).
    """
    xpos = {name: data.body(name).xpos.copy() for name in spec.bodies}
    return State(data.qpos.copy(), data.qvel.copy(), xpos)


class Kinematics:
    """The state of a generalized position, for ``spec``'s definitions, by MuJoCo's forward kinematics.

    :param spec: the task (its :attr:`~shaprl_ray.tasks.spec.TaskSpec.bodies` are computed).
    :param model: the task's compiled model (the twin's, physics scales included).
    """

    def __init__(self, spec: TaskSpec, model: mujoco.MjModel) -> None:
        self.model, self.bodies = model, spec.bodies
        self.data = mujoco.MjData(model)

    def state(self, qpos: np.ndarray, qvel: np.ndarray) -> State:
        if not self.bodies:
            return State(qpos, qvel)
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        return State(qpos, qvel, {name: self.data.body(name).xpos.copy() for name in self.bodies})
