"""Collecting real transitions: one `lax.scan` over time (a `lax.while_loop` that ends with the last
living episode, for an env that terminates), the envs batched with `vmap`.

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


def make_rollout(
  env, policy_fn: PolicyFn, num_steps: int, observe: Callable | None = None, stop_when_all_ended: bool = True
):
  """Returns rollout(params, env_state, policy_state, key) -> Rollout.

  `env_state` is a batched envs.State ([N] leading axis, from `envs.reset_batch`). `observe` maps it
  to what the policy sees (default its observations; the oracle planner sees the state itself).
  An env that can terminate (`envs.terminates`) keeps the fixed shapes [T, N] but stops stepping
  once every episode of the batch has ended (`_until_all_ended`): its transitions carry `alive`
  [T, N], False from the step after the one whose `done` ended the episode, and those steps count
  nowhere (returns, datasets, training, evaluation). `stop_when_all_ended=False` runs all
  `num_steps` anyway (fixed work, e.g. to time it).
  """
  observe = observe or (lambda s: s.obs)
  track = envs.terminates(env)

  def rollout(params, env_state, policy_state, key) -> Rollout:
    def step(c: _RolloutCarry):
      key, policy_key = jax.random.split(c.key)
      action, policy_state, info = policy_fn(params, observe(c.env_state), policy_key, c.policy_state)
      next_state = envs.step_batch(env, c.env_state, action)
      t = Transitions(
        obs=c.env_state.obs, action=action, next_obs=next_state.obs, reward=next_state.reward, alive=c.alive
      )
      alive = None if c.alive is None else c.alive & (next_state.done <= 0)
      return _RolloutCarry(next_state, policy_state, key, alive), (t, info, c.env_state.pipeline_state.qpos)

    alive = jnp.ones(env_state.done.shape, bool) if track else None
    start = _RolloutCarry(env_state, policy_state, key, alive)
    if track and stop_when_all_ended:
      final, (transitions, infos, qpos) = _until_all_ended(step, start, num_steps)
    else:
      final, (transitions, infos, qpos) = jax.lax.scan(lambda c, _: step(c), start, None, length=num_steps)
    qpos = jnp.concatenate([qpos, final.env_state.pipeline_state.qpos[None]], axis=0)
    return Rollout(env_state=final.env_state, transitions=transitions, infos=infos, qpos=qpos)

  return rollout


def _until_all_ended(step, start: _RolloutCarry, num_steps: int):
  """`lax.scan(step)` over `num_steps` for a terminating env, stopping once every episode of the
  batch has ended: the outputs keep their fixed shape [T, ...], and the steps never run are zeros
  (`alive` False, so nothing counts them) but for qpos, which holds the last state (a video of an
  ended episode stands still). Early iterations of a body that falls within tens of steps then cost
  tens of control steps, not `num_steps`; the steps that do run are the scan's, key for key."""
  shapes = jax.eval_shape(lambda c: step(c)[1], start)
  buffers = jax.tree.map(lambda s: jnp.zeros((num_steps,) + s.shape, s.dtype), shapes)

  def cond(x):
    t, c, _ = x
    return (t < num_steps) & jnp.any(c.alive)

  def body(x):
    t, c, buffers = x
    c, out = step(c)
    return t + 1, c, jax.tree.map(lambda b, v: jax.lax.dynamic_update_index_in_dim(b, v, t, 0), buffers, out)

  ran, final, (transitions, infos, qpos) = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), start, buffers))
  last = final.env_state.pipeline_state.qpos
  qpos = jnp.where((jnp.arange(num_steps) < ran).reshape((-1,) + (1,) * last.ndim), qpos, last[None])
  return final, (transitions, infos, qpos)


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


def alive_mask(t: Transitions) -> jax.Array:
  """[T, N] bool: the steps that count (all of them for an env that never terminates)."""
  return jnp.ones(t.reward.shape, bool) if t.alive is None else t.alive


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
