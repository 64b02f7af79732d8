"""Hopper: a one-legged planar hopper that falls when its torso drops or tilts."""

from __future__ import annotations

from functools import partial

import numpy as np

from shaprl_ray.tasks.spec import Difference, PyBulletGym, Regimes, State, TaskSpec, Twin
from shaprl_ray.tasks.terms import clipped_locomotion_observation, forward_reset_info, forward_reward, uniform_noise

CTRL_COST_WEIGHT = 1e-3


def unhealthy(state: State) -> bool:
    """z <= 0.7, |pitch| >= 0.2, or any |state[2:]| >= 100 (gymnasium's healthy ranges, negated)."""
    z, angle = state.qpos[1], state.qpos[2]
    rest = np.concatenate([state.qpos, state.qvel])[2:]
    healthy = bool(np.all((rest > -100.0) & (rest < 100.0))) and 0.7 < z < np.inf and -0.2 < angle < 0.2
    return not healthy


TASK = TaskSpec(
    name="Hopper",
    code=2,
    paper=True,
    mujoco_id="Hopper-v5",
    xml_file="hopper.xml",
    frame_skip=4,
    definition=(
        "obs = [qpos[1:], clip(qvel, -10, 10)] (11); reward = x velocity + 1 (healthy) - 1e-3 |a|^2; terminated "
        "when unhealthy: z <= 0.7, |angle| >= 0.2 or any |state[2:]| >= 100; dt = 0.002 x 4; reset noise "
        "U(-5e-3, 5e-3) on qpos and qvel."
    ),
    observe=clipped_locomotion_observation,
    is_terminated=unhealthy,
    step_reward=partial(forward_reward, ctrl_cost_weight=CTRL_COST_WEIGHT, unhealthy=unhealthy),
    reset_info=partial(forward_reset_info, falls=True),
    reset_noise=uniform_noise,
    reset_noise_scale=5e-3,
    random_return=20.0,
    twin=Twin(
        id="shaprl/HopperPyBullet-v5",
        substeps=1,
        hold=4,
        engine_parameters={"numNonContactInnerIterations": 5},
        why=(
            "Bullet's 2 ms step equals MuJoCo's; 2 or 4 substeps are no closer; damping only: one `stepSimulation` "
            "per env step."
        ),
    ),
    pybullet_gym=PyBulletGym(
        id="shaprl/HopperPyBulletGym-v0",
        original_id="HopperMuJoCoEnv-v0",
        environment="HopperPyBulletGymEnv",
        differences=(
            Difference("control period", "0.0165 s (4 PyBullet substeps of 4.125 ms)", "0.008 s (0.002 s x 4, RK4)"),
            Difference(
                "actuators (N m per unit action)", "75 on each joint (power 0.75 x 100)", "gear 200 on each joint"
            ),
            Difference(
                "friction",
                "0.8 on links and floor, multiplied by Bullet: 0.64 per contact",
                "the pair's maximum: foot 2.0, other geoms 1.0",
            ),
            Difference("restitution", "floor 0.5, links 0; Bullet multiplies, so 0 per contact", "none"),
            Difference(
                "observation[0] (root z)",
                "z of the pitch joint, which the file puts 1.25 m below the "
                "torso centre: z_torso - 1.25 cos(pitch), 0 at the start",
                "z of the torso centre, 1.25 at the start",
            ),
            Difference(
                "root x, z velocities in the observation",
                "of the pitch joint, 1.25 m below the torso centre",
                "of the torso centre",
            ),
            Difference(
                "termination",
                "obs[0] > -0.3, abs(pitch) < 0.2, abs(obs[2:]) < 100 (with the clipped velocities)",
                "z > 0.7, abs(pitch) < 0.2, abs(qpos[2:], qvel) < 100 (unclipped)",
            ),
            Difference("survival reward", "1 on every step, the terminal one included", "1 while healthy"),
            Difference(
                "starting state",
                "U(-0.1, 0.1) on every joint (root x, z and pitch included), velocities 0",
                "U(-0.005, 0.005) on qpos and qvel",
            ),
        ),
    ),
    regimes=Regimes(contact=True, lift_dof=1, joint_dofs=(3, 4, 5)),
)
