"""Collecting real transitions: one `lax.scan` over time, the envs batched with `vmap`.

A policy is any pure function (params, obs [N, O], key, policy_state) -> (action [N, A],
policy_state, info); random actions and the MPC planner both fit, so D_RAND and D_RL come from the
same jitted episode loop with no Python per control step.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from mbrl_jax import envs
from mbrl_jax.data import Transitions

PolicyFn = Callable[[Any, jax.Array, jax.Array, Any], tuple]


class _RolloutCarry(NamedTuple):
  env_state: Any
  policy_state: Any
  key: jax.Array
  alive: Any = None  # [N] bool: the episode has not ended (None: the env never terminates)


class Rollout(NamedTuple):
  env_state: Any  # final batched envs.State
  transitions: Transitions  # [T, N]
  infos: Any  # [T, ...] what the policy reported
  qpos: jax.Array  # [T + 1, N, nq] simulator positions, for replaying into MuJoCo to render


def make_rollout(env, policy_fn: PolicyFn, num_steps: int, observe: Callable | None = None):
  """Returns rollout(params, env_state, policy_state, key) -> Rollout.

  `env_state` is a batched envs.State ([N] leading axis, from `envs.reset_batch`). `observe` maps it
  to what the policy sees (default its observations; the oracle planner sees the state itself).
  An env that can terminate (`envs.terminates`) still runs all `num_steps` (one fixed-shape scan):
  its transitions carry `alive` [T, N], False from the step after the one whose `done` ended the
  episode, and those steps count nowhere (returns, datasets, training, evaluation).
  """
  observe = observe or (lambda s: s.obs)
  track = envs.terminates(env)

  def rollout(params, env_state, policy_state, key) -> Rollout:
    def step(c: _RolloutCarry, _):
      key, policy_key = jax.random.split(c.key)
      action, policy_state, info = policy_fn(params, observe(c.env_state), policy_key, c.policy_state)
      next_state = envs.step_batch(env, c.env_state, action)
      t = Transitions(
        obs=c.env_state.obs, action=action, next_obs=next_state.obs, reward=next_state.reward, alive=c.alive
      )
      alive = None if c.alive is None else c.alive & (next_state.done <= 0)
      return _RolloutCarry(next_state, policy_state, key, alive), (t, info, c.env_state.pipeline_state.qpos)

    alive = jnp.ones(env_state.done.shape, bool) if track else None
    final, (transitions, infos, qpos) = jax.lax.scan(
      step, _RolloutCarry(env_state, policy_state, key, alive), None, length=num_steps
    )
    qpos = jnp.concatenate([qpos, final.env_state.pipeline_state.qpos[None]], axis=0)
    return Rollout(env_state=final.env_state, transitions=transitions, infos=infos, qpos=qpos)

  return rollout


def random_policy(action_dim: int, low: Any = -1.0, high: Any = 1.0) -> PolicyFn:
  """Uniform actions in [low, high] (scalars or [A]); ignores params and state."""

  def policy(params, obs, key, state):
    del params
    action = jax.random.uniform(key, obs.shape[:-1] + (action_dim,), minval=low, maxval=high)
    return action, state, ()

  return policy


def batched_planner_policy(plan_fn) -> PolicyFn:
  """Lifts a single-observation planner (params, obs [O], key, state) to a batch of N envs."""

  def policy(params, obs, key, state):
    keys = jax.random.split(key, jax.tree.leaves(obs)[0].shape[0])
    return jax.vmap(plan_fn, in_axes=(None, 0, 0, 0))(params, obs, keys, state)

  return policy


def episode_returns(t: Transitions) -> jax.Array:
  """[T, N] rewards -> [N] undiscounted returns (the steps of an episode that had ended excluded)."""
  if t.alive is None:
    return jnp.sum(t.reward, axis=0)
  return jnp.sum(jnp.where(t.alive, t.reward, 0.0), axis=0)


def episode_lengths(t: Transitions) -> jax.Array:
  """[T, N] transitions -> [N] int32 steps each episode lasted."""
  if t.alive is None:
    return jnp.full(t.reward.shape[1:], t.reward.shape[0], jnp.int32)
  return jnp.sum(t.alive, axis=0).astype(jnp.int32)
