"""Record reference trajectories of the original pybullet-gym environments (not run by the tests).

The tests replay these actions in ``shaprl/<Task>PyBulletGym-v0`` and require the same
observations, rewards, reward terms and terminations. This script needs the paper's old stack,
which the project does not install (gym 0.22 and numpy 1.x)::

    python3 -m venv /tmp/pbgym
    /tmp/pbgym/bin/pip install numpy==1.24.0 gym==0.22.0 pybullet==3.2.7 "setuptools<70"
    git clone https://github.com/benelot/pybullet-gym /tmp/pybullet-gym   # commit bc68201
    PYTHONPATH=/tmp/pybullet-gym /tmp/pbgym/bin/python tests/reference/make_pybullet_gym_reference.py

It writes ``tests/reference/pybullet_gym_v0.json.gz`` next to itself. Set PYBULLET_GYM_COMMIT to the
commit if the pybullet-gym folder is not a git checkout.
"""

from __future__ import annotations

import gzip
import json
import os
import subprocess
from pathlib import Path

import gym
import numpy as np
import pybullet
import pybulletgym

IDS = {
    "InvertedPendulum": "InvertedPendulumMuJoCoEnv-v0",
    "HalfCheetah": "HalfCheetahMuJoCoEnv-v0",
    "Hopper": "HopperMuJoCoEnv-v0",
    "Walker2d": "Walker2DMuJoCoEnv-v0",
}
SEED = 7
EPISODES = 3  # at least: later resets restore the saved state, the first one does not
MAX_STEPS = 60  # per episode, and at least this many in all (Hopper's episodes are short)
ACTION_BOUND = 1.5  # beyond the action space on purpose: torques clip, the control cost does not


def record(task: str, env_id: str) -> dict:
    env = gym.make(env_id)
    # As the paper's scripts do: seed and reset once, then the agent's first reset seeds again.
    env.seed(SEED)
    env.reset()
    # PyBullet's default orders colliding pairs by memory address, so the original's contact-rich
    # runs differ from process to process; the port sorts them, and so does this recording.
    env.unwrapped._p.setPhysicsEngineParameter(deterministicOverlappingPairs=1)
    env.seed(SEED)
    rng = np.random.default_rng(11)
    episodes: list[dict] = []
    total = 0
    while len(episodes) < EPISODES or total < MAX_STEPS:
        obs = env.reset()
        steps: list[dict] = []
        for _ in range(MAX_STEPS):
            action = np.round(rng.uniform(-ACTION_BOUND, ACTION_BOUND, env.action_space.shape), 3)
            next_obs, reward, done, _ = env.step(action.astype(np.float32))
            steps.append(
                {
                    "action": action.tolist(),
                    "obs": np.asarray(next_obs, dtype=np.float64).tolist(),
                    "reward": float(reward),
                    "terms": [float(x) for x in env.unwrapped.rewards],
                    "done": bool(done),
                }
            )
            if done:
                break
        total += len(steps)
        episodes.append({"reset_obs": np.asarray(obs, dtype=np.float64).tolist(), "steps": steps})
    env.close()
    return {"env_id": env_id, "seed": SEED, "episodes": episodes}


def main() -> None:
    root = Path(pybulletgym.__file__).resolve().parents[1]
    commit = subprocess.run(
        ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    data = {
        "pybullet_gym_commit": commit or os.environ.get("PYBULLET_GYM_COMMIT", "unknown"),
        "gym_version": gym.__version__,
        "numpy_version": np.__version__,
        "pybullet_api_version": pybullet.getAPIVersion(),
        "tasks": {task: record(task, env_id) for task, env_id in IDS.items()},
    }
    out = Path(__file__).with_name("pybullet_gym_v0.json.gz")
    out.write_bytes(gzip.compress(json.dumps(data).encode(), mtime=0))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
