"""Fitting PPO's value network to a policy's own λ-returns before PPO fine-tunes that policy.

brax's PPO starts from `restore_params` = (normalizer, policy, value). With a random value network
its first advantage estimates are noise, and the first updates move the distilled policy in random
directions. `make_fit` rolls the policy out in the batched env as PPO will (actions sampled from the
tanh-Gaussian), computes brax PPO's own value targets on them (`ppo.losses.compute_gae`: the same
discount, λ and reward scaling), and regresses the value network onto them, recomputing the targets
with the improved network between rounds (fitted λ-returns, not Monte-Carlo returns with a random
bootstrap). The policy and the normalizer are left as they are.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax
from brax.training.agents.ppo import losses as ppo_losses
from brax.training.agents.ppo import networks as ppo_networks

from mbrl_jax import envs, rollout
from mbrl_jax.configs import CriticConfig, PPOConfig
from mbrl_jax.distill import PolicyParams


class CriticMetrics(NamedTuple):
  loss: jax.Array  # [rounds] mean squared error to the round's targets after its epochs (training envs)
  explained_variance: jax.Array  # [rounds] 1 - Var(target - V) / Var(target), held-out envs
  returns: jax.Array  # [E] undiscounted return of each sampled episode (the stochastic policy's)
  lengths: jax.Array  # [E] steps each episode lasted: the real env steps the fit cost are their sum


def sampling_policy(networks: ppo_networks.PPONetworks) -> rollout.PolicyFn:
  """Actions sampled from the policy's tanh-Gaussian, as PPO collects them; params are PolicyParams."""

  def policy(params: PolicyParams, obs, key, state):
    logits = networks.policy_network.apply(params.normalizer, params.policy, obs)
    return networks.parametric_action_distribution.sample(logits, key), state, ()

  return policy


def make_fit(config: CriticConfig, ppo: PPOConfig, networks: ppo_networks.PPONetworks, env, episode_length: int):
  """Returns fit(params: PolicyParams, key) -> (PolicyParams with a fitted value, CriticMetrics).

  E = `config.episodes` episodes of T = `episode_length` steps; the first ceil(E / 4) envs are held
  out (their explained variance is reported, they are never trained on). Every round: values of all
  T + 1 states, targets vs [T, E] from compute_gae, then `config.epochs` epochs of minibatches of
  `config.batch_size` states (one `lax.scan` over rounds, epochs and minibatches).
  """
  run = rollout.make_rollout(env, sampling_policy(networks), episode_length)
  optimizer = optax.adam(config.learning_rate)
  held_out = -(-config.episodes // 4)

  def fit(params: PolicyParams, key):
    reset_key, roll_key, key = jax.random.split(key, 3)
    out = run(params, envs.reset_batch(env, reset_key, config.episodes), (), roll_key)
    t = out.transitions
    alive = rollout.alive_mask(t)  # [T, E]
    final_alive = alive[-1] & (out.env_state.done <= 0)
    # An episode terminates at its last living step; the steps after it count nowhere.
    termination = (alive & ~jnp.concatenate([alive[1:], final_alive[None]])).astype(jnp.float32)
    rewards = jnp.where(alive, t.reward, 0.0) * ppo.reward_scaling
    obs = jnp.concatenate([t.obs, t.next_obs[-1:]])  # [T + 1, E, O]
    train_w = (alive & (jnp.arange(config.episodes) >= held_out)).astype(jnp.float32)
    flat_obs = t.obs.reshape(-1, t.obs.shape[-1])
    flat_w = train_w.reshape(-1)
    n = flat_obs.shape[0]
    batch = min(config.batch_size, n)
    steps = max(1, int(n * (1 - held_out / config.episodes)) // batch)

    def values(value_params, x):
      return networks.value_network.apply(params.normalizer, value_params, x)

    def one_round(carry, round_key):
      value_params, opt_state = carry
      v = values(value_params, obs)
      targets, _ = ppo_losses.compute_gae(
        truncation=jnp.zeros_like(rewards),
        termination=termination,
        rewards=rewards,
        values=v[:-1],
        bootstrap_value=v[-1],
        lambda_=ppo.gae_lambda,
        discount=ppo.discounting,
      )
      flat_targets = targets.reshape(-1)

      def mse(value_params, ix):
        w = flat_w[ix]
        err = values(value_params, flat_obs[ix]) - flat_targets[ix]
        return jnp.sum(w * jnp.square(err)) / jnp.maximum(jnp.sum(w), 1.0)

      def step(c, ix):
        value_params, opt_state = c
        grads = jax.grad(mse)(value_params, ix)
        updates, opt_state = optimizer.update(grads, opt_state, value_params)
        return (optax.apply_updates(value_params, updates), opt_state), None

      idx = jax.random.choice(
        round_key, n, (config.epochs * steps, batch), p=flat_w / jnp.maximum(jnp.sum(flat_w), 1.0)
      )
      (value_params, opt_state), _ = jax.lax.scan(step, (value_params, opt_state), idx)
      err = values(value_params, t.obs) - targets
      train_loss = jnp.sum(train_w * jnp.square(err)) / jnp.maximum(jnp.sum(train_w), 1.0)
      val_w = (alive & (jnp.arange(config.episodes) < held_out)).astype(jnp.float32)
      explained = 1.0 - _weighted_var(err, val_w) / jnp.maximum(_weighted_var(targets, val_w), 1e-8)
      return (value_params, opt_state), (train_loss, explained)

    (value, _), (loss, explained) = jax.lax.scan(
      one_round, (params.value, optimizer.init(params.value)), jax.random.split(key, config.rounds)
    )
    metrics = CriticMetrics(
      loss=loss, explained_variance=explained, returns=rollout.episode_returns(t), lengths=rollout.episode_lengths(t)
    )
    return params._replace(value=value), metrics

  return fit


def _weighted_var(x, w):
  mean = jnp.sum(w * x) / jnp.maximum(jnp.sum(w), 1.0)
  return jnp.sum(w * jnp.square(x - mean)) / jnp.maximum(jnp.sum(w), 1.0)
