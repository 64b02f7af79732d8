"""Walker2d: a two-legged planar walker that falls when its torso leaves its height band or tilts."""

from __future__ import annotations

from functools import partial

from shaprl_ray.tasks.spec import Difference, PyBulletGym, Regimes, State, TaskSpec, Twin
from shaprl_ray.tasks.terms import clipped_locomotion_observation, forward_reset_info, forward_reward, uniform_noise

CTRL_COST_WEIGHT = 1e-3


def unhealthy(state: State) -> bool:
    """z outside (0.8, 2.0) or pitch outside (-1, 1)."""
    z, angle = state.qpos[1], state.qpos[2]
    return not (0.8 < z < 2.0 and -1.0 < angle < 1.0)


TASK = TaskSpec(
    name="Walker2d",
    code=3,
    paper=True,
    mujoco_id="Walker2d-v5",
    xml_file="walker2d_v5.xml",
    frame_skip=4,
    definition=(
        "obs = [qpos[1:], clip(qvel, -10, 10)] (17); reward = x velocity + 1 (healthy) - 1e-3 |a|^2; terminated "
        "when z outside (0.8, 2.0) or angle outside (-1, 1); dt = 0.002 x 4; reset noise U(-5e-3, 5e-3)."
    ),
    observe=clipped_locomotion_observation,
    is_terminated=unhealthy,
    step_reward=partial(forward_reward, ctrl_cost_weight=CTRL_COST_WEIGHT, unhealthy=unhealthy),
    reset_info=partial(forward_reset_info, falls=True),
    reset_noise=uniform_noise,
    reset_noise_scale=5e-3,
    random_return=1.3,
    twin=Twin(
        id="shaprl/Walker2dPyBullet-v5",
        substeps=1,
        hold=4,
        engine_parameters={"numNonContactInnerIterations": 1},
        why=(
            "as Hopper (2 or 4 substeps: 5% closer at 1.7-3x the time); its armature (0.01) is light against its "
            "links, so one sweep over the gears converges."
        ),
    ),
    pybullet_gym=PyBulletGym(
        id="shaprl/Walker2dPyBulletGym-v0",
        original_id="Walker2DMuJoCoEnv-v0",
        environment="Walker2dPyBulletGymEnv",
        differences=(
            Difference("control period", "0.0165 s (4 PyBullet substeps of 4.125 ms)", "0.008 s (0.002 s x 4, RK4)"),
            Difference(
                "actuators (N m per unit action)",
                "40 on hips and knees, 12 on the feet (power 0.4 x 100 and x 30)",
                "gear 100 on each joint",
            ),
            Difference(
                "friction",
                "0.8 on links and floor, multiplied by Bullet: 0.64 per contact",
                "the pair's maximum: feet 1.9, other geoms 0.9",
            ),
            Difference("restitution", "floor 0.5, links 0; Bullet multiplies, so 0 per contact", "none"),
            Difference(
                "observation[0] (root z)",
                "z of the pitch joint, which the file puts 1.25 m below "
                "the torso centre: z_torso - 1.25 cos(pitch), 0 at the start",
                "z of the torso centre, 1.25 at the start",
            ),
            Difference(
                "root x, z velocities in the observation",
                "of the pitch joint, 1.25 m below the torso centre",
                "of the torso centre",
            ),
            Difference(
                "termination",
                "-0.2 < obs[0] < 1.0, -1 < pitch < 1, abs(obs[2:]) < 100",
                "0.8 < z < 2.0, -1 < pitch < 1",
            ),
            Difference("survival reward", "1 on every step, the terminal one included", "1 while healthy"),
            Difference(
                "starting state",
                "U(-0.1, 0.1) on every joint (root x, z and pitch included), velocities 0",
                "U(-0.005, 0.005) on qpos and qvel",
            ),
        ),
    ),
    regimes=Regimes(contact=True, lift_dof=1, joint_dofs=(3, 4, 5, 6, 7, 8)),
)
