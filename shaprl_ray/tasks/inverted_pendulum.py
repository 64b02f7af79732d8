"""InvertedPendulum: a pole on a cart; the one task without a floor, whose episodes end when the pole falls."""

from __future__ import annotations

from typing import Any

import numpy as np

from shaprl_ray.tasks.spec import Difference, PyBulletGym, Regimes, State, TaskSpec, Twin
from shaprl_ray.tasks.terms import full_state_observation, no_reset_info, uniform_noise


def pendulum_fell(state: State) -> bool:
    """The pole leans past 0.2 rad, or the state is not finite."""
    obs = full_state_observation(state)
    return bool(not np.isfinite(obs).all() or abs(obs[1]) > 0.2)


def survival_reward(
    before: State, after: State, action: np.ndarray, dt: float, init_qpos: np.ndarray
) -> tuple[float, dict[str, Any]]:
    """1 while the pole stands, 0 on the step it falls, as an int (gymnasium's)."""
    survive = int(not pendulum_fell(after))
    return survive, {"reward_survive": survive}


TASK = TaskSpec(
    name="InvertedPendulum",
    code=0,
    paper=True,
    mujoco_id="InvertedPendulum-v5",
    xml_file="inverted_pendulum.xml",
    frame_skip=2,
    definition=(
        "obs = [qpos, qvel] (4); reward = 1 while alive; terminated when |qpos[1]| > 0.2 or the observation "
        "is not finite; dt = 0.02 x 2; reset noise U(-0.01, 0.01) on qpos and qvel."
    ),
    observe=full_state_observation,
    is_terminated=pendulum_fell,
    step_reward=survival_reward,
    reset_info=no_reset_info,
    reset_noise=uniform_noise,
    reset_noise_scale=0.01,
    random_return=5.1,
    twin=Twin(
        id="shaprl/InvertedPendulumPyBullet-v5",
        substeps=2,
        hold=4,
        engine_parameters={"numNonContactInnerIterations": 1},
        why=(
            "MuJoCo's RK4 at 0.02 s needs finer first-order steps: after 20 steps 1 substep is 0.076 rad from "
            "MuJoCo, 2 are 0.008, 4 are 0.006 at 1.3x the time; damping only (1 N s/m on a 10 kg cart): held over "
            "the env step; no armature, so no gears to iterate."
        ),
    ),
    pybullet_gym=PyBulletGym(
        id="shaprl/InvertedPendulumPyBulletGym-v0",
        original_id="InvertedPendulumMuJoCoEnv-v0",
        environment="InvertedPendulumPyBulletGymEnv",
        differences=(
            Difference("control period", "0.0165 s (one PyBullet step)", "0.04 s (0.02 s x 2, RK4)"),
            Difference("action space", "Box(-1, 1, (1,))", "Box(-3, 3, (1,))"),
            Difference("actuator", "100 N per unit action (at most 100 N)", "gear 100 (at most 300 N)"),
            Difference(
                "reward", "1 on every step, the terminal one included", "1 while not terminated, 0 on the terminal step"
            ),
            Difference(
                "starting state", "hinge U(-0.1, 0.1) rad, slider 0, velocities 0", "U(-0.01, 0.01) on qpos and qvel"
            ),
        ),
    ),
    regimes=Regimes(contact=False, lift_dof=None, joint_dofs=(0, 1)),
)
