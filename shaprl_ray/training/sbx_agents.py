"""SBX's learners (Stable Baselines Jax, ``sbx-rl``) built as Stable-Baselines3 builds its own.

SBX keeps SB3's API, rollout and replay buffers and environment loop, and compiles the gradient
update with JAX. Its defaults differ from SB3's in places; every class here is SBX's algorithm with
SB3's constructor defaults and SB3's networks, so that a study's ``backend`` changes the library
and nothing else:

=========  ===========================================================================================
algorithm  what differs from SBX's own class
=========  ===========================================================================================
PPO        SB3's initialisation (orthogonal: gain sqrt(2) in the hidden layers, 0.01 for the action
           mean, 1 for the value; zero biases; SBX: Flax's LeCun normal); the gradient norm clipped
           over actor and critic together, as SB3's one optimiser does (SBX: each network on its
           own); advantages normalised with the unbiased std, as torch's ``std()``
A2C        SBX has none: SBX's PPO run as SB3's A2C (:class:`A2C`)
SAC        SB3's initialisation (``torch.nn.Linear``'s: uniform in +-1/sqrt(fan_in), biases too)
DDPG       SB3's network sizes ([400, 300]; SBX: [256, 256]), one learning rate for actor and critic
           (SB3's 1e-3; SBX: 3e-4 and 1e-3), SB3's initialisation, SB3's critic loss (the mean
           squared error; SBX: half of it)
=========  ===========================================================================================

What stays SBX's own, measured by ``analysis/backend_equivalence.py``: the random number streams
(JAX's, not torch's), SAC's squashed Gaussian (TensorFlow Probability's exact tanh Jacobian; SB3
adds 1e-6 inside its logarithm), and DDPG's target networks, which SBX moves towards the online
ones after the critic's step and before the actor's (SB3: after both).

Importing this module imports JAX; :func:`shaprl_ray.training.backends.configure_jax` must have
run first in a trial's process, or JAX sizes its thread pool to every core.

The module's length is four learners built in SBX at SB3's defaults, each argument mapped and
each difference between the two libraries named where it is made.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from functools import partial
from typing import Any, ClassVar

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
import sbx
import tensorflow_probability.substrates.jax as tfp
from flax.training.train_state import TrainState
from sbx.common.distributions import TanhTransformedDistribution
from sbx.common.policies import ContinuousCritic as SBXContinuousCritic
from sbx.common.type_aliases import RLTrainState
from sbx.ppo.policies import PPOPolicy
from sbx.sac.policies import SACPolicy as SBXSACPolicy
from sbx.td3.policies import TD3Policy
from stable_baselines3.common.type_aliases import Schedule

tfd = tfp.distributions
Activation = Callable[[jnp.ndarray], jnp.ndarray]


def _uniform(bound: float) -> Callable[..., jnp.ndarray]:
    def init(key: jax.Array, shape: Sequence[int], dtype: Any = jnp.float32) -> jnp.ndarray:
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


def dense(features: int, fan_in: int, gain: float | None = None) -> nn.Dense:
    """A linear layer initialised as SB3 initialises it.

    :param fan_in: its input width
    :param gain: orthogonal weights of this gain and zero biases (SB3's ``ortho_init``); None:
        ``torch.nn.Linear``'s default, weights and biases uniform in +-1/sqrt(fan_in)
    """
    if gain is not None:
        return nn.Dense(features, kernel_init=nn.initializers.orthogonal(gain), bias_init=nn.initializers.zeros)
    bound = 1 / math.sqrt(fan_in)
    return nn.Dense(features, kernel_init=_uniform(bound), bias_init=_uniform(bound))


def _mlp(x: jnp.ndarray, net_arch: Sequence[int], activation_fn: Activation, gain: float | None) -> jnp.ndarray:
    """SB3's ``create_mlp`` hidden layers, each followed by the activation."""
    for units in net_arch:
        x = activation_fn(dense(units, x.shape[-1], gain)(x))
    return x


# --- PPO and A2C: SB3's ActorCriticPolicy ------------------------------------------------------


class ActorCriticActor(nn.Module):
    """SB3's ``ActorCriticPolicy`` policy side for a Box action space: an MLP, a linear action mean
    and a state-independent log standard deviation (a diagonal Gaussian)."""

    action_dim: int
    net_arch: Sequence[int]
    log_std_init: float = 0.0
    activation_fn: Activation = nn.tanh
    ortho_init: bool = True
    features_extractor: None = None

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> tfd.Distribution:  # type: ignore[name-defined]
        gain = math.sqrt(2) if self.ortho_init else None
        x = _mlp(x.reshape((x.shape[0], -1)), self.net_arch, self.activation_fn, gain)
        mean = dense(self.action_dim, x.shape[-1], 0.01 if self.ortho_init else None)(x)
        log_std = self.param("log_std", nn.initializers.constant(self.log_std_init), (self.action_dim,))
        return tfd.MultivariateNormalDiag(loc=mean, scale_diag=jnp.exp(log_std))


class ActorCriticCritic(nn.Module):
    """SB3's ``ActorCriticPolicy`` value side: an MLP and a linear value."""

    net_arch: Sequence[int]
    activation_fn: Activation = nn.tanh
    ortho_init: bool = True
    features_extractor: None = None

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        gain = math.sqrt(2) if self.ortho_init else None
        x = _mlp(x.reshape((x.shape[0], -1)), self.net_arch, self.activation_fn, gain)
        return dense(1, x.shape[-1], 1.0 if self.ortho_init else None)(x)


class ActorCriticPolicy(PPOPolicy):
    """SBX's PPO policy with SB3's ``MlpPolicy`` networks: [64, 64] tanh for the actor and for the
    critic, orthogonal initialisation (``ortho_init=True``), ``log_std_init=0``, Adam with eps 1e-5."""

    def __init__(
        self,
        observation_space: Any,
        action_space: Any,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        ortho_init: bool = True,
        **kwargs: Any,
    ) -> None:
        kwargs.setdefault("actor_class", ActorCriticActor)
        kwargs.setdefault("critic_class", partial(ActorCriticCritic, ortho_init=ortho_init))
        super().__init__(observation_space, action_space, lr_schedule, net_arch, ortho_init, **kwargs)


@partial(jax.jit, static_argnames=["normalize_advantage", "share_features_extractor"])
def _actor_critic_update(
    actor_state: TrainState,
    vf_state: TrainState,
    observations: jnp.ndarray,
    actions: jnp.ndarray,
    advantages: jnp.ndarray,
    returns: jnp.ndarray,
    old_log_prob: jnp.ndarray,
    clip_range: float,
    ent_coef: float,
    vf_coef: float,
    max_grad_norm: float,
    normalize_advantage: bool = True,
    share_features_extractor: bool = False,
) -> tuple[tuple[TrainState, TrainState], tuple[jnp.ndarray, ...]]:
    """One PPO minibatch step as SB3's ``PPO.train`` takes it: SBX's losses, with SB3's unbiased
    advantage std and its clipping of the gradients' global norm over both networks at once."""
    if share_features_extractor:
        raise NotImplementedError("the SB3-matched policies share no features extractor")
    if normalize_advantage and len(advantages) > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std(ddof=1) + 1e-8)

    def actor_loss(params: Any) -> tuple[jnp.ndarray, tuple[jnp.ndarray, ...]]:
        dist = actor_state.apply_fn(params, observations)
        log_prob = dist.log_prob(actions)
        ratio = jnp.exp(log_prob - old_log_prob)
        clipped = jnp.clip(ratio, 1 - clip_range, 1 + clip_range)
        policy_loss = -jnp.minimum(advantages * ratio, advantages * clipped).mean()
        entropy_loss = -jnp.mean(dist.entropy())
        return policy_loss + ent_coef * entropy_loss, (ratio, policy_loss, entropy_loss)

    def critic_loss(params: Any) -> jnp.ndarray:
        values = vf_state.apply_fn(params, observations).flatten()
        return vf_coef * ((returns - values) ** 2).mean()

    (pg_loss, (ratio, policy_loss, entropy_loss)), actor_grads = jax.value_and_grad(actor_loss, has_aux=True)(
        actor_state.params
    )
    vf_loss, vf_grads = jax.value_and_grad(critic_loss)(vf_state.params)
    # torch.nn.utils.clip_grad_norm_ over every parameter of the policy; each network's own clip in
    # its optimiser chain (SBX's) then finds its share below the bound and passes it unchanged.
    scale = jnp.minimum(1.0, max_grad_norm / (optax.global_norm((actor_grads, vf_grads)) + 1e-6))
    actor_state = actor_state.apply_gradients(grads=jax.tree.map(lambda g: g * scale, actor_grads))
    vf_state = vf_state.apply_gradients(grads=jax.tree.map(lambda g: g * scale, vf_grads))
    return (actor_state, vf_state), (pg_loss, policy_loss, entropy_loss, vf_loss, ratio)


class PPO(sbx.PPO):
    """SBX's PPO with SB3's ``MlpPolicy`` and SB3's update (see the module docstring); its constructor
    defaults are SB3's PPO's (SBX's own already are: ``n_steps=2048``, ``batch_size=64``,
    ``n_epochs=10``, ``gae_lambda=0.95``, ``clip_range=0.2``, ``max_grad_norm=0.5``, ...)."""

    policy_aliases: ClassVar[dict[str, type[PPOPolicy]]] = {"MlpPolicy": ActorCriticPolicy}

    def _one_update(self, **batch: Any) -> Any:  # type: ignore[override]
        return _actor_critic_update(max_grad_norm=self.max_grad_norm, **batch)


def torch_rmsprop(learning_rate: float, alpha: float = 0.99, eps: float = 1e-5) -> optax.GradientTransformation:
    """RMSprop as ``torch.optim.RMSprop`` computes it (eps added outside the square root, no
    momentum, the average starting at 0): SB3's A2C optimiser, ``alpha=0.99``, ``eps=rms_prop_eps``."""
    return optax.rmsprop(learning_rate, decay=alpha, eps=eps, eps_in_sqrt=False)


class A2C(PPO):
    """SB3's A2C, as SBX's PPO run to be it; SBX has no A2C of its own.

    Its arguments and defaults are SB3's ``A2C``'s (``n_steps=5``, ``gae_lambda=1.0``,
    ``normalize_advantage=False``, ``max_grad_norm=0.5``, RMSprop with ``alpha=0.99`` and
    ``eps=rms_prop_eps=1e-5``, [64, 64] tanh networks). Run as PPO, that is: one epoch, the whole
    rollout (``n_steps`` x environments) as one batch, so one gradient step per rollout taken from
    the parameters that collected it; there the probability ratio is 1 and the gradient of PPO's
    objective, ``A * grad ratio``, is A2C's ``A * grad log pi``; the clip range is infinite, so no
    clipping ever applies. The value loss (``vf_coef`` x MSE), the entropy term and the joint
    gradient clipping are A2C's too. ``tests/test_backends.py`` checks one update against SB3's.
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        learning_rate: float | Schedule = 7e-4,
        n_steps: int = 5,
        gamma: float = 0.99,
        gae_lambda: float = 1.0,
        ent_coef: float = 0.0,
        vf_coef: float = 0.5,
        max_grad_norm: float = 0.5,
        rms_prop_eps: float = 1e-5,
        use_rms_prop: bool = True,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        rollout_buffer_class: Any = None,
        rollout_buffer_kwargs: dict[str, Any] | None = None,
        normalize_advantage: bool = False,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        policy_kwargs = dict(policy_kwargs or {})
        if use_rms_prop and "optimizer_class" not in policy_kwargs:
            policy_kwargs["optimizer_class"] = torch_rmsprop
            policy_kwargs["optimizer_kwargs"] = {"alpha": 0.99, "eps": rms_prop_eps}
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            batch_size=n_steps,  # the whole rollout: set below, once the number of environments is known
            n_epochs=1,
            gamma=gamma,
            gae_lambda=gae_lambda,
            clip_range=math.inf,
            normalize_advantage=normalize_advantage,
            ent_coef=ent_coef,
            vf_coef=vf_coef,
            max_grad_norm=max_grad_norm,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            rollout_buffer_class=rollout_buffer_class,
            rollout_buffer_kwargs=rollout_buffer_kwargs,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self.batch_size = self.n_steps * self.n_envs
        if _init_setup_model:
            self._setup_model()


# --- SAC and DDPG: SB3's off-policy networks ------------------------------------------------------


class ContinuousCritic(SBXContinuousCritic):
    """SB3's ``ContinuousCritic`` Q-network: an MLP of (observation, action), ``torch.nn.Linear``'s
    initialisation."""

    @nn.compact
    def __call__(self, x: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
        x = jnp.concatenate([x.reshape((x.shape[0], -1)), action], -1)
        for units in self.net_arch:
            x = dense(units, x.shape[-1])(x)
            if self.dropout_rate is not None and self.dropout_rate > 0:
                x = nn.Dropout(rate=self.dropout_rate)(x, deterministic=False)
            if self.use_layer_norm:
                x = nn.LayerNorm()(x)
            x = self.activation_fn(x)
        return dense(self.output_dim, x.shape[-1])(x)


class VectorCritic(nn.Module):
    """``n_critics`` independent :class:`ContinuousCritic` (SB3's ``n_critics`` Q-networks), vectorised."""

    net_arch: Sequence[int]
    use_layer_norm: bool = False
    dropout_rate: float | None = None
    n_critics: int = 2
    activation_fn: Activation = nn.relu
    output_dim: int = 1

    @nn.compact
    def __call__(self, obs: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
        critics = nn.vmap(
            ContinuousCritic,
            variable_axes={"params": 0},
            split_rngs={"params": True, "dropout": True},
            in_axes=None,
            out_axes=0,
            axis_size=self.n_critics,
        )
        return critics(
            use_layer_norm=self.use_layer_norm,
            dropout_rate=self.dropout_rate,
            net_arch=self.net_arch,
            activation_fn=self.activation_fn,
            output_dim=self.output_dim,
        )(obs, action)


class SquashedGaussianActor(nn.Module):
    """SB3's SAC ``Actor``: an MLP, a linear mean and a linear log std clipped to [-20, 2], squashed
    by tanh; ``torch.nn.Linear``'s initialisation."""

    net_arch: Sequence[int]
    action_dim: int
    log_std_min: float = -20
    log_std_max: float = 2
    activation_fn: Activation = nn.relu

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> tfd.Distribution:  # type: ignore[name-defined]
        x = _mlp(x.reshape((x.shape[0], -1)), self.net_arch, self.activation_fn, None)
        mean = dense(self.action_dim, x.shape[-1])(x)
        log_std = jnp.clip(dense(self.action_dim, x.shape[-1])(x), self.log_std_min, self.log_std_max)
        return TanhTransformedDistribution(tfd.MultivariateNormalDiag(loc=mean, scale_diag=jnp.exp(log_std)))


class SACPolicy(SBXSACPolicy):
    """SBX's SAC policy with SB3's networks: [256, 256] ReLU actor and two [256, 256] ReLU critics."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("actor_class", SquashedGaussianActor)
        kwargs.setdefault("vector_critic_class", VectorCritic)
        super().__init__(*args, **kwargs)


class SAC(sbx.SAC):
    """SBX's SAC with SB3's networks; its constructor defaults are SB3's SAC's (SBX's own already
    are: ``learning_starts=100``, ``batch_size=256``, ``train_freq=1``, ``gradient_steps=1``,
    ``ent_coef="auto"``, ``target_entropy="auto"``, one learning rate for actor, critics and
    entropy coefficient)."""

    policy_aliases: ClassVar[dict[str, type[SBXSACPolicy]]] = {"MlpPolicy": SACPolicy}


class DeterministicActor(nn.Module):
    """SB3's TD3/DDPG ``Actor``: an MLP and a linear layer squashed by tanh; ``torch.nn.Linear``'s
    initialisation."""

    net_arch: Sequence[int]
    action_dim: int
    activation_fn: Activation = nn.relu

    @nn.compact
    def __call__(self, x: jnp.ndarray) -> jnp.ndarray:
        x = _mlp(x.reshape((x.shape[0], -1)), self.net_arch, self.activation_fn, None)
        return nn.tanh(dense(self.action_dim, x.shape[-1])(x))


class DDPGPolicy(TD3Policy):
    """SBX's TD3/DDPG policy with SB3's networks: [400, 300] ReLU for the actor and the critic."""

    def __init__(
        self,
        observation_space: Any,
        action_space: Any,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        **kwargs: Any,
    ) -> None:
        net_arch = [400, 300] if net_arch is None else net_arch
        super().__init__(observation_space, action_space, lr_schedule, net_arch, **kwargs)

    def build(self, key: jax.Array, lr_schedule: Schedule, qf_learning_rate: float) -> jax.Array:
        """SBX's ``TD3Policy.build`` with this module's actor and critic; targets start as copies."""
        key, actor_key, qf_key, dropout_key = jax.random.split(key, 4)
        key, self.key = jax.random.split(key, 2)
        obs = jnp.array([self.observation_space.sample()])
        action = jnp.array([self.action_space.sample()])
        action_dim = int(np.prod(self.action_space.shape))
        self.actor = DeterministicActor(  # type: ignore[assignment]
            net_arch=self.net_arch_pi, action_dim=action_dim, activation_fn=self.activation_fn
        )
        actor_params = self.actor.init(actor_key, obs)
        self.actor_state = RLTrainState.create(
            apply_fn=self.actor.apply,
            params=actor_params,
            target_params=actor_params,
            tx=self.optimizer_class(learning_rate=lr_schedule(1), **self.optimizer_kwargs),  # type: ignore[call-arg]
        )
        self.qf = VectorCritic(  # type: ignore[assignment]
            dropout_rate=self.dropout_rate,
            use_layer_norm=self.layer_norm,
            net_arch=self.net_arch_qf,
            n_critics=self.n_critics,
            activation_fn=self.activation_fn,
        )
        qf_params = self.qf.init({"params": qf_key, "dropout": dropout_key}, obs, action)
        self.qf_state = RLTrainState.create(
            apply_fn=self.qf.apply,
            params=qf_params,
            target_params=qf_params,
            tx=self.optimizer_class(learning_rate=qf_learning_rate, **self.optimizer_kwargs),  # type: ignore[call-arg]
        )
        self.actor.apply = jax.jit(self.actor.apply)  # type: ignore[method-assign]
        self.qf.apply = jax.jit(self.qf.apply, static_argnames=("dropout_rate", "use_layer_norm"))  # type: ignore[method-assign]
        return key


class DDPG(sbx.DDPG):
    """SBX's DDPG with SB3's networks, SB3's critic loss and SB3's DDPG defaults:
    ``learning_rate=1e-3`` for the actor and the critic alike (SBX: 3e-4 and 1e-3),
    ``learning_starts=100``, ``batch_size=256``, ``train_freq=1``, ``gradient_steps=1``, one critic,
    no target policy noise, no action noise."""

    policy_aliases: ClassVar[dict[str, type[TD3Policy]]] = {"MlpPolicy": DDPGPolicy}

    def __init__(
        self,
        policy: Any,
        env: Any,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: Any = None,
        replay_buffer_class: Any = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        n_steps: int = 1,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            qf_learning_rate=None,  # the critic's is the actor's, as in SB3
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            n_steps=n_steps,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=_init_setup_model,
        )

    @staticmethod
    @jax.jit
    def update_critic(
        actor_state: RLTrainState,
        qf_state: RLTrainState,
        observations: jax.Array,
        actions: jax.Array,
        next_observations: jax.Array,
        rewards: jax.Array,
        dones: jax.Array,
        discounts: jax.Array,
        target_policy_noise: float,
        target_noise_clip: float,
        key: jax.Array,
    ) -> tuple[RLTrainState, jax.Array, jax.Array]:
        """SBX's TD3 critic step with SB3's TD3/DDPG loss: the sum over critics of the mean squared
        error (SBX halves it, as SB3 does for SAC only; under Adam a constant factor is all but
        invisible, but it is SB3's gradient that is wanted)."""
        key, noise_key, dropout_key_target, dropout_key_current = jax.random.split(key, 4)
        next_actions = actor_state.apply_fn(actor_state.target_params, next_observations)
        noise = jnp.clip(
            jax.random.normal(noise_key, actions.shape) * target_policy_noise, -target_noise_clip, target_noise_clip
        )
        next_actions = jnp.clip(next_actions + noise, -1.0, 1.0)
        next_q = qf_state.apply_fn(
            qf_state.target_params, next_observations, next_actions, rngs={"dropout": dropout_key_target}
        )
        target = rewards[:, None] + (1 - dones[:, None]) * discounts[:, None] * jnp.min(next_q, axis=0)

        def mse_loss(params: Any, dropout_key: jax.Array) -> jax.Array:
            current_q = qf_state.apply_fn(params, observations, actions, rngs={"dropout": dropout_key})
            return ((target - current_q) ** 2).mean(axis=1).sum()

        loss, grads = jax.value_and_grad(mse_loss)(qf_state.params, dropout_key_current)
        return qf_state.apply_gradients(grads=grads), loss, key


AGENTS: dict[str, type[Any]] = {"PPO": PPO, "A2C": A2C, "DDPG": DDPG, "SAC": SAC}


def nonfinite_parameter(model: Any) -> str | None:
    """The path of the first parameter of ``model``'s networks that holds a NaN or an infinity; None
    when all are finite."""
    states = {name: getattr(model.policy, name, None) for name in ("actor_state", "vf_state", "qf_state")}
    for name, state in states.items():
        if state is None:
            continue
        for path, leaf in jax.tree_util.tree_flatten_with_path(state.params)[0]:
            if not bool(jnp.isfinite(leaf).all()):
                return name + jax.tree_util.keystr(path)
    return None
