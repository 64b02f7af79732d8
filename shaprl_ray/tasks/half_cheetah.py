"""HalfCheetah: a planar runner with springs in its joints; it never falls, so its episodes run to the limit."""

from __future__ import annotations

from functools import partial

import numpy as np

from shaprl_ray.tasks.spec import Difference, PyBulletGym, Regimes, TaskSpec, Twin
from shaprl_ray.tasks.terms import forward_reset_info, forward_reward, locomotion_observation

CTRL_COST_WEIGHT = 0.1


def cheetah_noise(
    rng: np.random.Generator, qpos0: np.ndarray, qvel0: np.ndarray, scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """U(-scale, scale) on qpos, N(0, scale^2) on qvel."""
    qpos = qpos0 + rng.uniform(low=-scale, high=scale, size=qpos0.shape[0])
    qvel = qvel0 + scale * rng.standard_normal(qvel0.shape[0])
    return qpos, qvel


TASK = TaskSpec(
    name="HalfCheetah",
    code=1,
    paper=True,
    mujoco_id="HalfCheetah-v5",
    xml_file="half_cheetah.xml",
    frame_skip=5,
    definition=(
        "obs = [qpos[1:], qvel] (17); reward = x velocity - 0.1 |a|^2; never terminates; dt = 0.01 x 5; "
        "reset noise U(-0.1, 0.1) on qpos, N(0, 0.1^2) on qvel."
    ),
    observe=locomotion_observation,
    step_reward=partial(forward_reward, ctrl_cost_weight=CTRL_COST_WEIGHT),
    reset_info=partial(forward_reset_info, falls=False),
    reset_noise=cheetah_noise,
    reset_noise_scale=0.1,
    random_return=-273.6,
    twin=Twin(
        id="shaprl/HalfCheetahPyBullet-v5",
        substeps=1,
        hold=1,
        engine_parameters={"numNonContactInnerIterations": 7},
        why=(
            "MuJoCo's own Euler step of 0.01 s; 2 or 4 substeps come at most 20% closer to MuJoCo after 20 steps, "
            "are further after one, and take 2-3x the time; springs of 60-240 N m/rad are re-evaluated every step."
        ),
    ),
    pybullet_gym=PyBulletGym(
        id="shaprl/HalfCheetahPyBulletGym-v0",
        original_id="HalfCheetahMuJoCoEnv-v0",
        environment="HalfCheetahPyBulletGymEnv",
        differences=(
            Difference("control period", "0.0165 s (4 PyBullet substeps of 4.125 ms)", "0.05 s (0.01 s x 5, Euler)"),
            Difference(
                "actuators (N m per unit action)",
                "bthigh 120, bshin 90, bfoot 60, fthigh 140, fshin 60, ffoot 30",
                "gears 120, 90, 60, 120, 60, 30",
            ),
            Difference(
                "mass",
                '38.2 kg: each foot 10 kg (`<inertial mass="10"/>`), `settotalmass` ignored',
                "14 kg (`settotalmass`)",
            ),
            Difference(
                "centres of mass",
                "at each body's origin, up to 0.16 m from MuJoCo's",
                "at the centroid of the body's geoms",
            ),
            Difference(
                "joint ranges",
                "fthigh [-1.5, 0.8], fshin [-1.2, 1.1], ffoot [-3.1, -0.3] (ffoot starts outside its range)",
                "fthigh [-1, 0.7], fshin [-1.2, 0.87], ffoot [-0.5, 0.5]",
            ),
            Difference(
                "friction",
                "0.8 on links and floor, multiplied by Bullet: 0.64 per contact; the "
                "floor also has rolling and spinning friction 0.1",
                "0.4 (the pair's maximum), sliding only",
            ),
            Difference("restitution", "floor 0.5, links 0; Bullet multiplies, so 0 per contact", "none"),
            Difference(
                "starting state",
                "U(-0.1, 0.1) on every joint (root x, z and pitch included), velocities 0",
                "U(-0.1, 0.1) on qpos, N(0, 0.1²) on qvel",
            ),
        ),
    ),
    regimes=Regimes(contact=True, lift_dof=1, joint_dofs=(3, 4, 5, 6, 7, 8)),
)
