"""Distilling the MPC expert into a Gaussian policy: behaviour cloning, then optional DAgger.

The policy is brax PPO's tanh-Gaussian network over running-statistics-normalized observations,
so the PPO stage (`mbrl_jax.finetune`) starts from exactly these parameters. Cloning maximizes
the likelihood of the expert's actions under the policy's Gaussian before the tanh (the tanh's
Jacobian does not depend on the parameters), which fits both the mean and the state-dependent
std: PPO then explores about as widely as the expert's actions vary.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import networks as ppo_networks

from mbrl_jax import rollout
from mbrl_jax.configs import DistillConfig

# Expert actions at the box edge would need an infinite pre-tanh value.
_ACTION_CLIP = 1.0 - 1e-3


class PolicyParams(NamedTuple):
  """What brax PPO's `restore_params` takes: (normalizer, policy, value)."""

  normalizer: Any  # running_statistics.RunningStatisticsState
  policy: Any
  value: Any


class DistillMetrics(NamedTuple):
  loss: jax.Array  # [epochs] mean negative log-likelihood per epoch (training data)
  val_mse: jax.Array  # scalar: mean squared error of the mode action to the expert's, held-out data


def network_factory(config: DistillConfig) -> Callable:
  """`make_ppo_networks` with the config's widths, as brax PPO's `network_factory` wants it."""
  return functools.partial(
    ppo_networks.make_ppo_networks,
    policy_hidden_layer_sizes=config.hidden_sizes,
    value_hidden_layer_sizes=config.value_hidden_sizes,
  )


def make_networks(config: DistillConfig, obs_dim: int, action_dim: int) -> ppo_networks.PPONetworks:
  return network_factory(config)(obs_dim, action_dim, preprocess_observations_fn=running_statistics.normalize)


def init_params(networks: ppo_networks.PPONetworks, obs_dim: int, key: jax.Array) -> PolicyParams:
  policy_key, value_key = jax.random.split(key)
  normalizer = running_statistics.init_state(specs.Array((obs_dim,), jnp.dtype("float32")))
  return PolicyParams(
    normalizer=normalizer, policy=networks.policy_network.init(policy_key), value=networks.value_network.init(value_key)
  )


def mode_policy(networks: ppo_networks.PPONetworks) -> rollout.PolicyFn:
  """The policy's deterministic action (tanh of the Gaussian's mean) as a rollout policy; params are
  PolicyParams."""

  def policy(params: PolicyParams, obs, key, state):
    del key
    logits = networks.policy_network.apply(params.normalizer, params.policy, obs)
    return networks.parametric_action_distribution.mode(logits), state, ()

  return policy


def make_fit(config: DistillConfig, networks: ppo_networks.PPONetworks):
  """Returns fit(params, obs [M, O], actions [M, A], is_val [M], key) -> (PolicyParams, DistillMetrics).

  M is static; the normalizer is refit to the training observations, then the policy is trained
  for `config.epochs` epochs of shuffled minibatches (one `lax.scan` over epochs and minibatches).
  The value network is passed through untouched.
  """
  optimizer = optax.adam(config.learning_rate)
  dist = networks.parametric_action_distribution

  def nll(policy, normalizer, obs, pre_tanh):
    logits = networks.policy_network.apply(normalizer, policy, obs)
    return -jnp.mean(jnp.sum(dist.create_dist(logits).log_prob(pre_tanh), axis=-1))

  def fit(params: PolicyParams, obs, actions, is_val, key):
    m = obs.shape[0]
    weight = (~is_val).astype(jnp.float32)
    # Validation rows get weight 0 in the normalizer and are never drawn for training.
    normalizer = running_statistics.update(
      running_statistics.init_state(specs.Array(obs.shape[-1:], jnp.dtype("float32"))), obs, weights=weight
    )
    pre_tanh = jnp.arctanh(jnp.clip(actions, -_ACTION_CLIP, _ACTION_CLIP))
    batch = min(config.batch_size, m)
    steps = max(1, m // batch)
    probs = weight / jnp.maximum(jnp.sum(weight), 1.0)

    def epoch(carry, epoch_key):
      policy, opt_state = carry
      idx = jax.random.choice(epoch_key, m, (steps, batch), p=probs)

      def step(c, ix):
        policy, opt_state = c
        loss, grads = jax.value_and_grad(nll)(policy, normalizer, obs[ix], pre_tanh[ix])
        updates, opt_state = optimizer.update(grads, opt_state, policy)
        return (optax.apply_updates(policy, updates), opt_state), loss

      (policy, opt_state), losses = jax.lax.scan(step, (policy, opt_state), idx)
      return (policy, opt_state), jnp.mean(losses)

    (policy, _), losses = jax.lax.scan(
      epoch, (params.policy, optimizer.init(params.policy)), jax.random.split(key, config.epochs)
    )
    mode = dist.mode(networks.policy_network.apply(normalizer, policy, obs))
    val_w = is_val.astype(jnp.float32)
    val_mse = jnp.sum(jnp.mean(jnp.square(mode - actions), axis=-1) * val_w) / jnp.maximum(jnp.sum(val_w), 1.0)
    return params._replace(normalizer=normalizer, policy=policy), DistillMetrics(loss=losses, val_mse=val_mse)

  return fit


def with_std(params: PolicyParams, std: float, min_std: float = 0.001) -> PolicyParams:
  """The same policy mean with a state-independent pre-tanh std of `std` (brax's tanh-Gaussian:
  std = softplus(raw) + min_std, raw the second half of the last layer's outputs).

  Cloned from random shooting's noisy choices, the policy's std is about the labels' noise, so its
  sampled actions score far below its mode (docs/RESULTS.md) and PPO, which improves the sampled
  policy, moves the mode away from where the clone was. A smaller std at PPO's start keeps the
  policy PPO runs close to the one that was evaluated."""
  layers = params.policy["params"]
  last = max(layers, key=lambda name: int(name.rsplit("_", 1)[1]))
  kernel, bias = layers[last]["kernel"], layers[last]["bias"]
  a = kernel.shape[-1] // 2
  raw = jnp.log(jnp.expm1(jnp.asarray(std - min_std, kernel.dtype)))  # softplus^-1
  new = {"kernel": kernel.at[:, a:].set(0.0), "bias": bias.at[a:].set(raw)}
  return params._replace(policy={"params": {**layers, last: new}})
