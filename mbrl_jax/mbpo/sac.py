"""SAC from brax's own pieces: `brax.training.agents.sac` networks and losses, brax's
`gradient_update_fn`, running_statistics for the observation normalizer, and SAC's update step as
brax's `sgd_step` writes it (alpha, then critic, then actor, then the Polyak target).

What is not brax's: brax's `train` owns its env loop and replay buffer, so MBPO cannot call it;
`update` here is its `sgd_step` without the pmap axis, so it runs under `vmap` over packed runs.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from brax.training import gradients, types
from brax.training.acme import running_statistics, specs
from brax.training.agents.sac import losses as sac_losses
from brax.training.agents.sac import networks as sac_networks
from flax import struct

from mbrl_jax.configs.mbpo import SACConfig


@struct.dataclass
class SACState:
  """What brax's SAC `TrainingState` holds, less its step counters (MBPO's loop counts steps)."""

  policy_params: Any
  policy_opt: Any
  q_params: Any
  q_opt: Any
  target_q_params: Any
  log_alpha: jax.Array  # scalar
  alpha_opt: Any
  normalizer: running_statistics.RunningStatisticsState


class Batch(NamedTuple):
  """SAC transitions, [B] leading (brax's `Transition` is built from it)."""

  obs: jax.Array  # [B, O]
  action: jax.Array  # [B, A], in [-1, 1]
  reward: jax.Array  # [B]
  discount: jax.Array  # [B], 0 where the episode terminated
  next_obs: jax.Array  # [B, O]
  truncation: jax.Array  # [B], 1 where the episode was cut by its time limit (no bootstrap target)


class SACParams(NamedTuple):
  """A run's SAC settings as data (the config fields marked `packed`): scalars, [R] for R packed runs."""

  learning_rate: jax.Array  # Adam step size of the policy and the Q networks
  discounting: jax.Array
  tau: jax.Array
  reward_scaling: jax.Array


def sac_params(config: SACConfig) -> SACParams:
  return SACParams(*(jnp.float32(getattr(config, f)) for f in SACParams._fields))


class SAC(NamedTuple):
  networks: Any  # brax's SACNetworks
  init: Any  # (key, SACParams) -> SACState
  update: Any  # (SACState, Batch, key, SACParams) -> (SACState, {'critic_loss', 'actor_loss', 'alpha_loss', 'alpha'})
  observe: Any  # (SACState, obs [N, O]) -> SACState with the normalizer updated
  act: Any  # (SACState, obs [..., O], key, deterministic: bool) -> action [..., A]
  losses: Any  # (SACParams) -> brax's (alpha_loss, critic_loss, actor_loss)


def to_transition(b: Batch) -> types.Transition:
  return types.Transition(
    observation=b.obs, action=b.action, reward=b.reward, discount=b.discount, next_observation=b.next_obs,
    extras={"state_extras": {"truncation": b.truncation}, "policy_extras": {}},
  )  # fmt: skip


def make_sac(config: SACConfig, obs_size: int, action_size: int) -> SAC:
  """Pure SAC functions for one run (vmap them over packed runs, jit at the call site)."""
  nets = sac_networks.make_sac_networks(
    obs_size,
    action_size,
    preprocess_observations_fn=running_statistics.normalize,
    hidden_layer_sizes=config.hidden_sizes,
  )
  # The step size lives in the optimizer states and the other settings are traced, so that runs
  # with different settings share one program (brax's make_losses closes over plain numbers).
  losses = lambda p: sac_losses.make_losses(nets, p.reward_scaling, p.discounting, action_size)  # noqa: E731
  # Only the step size is traced: optax.adam's other arguments stay Python numbers, as in brax's.
  adam = optax.inject_hyperparams(optax.adam, static_args=("b1", "b2", "eps", "eps_root"))(learning_rate=config.learning_rate)  # fmt: skip
  alpha_opt = optax.adam(3e-4)

  def adam_init(params, lr):
    state = adam.init(params)
    return state._replace(hyperparams={**state.hyperparams, "learning_rate": jnp.asarray(lr, jnp.float32)})

  def init(key: jax.Array, p: SACParams) -> SACState:
    key_policy, key_q = jax.random.split(key)
    policy_params, q_params = nets.policy_network.init(key_policy), nets.q_network.init(key_q)
    log_alpha = jnp.zeros((), jnp.float32)
    return SACState(
      policy_params=policy_params, policy_opt=adam_init(policy_params, p.learning_rate), q_params=q_params,
      q_opt=adam_init(q_params, p.learning_rate), target_q_params=q_params, log_alpha=log_alpha,
      alpha_opt=alpha_opt.init(log_alpha), normalizer=running_statistics.init_state(specs.Array((obs_size,), jnp.dtype("float32"))),
    )  # fmt: skip

  def update(s: SACState, batch: Batch, key: jax.Array, p: SACParams):
    """brax's `sgd_step` on one batch."""
    alpha_loss_fn, critic_loss_fn, actor_loss_fn = losses(p)
    alpha_update = gradients.gradient_update_fn(alpha_loss_fn, alpha_opt, pmap_axis_name=None)
    critic_update = gradients.gradient_update_fn(critic_loss_fn, adam, pmap_axis_name=None)
    actor_update = gradients.gradient_update_fn(actor_loss_fn, adam, pmap_axis_name=None)
    t = to_transition(batch)
    key_alpha, key_critic, key_actor = jax.random.split(key, 3)
    alpha_loss, log_alpha, alpha_state = alpha_update(
      s.log_alpha, s.policy_params, s.normalizer, t, key_alpha, optimizer_state=s.alpha_opt
    )
    alpha = jnp.exp(s.log_alpha)
    critic_loss, q_params, q_state = critic_update(
      s.q_params, s.policy_params, s.normalizer, s.target_q_params, alpha, t, key_critic, optimizer_state=s.q_opt
    )
    actor_loss, policy_params, policy_state = actor_update(
      s.policy_params, s.normalizer, s.q_params, alpha, t, key_actor, optimizer_state=s.policy_opt
    )
    target = jax.tree.map(lambda x, y: x * (1 - p.tau) + y * p.tau, s.target_q_params, q_params)
    new = s.replace(
      policy_params=policy_params, policy_opt=policy_state, q_params=q_params, q_opt=q_state,
      target_q_params=target, log_alpha=log_alpha, alpha_opt=alpha_state,
    )  # fmt: skip
    metrics = {
      "critic_loss": critic_loss,
      "actor_loss": actor_loss,
      "alpha_loss": alpha_loss,
      "alpha": jnp.exp(log_alpha),
    }
    return new, metrics

  def observe(s: SACState, obs: jax.Array) -> SACState:
    return s.replace(normalizer=running_statistics.update(s.normalizer, obs))

  make_policy = sac_networks.make_inference_fn(nets)

  def act(s: SACState, obs: jax.Array, key: jax.Array, deterministic: bool = False) -> jax.Array:
    return make_policy((s.normalizer, s.policy_params), deterministic=deterministic)(obs, key)[0]

  return SAC(networks=nets, init=init, update=update, observe=observe, act=act, losses=losses)
