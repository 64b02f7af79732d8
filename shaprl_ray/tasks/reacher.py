"""Reacher: a two-link arm on a table reaching for a target; nothing touches anything, and only time ends it.

The one task on the twin testbed alone (the paper had no Reacher). Its observation and reward read
two bodies' positions, the fingertip's and the target's (:attr:`~shaprl_ray.tasks.spec.State.xpos`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from shaprl_ray.tasks.spec import Regimes, State, TaskSpec, Twin
from shaprl_ray.tasks.terms import no_reset_info

# gymnasium's reward_dist_weight and reward_control_weight (ints, as gymnasium's defaults: the same arithmetic)
REWARD_DIST_WEIGHT = 1
REWARD_CONTROL_WEIGHT = 1
GOAL_RADIUS = 0.2  # m: the target starts uniformly inside this disc
ARM_VELOCITY_NOISE = 0.005  # rad/s: U(-this, this) on the arm's joint velocities at a reset


def observe(state: State) -> np.ndarray:
    """[cos(arm angles), sin(arm angles), target position, arm velocities, (fingertip - target)[:2]]."""
    theta = state.qpos[:2]
    reach = state.xpos["fingertip"] - state.xpos["target"]
    return np.concatenate([np.cos(theta), np.sin(theta), state.qpos[2:], state.qvel[:2], reach[:2]])


def step_reward(
    before: State, after: State, action: np.ndarray, dt: float, init_qpos: np.ndarray
) -> tuple[float, dict[str, Any]]:
    """Minus the fingertip's distance to the target, minus the squared action."""
    reward_dist = -np.linalg.norm(after.xpos["fingertip"] - after.xpos["target"]) * REWARD_DIST_WEIGHT
    reward_ctrl = -np.square(action).sum() * REWARD_CONTROL_WEIGHT
    return reward_dist + reward_ctrl, {"reward_dist": reward_dist, "reward_ctrl": reward_ctrl}


def reacher_noise(
    rng: np.random.Generator, qpos0: np.ndarray, qvel0: np.ndarray, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """U(-scale, scale) on every qpos, then the target's position drawn in the goal disc (by rejection),
    U(-0.005, 0.005) on the arm's velocities; the target rests."""
    qpos = rng.uniform(low=-scale, high=scale, size=qpos0.shape[0]) + qpos0
    while True:
        goal = rng.uniform(low=-GOAL_RADIUS, high=GOAL_RADIUS, size=2)
        if np.linalg.norm(goal) < GOAL_RADIUS:
            break
    qpos[-2:] = goal
    qvel = qvel0 + rng.uniform(low=-ARM_VELOCITY_NOISE, high=ARM_VELOCITY_NOISE, size=qvel0.shape[0])
    qvel[-2:] = 0
    return qpos, qvel


TASK = TaskSpec(
    name="Reacher",
    code=4,
    paper=False,
    mujoco_id="Reacher-v5",
    xml_file="reacher.xml",
    frame_skip=2,
    definition=(
        "obs = [cos(qpos[:2]), sin(qpos[:2]), qpos[2:], qvel[:2], (fingertip - target)[:2]] (10); reward = "
        "-|fingertip - target| - |a|^2; never terminates; dt = 0.01 x 2; reset noise U(-0.1, 0.1) on qpos, then the "
        "target uniform in the disc of radius 0.2 at rest, U(-0.005, 0.005) on the arm's qvel. The body positions "
        "are MuJoCo's after its step, those of RK4's last stage: a median 1e-6 m from the final state's, 5e-6 m at "
        "most away from the elbow's limit, up to 5 mm in a step that hits it; the twin's are its final state's."
    ),
    bodies=("fingertip", "target"),
    observe=observe,
    step_reward=step_reward,
    reset_info=no_reset_info,
    reset_noise=reacher_noise,
    reset_noise_scale=0.1,
    random_return=-43.7,
    twin=Twin(
        id="shaprl/ReacherPyBullet-v5",
        substeps=2,
        hold=1,
        engine_parameters={"numNonContactInnerIterations": 6},
        rotor_limits=True,
        why=(
            "MuJoCo's RK4 at 0.01 s: 2 substeps halve the first step's velocity error of 1 substep, or of damping "
            "held over a MuJoCo step (0.005 against 0.009, benchmarks/results/twins_solvers.md), at 1.7x the time; "
            "20 steps on, the twin is 0.043 rad from MuJoCo where MuJoCo's own Euler is 0.059 (the datasheet). The "
            "arm's links (4e-5 kg m²) are 25,000 times lighter than their armature (1): 6 sweeps over the gears give "
            "a converged free motion (4: 2e-7), and the elbow's limit sits on its rotor (on its link it falls 98% "
            "short of its push-back within a step, and the twin ends 0.24 rad from MuJoCo after 20 steps, not 0.08)."
        ),
    ),
    regimes=Regimes(contact=False, lift_dof=None, joint_dofs=(0, 1)),
)
