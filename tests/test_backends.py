"""The study's ``backend``: SB3's learners or SBX's, the same networks and updates, one named in every row.

The SBX side is checked against SB3 itself: the built networks' layer sizes, activations and
initialisation; the constructor defaults, read from both signatures; and, where an update has no
randomness of its own (A2C, PPO, DDPG), one update from the same parameters on the same data.
"""

from __future__ import annotations

import copy
import inspect
import subprocess
import sys
from importlib import util
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pytest
import stable_baselines3 as sb3
from stable_baselines3.common.logger import configure

from shaprl_ray.analysis.pooling import pool
from shaprl_ray.errors import DatasetError, StudyError
from shaprl_ray.store.schema import migrate
from shaprl_ray.study.study import PRESETS, load_study, parse_study
from shaprl_ray.training import backends
from shaprl_ray.vocab import ALGORITHMS

ENV = "InvertedPendulum"


@pytest.fixture(scope="module")
def sbx_agents() -> Any:
    backends.configure_jax(1)
    from shaprl_ray.training import sbx_agents

    return sbx_agents


def _env() -> Any:
    from shaprl_ray.envs import make_env

    return make_env(ENV, "mujoco")


# --- the study key and its bad input ------------------------------------------------------------


def test_the_default_backend_is_sb3_and_every_preset_keeps_it() -> None:
    assert {load_study(name).backend for name in PRESETS} == {"sb3"}
    assert parse_study({"backend": "sbx"}).backend == "sbx"
    assert 'backend = "sbx"' in parse_study({"backend": "sbx"}).to_toml()


@pytest.mark.parametrize(
    "value, closest", [("sbz", "sbx"), ("SB3", "sb3"), ("jax", "sbx"), ("pytorch", "sb3"), ("sbx-rl", "sbx")]
)
def test_an_unknown_backend_is_one_line_that_suggests_the_closest(value: str, closest: str) -> None:
    with pytest.raises(StudyError, match=rf"^study: backend: unknown value '{value}' \(did you mean '{closest}'\?\)"):
        parse_study({"backend": value})


def test_sbx_without_the_extra_is_one_line_saying_how_to_install_it_before_anything_is_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from shaprl_ray.training.sweep import sweep

    real = util.find_spec
    monkeypatch.setattr(util, "find_spec", lambda name, *a: None if name == "sbx" else real(name, *a))
    study = parse_study({"preset": "smoke", "backend": "sbx"})
    with pytest.raises(StudyError) as error:
        sweep(study, tmp_path / "out")
    assert "\n" not in str(error.value) and "pip install 'shaprl-ray[jax]'" in str(error.value)
    assert not (tmp_path / "out").exists()  # refused before the folder, the plan or Ray
    with pytest.raises(StudyError, match=r"\[jax\] extra"):
        backends.agent_class("sbx", "SAC")


def test_an_override_sbx_cannot_honour_is_refused_before_training() -> None:
    pytest.importorskip("sbx")
    with pytest.raises(StudyError, match=r"^sb3\.PPO\.clip_range_vf: not with backend = \"sbx\" \(SBX ignores it\)"):
        backends.check_backend("sbx", {"PPO": {"clip_range_vf": 0.2}})
    with pytest.raises(StudyError, match=r"^sb3\.SAC\.target_update_interval: SBX's SAC has no such argument"):
        backends.check_backend("sbx", {"SAC": {"target_update_interval": 2}})
    backends.check_backend("sbx", {"DDPG": {"action_noise_std": 0.1, "batch_size": 128}})


def test_a_folder_of_one_backend_refuses_a_study_of_the_other(tmp_path: Path) -> None:
    from shaprl_ray.store.results import ResultStore
    from shaprl_ray.training.sweep import plan_of

    study = parse_study({"preset": "smoke", "algorithms": ["PPO"], "tasks": [ENV]})
    store = ResultStore(tmp_path)
    plan_of(study, store)
    other = parse_study({"preset": "smoke", "algorithms": ["PPO"], "tasks": [ENV], "backend": "sbx"})
    with pytest.raises(StudyError, match=r"holds a different study \(backend is 'sb3' there, 'sbx' here\)"):
        plan_of(other, store)


# --- rows and the analysis ----------------------------------------------------------------------


def test_rows_written_before_the_backend_column_read_as_sb3_at_their_sb3_version() -> None:
    old = pa.table(
        {"trial_id": ["a", "b"], "provenance": ["shaprl-ray", "shap-rlrobo@x"], "sb3_version": ["2.4.0", None]}
    )
    table = migrate(old)
    assert table.column("backend").to_pylist() == ["sb3", "sb3"]
    assert table.column("backend_version").to_pylist() == ["2.4.0", None]
    assert table.column("jax_version").to_pylist() == [None, None]


def test_the_analysis_refuses_to_pool_backends_unless_asked() -> None:
    frame = pd.DataFrame(
        {
            "testbed": ["twin"] * 3,
            "train_steps": [1000] * 3,
            "eval_episodes": [5] * 3,
            "twin_version": ["2"] * 3,
            "backend": ["sb3", "sbx", "sbx"],
        }
    )
    with pytest.raises(DatasetError, match=r"different backends: sb3 \(1 rows\), sbx \(2 rows\);.*--pool backend"):
        pool(frame)
    assert pool(frame, ("backend",))["backend"].tolist() == ["sb3", "sbx", "sbx"]
    assert set(pool(frame.drop(columns="backend"))["backend"]) == {"sb3"}  # a dataset from before the column


# --- the SBX learners against SB3's -----------------------------------------------------------


def _sb3_networks(model: Any) -> dict[str, tuple[list[tuple[int, int]], set[str]]]:
    """Per network: its linear layers' (in, out) and its activations' names, read from SB3's modules."""
    import torch

    def read(*modules: Any) -> tuple[list[tuple[int, int]], set[str]]:
        layers, acts = [], set()
        for module in modules:
            for m in module.modules() if hasattr(module, "modules") else [module]:
                if isinstance(m, torch.nn.Linear):
                    layers.append((m.in_features, m.out_features))
                elif not list(m.children()) and not isinstance(m, (torch.nn.Flatten, torch.nn.Identity)):
                    acts.add(type(m).__name__.lower())
        return layers, acts

    p = model.policy
    if isinstance(model, (sb3.PPO, sb3.A2C)):
        return {
            "actor": read(p.mlp_extractor.policy_net, p.action_net),
            "critic": read(p.mlp_extractor.value_net, p.value_net),
        }
    if isinstance(model, sb3.SAC):
        return {"actor": read(p.actor.latent_pi, p.actor.mu, p.actor.log_std), "critic": read(p.critic.qf0)}
    return {"actor": read(p.actor.mu), "critic": read(p.critic.qf0)}


def _sbx_networks(model: Any) -> dict[str, tuple[list[tuple[int, int]], set[str]]]:
    """The same from SBX's parameter trees (a critic of the vectorised ones: the first)."""
    import jax

    p = model.policy

    def read(params: Any, extra: set[str] | None = None) -> tuple[list[tuple[int, int]], set[str]]:
        kernels = [
            leaf.shape[-2:] for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0] if "kernel" in str(path)
        ]
        return [tuple(k) for k in kernels], {p.activation_fn.__name__, *(extra or set())}

    critic = p.vf_state.params if hasattr(p, "vf_state") else p.qf_state.params
    tanh_output = (
        {"tanh"}
        if isinstance(model, sb3.common.off_policy_algorithm.OffPolicyAlgorithm)
        and not hasattr(model, "ent_coef_state")
        else set()
    )
    return {"actor": read(p.actor_state.params, tanh_output), "critic": read(critic)}


@pytest.mark.slow  # imports JAX and builds its networks
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_the_sbx_networks_have_sb3s_layers_and_activations(algorithm: str, sbx_agents: Any) -> None:
    env = _env()
    ours = _sbx_networks(sbx_agents.AGENTS[algorithm]("MlpPolicy", env, seed=0))
    theirs = _sb3_networks(getattr(sb3, algorithm)("MlpPolicy", env, seed=0))
    # SB3's SAC actor has its mean and log-std heads side by side; both are in the same order in each.
    assert ours == theirs


@pytest.mark.slow  # imports JAX and builds its networks
def test_the_sbx_networks_are_initialised_as_sb3s(sbx_agents: Any) -> None:
    import jax

    env = _env()
    ppo = sbx_agents.AGENTS["PPO"]("MlpPolicy", env, seed=0).policy
    hidden = np.asarray(ppo.actor_state.params["params"]["Dense_1"]["kernel"])
    np.testing.assert_allclose(hidden.T @ hidden, 2 * np.eye(64), atol=1e-4)  # orthogonal, gain sqrt(2)
    head = np.asarray(ppo.actor_state.params["params"]["Dense_2"]["kernel"])
    np.testing.assert_allclose(head.T @ head, 1e-4 * np.eye(1), atol=1e-8)  # gain 0.01
    value = np.asarray(ppo.vf_state.params["params"]["Dense_2"]["kernel"])
    np.testing.assert_allclose(value.T @ value, np.eye(1), atol=1e-5)  # gain 1
    assert not np.asarray(ppo.actor_state.params["params"]["Dense_0"]["bias"]).any()
    for algorithm in ("SAC", "DDPG"):
        policy = sbx_agents.AGENTS[algorithm]("MlpPolicy", env, seed=0).policy
        for path, leaf in jax.tree_util.tree_flatten_with_path(policy.qf_state.params)[0]:
            fan_in = {"Dense_0": 5, "Dense_1": 256 if algorithm == "SAC" else 400}.get(
                str(path[-2].key), 256 if algorithm == "SAC" else 300
            )
            bound = 1 / np.sqrt(fan_in)  # torch.nn.Linear's: weights and biases uniform in +-1/sqrt(fan_in)
            values = np.abs(np.asarray(leaf))
            assert values.max() <= bound and values.min() > 0, path  # biases too: not Flax's zeros
            assert values.size < 256 or values.max() > 0.95 * bound, path  # uniform up to the bound


@pytest.mark.slow  # imports JAX and builds its networks
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_the_sbx_constructors_take_sb3s_defaults(algorithm: str, sbx_agents: Any) -> None:
    def defaults(cls: Any) -> dict[str, Any]:
        return {
            k: p.default
            for k, p in inspect.signature(cls.__init__).parameters.items()
            if k not in ("self", "policy", "env")
        }

    ours, theirs = defaults(sbx_agents.AGENTS[algorithm]), defaults(getattr(sb3, algorithm))
    shared = set(ours) & set(theirs) - {"device"}  # JAX places its arrays itself
    assert {k: ours[k] for k in shared} == {k: theirs[k] for k in shared}
    # What SB3 has and SBX does not: docs/studies.md says each; the study refuses them as overrides.
    missing = {
        "PPO": {"stats_window_size"},
        "A2C": {"stats_window_size"},
        "DDPG": {"optimize_memory_usage"},
        "SAC": {"optimize_memory_usage", "target_update_interval"},
    }
    assert set(theirs) - set(ours) == missing[algorithm]


def _copy_torch(linears: list[Any]) -> list[dict[str, Any]]:
    return [{"kernel": m.weight.detach().numpy().T.copy(), "bias": m.bias.detach().numpy().copy()} for m in linears]


def _linears(module: Any) -> list[Any]:
    import torch

    return [m for m in module.modules() if isinstance(m, torch.nn.Linear)]


def _set_on_policy(ours: Any, theirs: Any) -> None:
    """Give the SBX actor-critic the SB3 one's parameters and rollout."""
    p = theirs.policy
    actor = dict(
        zip(
            ("Dense_0", "Dense_1", "Dense_2"),
            _copy_torch([*_linears(p.mlp_extractor.policy_net), p.action_net]),
            strict=True,
        )
    )
    actor["log_std"] = p.log_std.detach().numpy().copy()
    critic = dict(
        zip(
            ("Dense_0", "Dense_1", "Dense_2"),
            _copy_torch([*_linears(p.mlp_extractor.value_net), p.value_net]),
            strict=True,
        )
    )
    ours.policy.actor_state = ours.policy.actor_state.replace(params={"params": actor})
    ours.policy.vf_state = ours.policy.vf_state.replace(params={"params": critic})
    ours.rollout_buffer = copy.deepcopy(theirs.rollout_buffer)


def _collect(model: Any) -> None:
    from stable_baselines3.common.callbacks import BaseCallback

    class Nothing(BaseCallback):
        def _on_step(self) -> bool:
            return True

    model._setup_learn(model.n_steps, Nothing())
    callback = Nothing()
    callback.init_callback(model)
    model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)


@pytest.mark.slow
@pytest.mark.parametrize(
    "algorithm, kwargs",
    [
        ("A2C", {}),
        ("A2C", {"n_steps": 32, "gae_lambda": 0.95}),
        ("PPO", {"n_steps": 64, "batch_size": 32, "n_epochs": 2}),
    ],
    ids=["A2C", "A2C-longer", "PPO"],
)
def test_one_update_of_the_sbx_actor_critic_is_sb3s(algorithm: str, kwargs: dict[str, Any], sbx_agents: Any) -> None:
    # From the same parameters on the same rollout, SB3's update and the SBX agent's land on the
    # same parameters: A2C as PPO (ratio 1, no clipping), RMSprop as torch's, the gradient norm
    # clipped over both networks (the rollouts' returns make it bind here), the unbiased std.
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = DummyVecEnv([_env])
    theirs = getattr(sb3, algorithm)("MlpPolicy", env, seed=1, **kwargs)
    ours = sbx_agents.AGENTS[algorithm]("MlpPolicy", env, seed=1, **kwargs)
    _collect(theirs)
    _set_on_policy(ours, theirs)
    ours.set_logger(configure(None, []))
    for model in (theirs, ours):
        model._current_progress_remaining = 1.0
        np.random.seed(0)  # the rollout buffer's minibatch order
        model.train()
    p = theirs.policy
    after = _copy_torch(
        [*_linears(p.mlp_extractor.policy_net), p.action_net, *_linears(p.mlp_extractor.value_net), p.value_net]
    )
    mine = [ours.policy.actor_state.params["params"][f"Dense_{i}"] for i in range(3)]
    mine += [ours.policy.vf_state.params["params"][f"Dense_{i}"] for i in range(3)]
    moved = 0.0
    for a, b in zip(after, mine, strict=True):
        for key in ("kernel", "bias"):
            np.testing.assert_allclose(np.asarray(b[key]), a[key], atol=2e-6, rtol=1e-4)
    before = getattr(sb3, algorithm)("MlpPolicy", env, seed=1, **kwargs).policy
    moved = max(
        float(np.abs(x["kernel"] - y["kernel"]).max())
        for x, y in zip(
            after,
            _copy_torch(
                [
                    *_linears(before.mlp_extractor.policy_net),
                    before.action_net,
                    *_linears(before.mlp_extractor.value_net),
                    before.value_net,
                ]
            ),
            strict=True,
        )
    )
    assert moved > 1e-4  # the update moved the parameters, so the comparison compares something
    np.testing.assert_allclose(
        np.asarray(ours.policy.actor_state.params["params"]["log_std"]), p.log_std.detach().numpy(), atol=2e-6
    )


@pytest.mark.slow
def test_one_gradient_step_of_sbx_ddpg_is_sb3s(sbx_agents: Any) -> None:
    # DDPG's update draws no random numbers (no target policy noise): one step from the same
    # parameters on the same replay batch gives the same actor and critic. With plain SGD in both,
    # so the step is the gradient itself (Adam's first step is about +-lr whatever the gradient,
    # which would hide a wrong loss or order); Adam and its eps are SB3's by the defaults test.
    import optax
    from stable_baselines3.common.vec_env import DummyVecEnv

    env = DummyVecEnv([_env])
    lr = 1e-2
    theirs = sb3.DDPG("MlpPolicy", env, seed=1, learning_starts=0, batch_size=64, learning_rate=lr)
    ours = sbx_agents.AGENTS["DDPG"](
        "MlpPolicy",
        env,
        seed=1,
        learning_starts=0,
        batch_size=64,
        learning_rate=lr,
        policy_kwargs={"optimizer_class": optax.sgd},
    )
    theirs.learn(200)  # fills the replay buffer (and trains SB3's networks: copied next)
    names = ("Dense_0", "Dense_1", "Dense_2")
    actor = dict(zip(names, _copy_torch(_linears(theirs.actor.mu)), strict=True))
    target = dict(zip(names, _copy_torch(_linears(theirs.actor_target.mu)), strict=True))
    critic = {
        k: {n: v[None] for n, v in d.items()}
        for k, d in zip(names, _copy_torch(_linears(theirs.critic.qf0)), strict=True)
    }
    critic_target = {
        k: {n: v[None] for n, v in d.items()}
        for k, d in zip(names, _copy_torch(_linears(theirs.critic_target.qf0)), strict=True)
    }
    ours.policy.actor_state = ours.policy.actor_state.replace(
        params={"params": actor}, target_params={"params": target}
    )
    ours.policy.qf_state = ours.policy.qf_state.replace(
        params={"params": {"VmapContinuousCritic_0": critic}},
        target_params={"params": {"VmapContinuousCritic_0": critic_target}},
    )
    ours.replay_buffer = copy.deepcopy(theirs.replay_buffer)
    # Adam's moments start at zero in both: a fresh SB3 optimiser state for SB3's side too.
    import torch

    theirs.actor.optimizer = torch.optim.SGD(theirs.actor.parameters(), lr=lr)
    theirs.critic.optimizer = torch.optim.SGD(theirs.critic.parameters(), lr=lr)
    before = [_copy_torch(_linears(m)) for m in (theirs.actor.mu, theirs.critic.qf0)]
    theirs._n_updates = ours._n_updates = 0
    ours.set_logger(configure(None, []))
    for model in (theirs, ours):
        np.random.seed(0)  # the replay batch
        model.train(gradient_steps=1, batch_size=64)
    moved = 0.0
    for mine, module, old in (
        (ours.policy.actor_state.params["params"], theirs.actor.mu, before[0]),
        (ours.policy.qf_state.params["params"]["VmapContinuousCritic_0"], theirs.critic.qf0, before[1]),
    ):
        for name, expected, start in zip(names, _copy_torch(_linears(module)), old, strict=True):
            for key in ("kernel", "bias"):
                got = np.asarray(mine[name][key]).reshape(expected[key].shape)
                np.testing.assert_allclose(got - start[key], expected[key] - start[key], atol=1e-6, rtol=1e-3)
                moved = max(moved, float(np.abs(expected[key] - start[key]).max()))
    assert moved > 1e-4  # the step moved the parameters, so the comparison compares something


@pytest.mark.slow  # imports JAX and builds its networks
def test_one_xla_thread_per_trial_cpu() -> None:
    # In a fresh process: the backend starts with one compute thread, and one thread does the
    # work of a large matrix product; a second configuration asking for more is refused.
    pytest.importorskip("jax")
    code = """
import os, time
from pathlib import Path
from shaprl_ray.training.backends import configure_jax, xla_pool_threads
configure_jax(1)
import jax, jax.numpy as jnp
def cpu():
    out = {}
    for t in Path("/proc/self/task").iterdir():
        out[t.name] = sum(int(v) for v in (t / "stat").read_text().rsplit(")", 1)[1].split()[11:13])
    return out
x = jnp.ones((768, 768)); f = jax.jit(lambda a: (a @ a @ a).sum()); f(x).block_until_ready()
before = cpu()
for _ in range(60): f(x).block_until_ready()
used = sorted((v - before.get(k, 0) for k, v in cpu().items()), reverse=True)
try:
    configure_jax(2)
    refused = False
except RuntimeError:
    refused = True
print(xla_pool_threads(), used[0], sum(used), len(os.sched_getaffinity(0)), refused)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    pool, top, total, cores, refused = int(out[0]), int(out[1]), int(out[2]), int(out[3]), out[4] == "True"
    assert pool == 1
    assert top >= 0.9 * total, (top, total)  # one thread did (nearly) all of it
    assert cores == len(__import__("os").sched_getaffinity(0))  # the process keeps all its cores
    assert refused


@pytest.mark.slow
def test_a_smoke_sweep_with_sbx_trains_every_algorithm_and_its_rows_say_sbx(tmp_path: Path) -> None:
    from shaprl_ray.store.results import ResultStore, read_results
    from shaprl_ray.training.sweep import RunOptions, sweep

    study = parse_study(
        {
            "preset": "smoke",
            "name": "smoke-sbx",
            "backend": "sbx",
            "tasks": [ENV],
            "directions": ["mj2pb"],
            "train_steps": 300,
            "eval_episodes": 1,
            "save_models": True,
        }
    )
    summary = sweep(study, tmp_path, RunOptions(progress="off"))
    assert summary.ok == 4, read_results(tmp_path)[["algorithm", "error"]]
    rows = read_results(tmp_path)
    assert sorted(rows["algorithm"]) == sorted(ALGORITHMS)
    assert set(rows["backend"]) == {"sbx"} and rows["jax_version"].notna().all()
    assert rows["backend_version"].notna().all() and rows["model_path"].notna().all()
    # A saved SBX policy loads back (shaprl watch, shaprl sensitivity) as the SBX agent that wrote it.
    from shaprl_ray.training.policy_sensitivity import load_model

    backends.configure_jax(1)
    sac = rows.set_index("algorithm").loc["SAC"]
    model = load_model(ResultStore(tmp_path).model_location(sac["model_path"]), study_dir=tmp_path)
    assert type(model).__module__ == "shaprl_ray.training.sbx_agents"
    assert model.predict(np.zeros(4, np.float32), deterministic=True)[0].shape == (1,)
