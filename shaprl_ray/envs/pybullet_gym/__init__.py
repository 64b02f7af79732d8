"""The paper's PyBullet environments, ported from pybullet-gym to gymnasium 1.x.

The paper (engineerkong/SHAP-RLROBO, ``scripts/CrossEnvRLHyperparameter.py``) paired gymnasium's
``<Task>-v5`` with benelot/pybullet-gym's ``InvertedPendulumMuJoCoEnv-v0``,
``HalfCheetahMuJoCoEnv-v0``, ``HopperMuJoCoEnv-v0`` and ``Walker2DMuJoCoEnv-v0`` (gym 0.22). Those
are not twins of the MuJoCo tasks: they differ in control period, actuators, contacts,
observations, terminations, rewards and resets, so the published gaps mix the engine difference
with task differences. This package rebuilds them for gymnasium 1.x without gym or pybulletgym,
keeping every quirk on purpose, so the published numbers can be reproduced and compared with the
project's twins (``shaprl/<Task>PyBullet-v5``)::

    import gymnasium as gym
    import shaprl_ray.envs.pybullet_gym  # registers the four ids

    env = gym.make("shaprl/HopperPyBulletGym-v0")

Each task's declaration names its port (:attr:`shaprl_ray.tasks.spec.TaskSpec.pybullet_gym`: the
id here, pybullet-gym's own id, the class); ``docs/reproducing-the-paper.md`` lists them.

Each environment makes the PyBullet calls pybullet-gym makes (commit bc68201), in its order, with
its MJCF files (``assets/``, MIT licence). Replaying actions recorded from the original code (with its
colliding pairs sorted, see Version History) gives the same observations, rewards and terminations
to the bit (``tests/test_pybullet_gym.py``).

## Description

The robots are pybullet-gym's copies of the old gym MJCF files, loaded with ``pybullet.loadMJCF``
onto the stadium floor (InvertedPendulum: no floor). ``loadMJCF`` keeps the geometry, masses and
joint ranges but recomputes inertias and ignores damping, armature, springs, ``settotalmass`` and
the actuators; pybullet-gym drives each joint with its own torque scale instead.

## Action Space

``Box(-1, 1, (n,), float32)`` for every task (n = 1, 6, 3, 6). The torque of joint i is
``power x power_coef_i x clip(a_i, -1, 1)``: InvertedPendulum 100 N on the slider; HalfCheetah
bthigh 120, bshin 90, bfoot 60, fthigh 140, fshin 60, ffoot 30 N m; Hopper 75 N m on thigh, leg
and foot; Walker2d 40 N m on hips and knees and 12 N m on the feet (``torque_limits``). A
non-finite action raises ``ValueError`` (the original asserts).

## Observation Space

``Box(-inf, inf, (n,), float32)`` (n = 4, 17, 11, 17), from PyBullet's joint values in the file's
joint order: InvertedPendulum ``[x, theta, vx, theta_dot]``; the walkers ``[qpos[1:], qvel]`` over
root x, root z, pitch and the actuated joints, with qvel clipped to [-10, 10] for Hopper and
Walker2d. The walkers' root joints sit at the pitch joint, which pybullet-gym's Hopper and Walker2d
files put at the floor, 1.25 m below the torso centre: root z is ``z_torso - 1.25 cos(pitch)``, 0
at the start (gymnasium: the torso centre's z, 1.25), and the root velocities are that point's.
The original's pendulum observation was float64 in a float32 space; Stable-Baselines3 stored it
as float32, which is what this port returns.

## Rewards

- InvertedPendulum: 1 on every step, the terminal one included (``info["reward_survive"]``).
- HalfCheetah: ``reward_forward + reward_ctrl``.
- Hopper, Walker2d: ``reward_forward + reward_survive + reward_ctrl`` with ``reward_survive = 1`` on
  every step, the terminal one included.

``reward_forward`` is the x velocity of the torso's centre of mass over one step of 0.0165 s
(``info["x_velocity"]``; ``info["x_position"]`` is that x); ``reward_ctrl = -w sum(a^2)`` of the
unclipped action, w = 0.1 (HalfCheetah) or 1e-3 (Hopper, Walker2d).

## Episode End

- Termination: InvertedPendulum when ``|theta| > 0.2`` or the state is not finite; Hopper unless
  ``obs[0] > -0.3`` (upright: the torso centre above 0.95 m, gymnasium's 0.7 m), ``|obs[1]| <
  0.2``, ``|obs[2:]| < 100`` and the observation is finite (so it never ends by velocity: obs holds
  the clipped velocities); Walker2d unless ``-0.2 < obs[0] < 1.0`` (upright: the torso centre
  between 1.05 and 2.25 m, gymnasium's 0.8 and 2.0 m), ``-1 < obs[1] < 1``, ``|obs[2:]| < 100``
  and finite; HalfCheetah never.
- Truncation: 1000 steps, by gymnasium's ``TimeLimit`` (the original's registration).

## Starting State

PyBullet's state saved after loading is restored (velocities 0), then each joint of the
observation, root x, root z and pitch included, is set to U(-0.1, 0.1) from the environment's
``np_random`` in the file's joint order (InvertedPendulum: the hinge only; the slider starts at 0).
``reset(seed=s)`` starts where the original's ``seed(s)`` then ``reset()`` starts. As in the
original, ``restoreState`` keeps PyBullet's contact points of the previous step, so when the last
episode ended in contact, the first step of the next one differs from that of a fresh environment:
an episode depends on the one before, and two environments with the same history agree.

## Arguments

None: the original takes none. The world is pybullet-gym's: gravity 9.8 m/s², one PyBullet step
of 0.0165 s per environment step (4 substeps of 4.125 ms for the walkers), 5 solver iterations,
contact ERP 0.9, floor friction 0.8 and restitution 0.5. HalfCheetah's reset means to give every
cheetah part friction 0.8, spinning and rolling friction 0.1 and restitution 0.5, but it passes
the part's index in its body list (0) as the body id, which is the floor's: only the floor gets
them, and only from the second reset on. The paper's scripts reset every environment once before
the agent's first reset, so every episode they ran had them; here the floor has them from the
start.

## Differences from gymnasium v5

:func:`differences_markdown` tables them (``docs/reproducing-the-paper.md`` shows the table): the
rows every port shares are in :mod:`~shaprl_ray.envs.pybullet_gym.differences`, each task's own in
its declaration. Bullet multiplies the two bodies' friction and restitution at a contact (MuJoCo
takes the larger friction of the pair), so the floor's restitution of 0.5 does nothing against the
robot's 0. Impacts still rebound, through the contact ERP of 0.9 at 4.125 ms substeps: a 1 kg ball
dropped onto this floor from 1 m leaves it at 2.5 m/s with restitution 0.

## How the paper's script ran them

From engineerkong/SHAP-RLROBO ``scripts/CrossEnvRLHyperparameter.py`` (commit 9dd2ef0), installed
as its README says (gym 0.22, numpy 1.24, pybullet-gym from git, whose last commit is bc68201,
Stable-Baselines3 2.x with shimmy >= 2.0), on ``cuda:0`` by default:

- Pairs ``<Task>-v5`` / ``<Task>MuJoCoEnv-v0`` (``Walker2DMuJoCoEnv-v0`` for Walker2d); "forward"
  trains in MuJoCo (mj2pb), "reverse" in PyBullet (pb2mj).
- Wrappers: ``gym.make`` (the registration's TimeLimit of 1000, OrderEnforcing) and the script's
  gym copy of SB3's Monitor; SB3 puts a gym environment behind shimmy's ``GymV21CompatibilityV0``
  (``reset(seed=s)`` calls ``seed(s)`` then ``reset()``; ``done`` with ``TimeLimit.truncated``
  becomes ``truncated``) and adds its own Monitor. A gymnasium environment gets SB3's Monitor.
  PyBullet observations reach the policy as float32 (SB3's buffers follow the float32 spaces),
  MuJoCo's as float64.
- Seeds: per seed repetition ``random.randint(0, 100000)`` (the CSVs' ``seed_value``) seeds
  ``np.random``, the model and both environments (``env.seed(s); env.reset()`` for gym,
  ``reset(seed=s)`` for gymnasium); the hyperparameters were drawn before, from the unseeded
  ``np.random``.
- Training: ``model.learn(100_000)`` with two callbacks. An ``EvalCallback`` on the training
  environment itself (the same object, so its episodes cut into the training episode): 5
  deterministic episodes every 10,000 steps; it saves a best model that the published numbers never
  use. An early stop: every 5,000 steps the mean return of the last 5 training episodes is noted;
  when none of the last 5 notes rose by more than 0.005 over the one before, 3 checks in a row,
  training stops (at 35,000 steps at the earliest).
- Evaluation: the final model, ``evaluate_policy(n_eval_episodes=10, deterministic=True)`` in the
  training environment, then in the test environment, each going on from its seeded first reset;
  J is the mean of the 10 returns, the gap ``J_train - J_test``.

## Version History

- v0: this port of pybullet-gym bc68201's ``*MuJoCoEnv-v0``, with colliding pairs sorted
  (``deterministicOverlappingPairs=1``): the original's default orders them by memory address, so
  the same seed gave different contact-rich trajectories in different processes; sorted pairs are
  one of those orders, the same in every run.
"""

from __future__ import annotations

import gymnasium as gym

from shaprl_ray.envs.pybullet_gym.differences import DIFFERENCES, Row, differences, differences_markdown
from shaprl_ray.envs.pybullet_gym.env import MAX_EPISODE_STEPS
from shaprl_ray.errors import StudyError
from shaprl_ray.tasks import SPECS, get_task

PYBULLET_GYM_COMMIT = "bc68201c8101c4e30dde95f425647a0709ee2f29"


def original_id(task: str) -> str:
    """pybullet-gym's own id of ``task``'s environment (as in the paper's published file names)."""
    port = get_task(task).pybullet_gym
    if port is None:
        raise StudyError(f"task {task} has no pybullet-gym environment")
    return port.original_id


def register() -> None:
    """Register every declared port with gymnasium (1000-step time limit, as pybullet-gym registered them).

    Idempotent; importing this package calls it.
    """
    for spec in SPECS.values():
        port = spec.pybullet_gym
        if port is not None and port.id not in gym.registry:
            gym.register(
                id=port.id,
                entry_point=f"shaprl_ray.envs.pybullet_gym.env:{port.environment}",
                max_episode_steps=MAX_EPISODE_STEPS,
            )


register()

__all__ = [
    "DIFFERENCES",
    "PYBULLET_GYM_COMMIT",
    "Row",
    "differences",
    "differences_markdown",
    "original_id",
    "register",
]
