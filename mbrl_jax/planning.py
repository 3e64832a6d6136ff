"""The K x H random-shooting MPC planner of the paper (Sec. IV-B), as a pure function.

`plan()` draws K action sequences of length H uniformly in the action box, rolls each through a
dynamics function with `lax.scan` over the horizon, scores them with a reward of
(obs, action, next_obs), and returns the first action of the best one. Nothing is closed over: the
config, dynamics and reward functions are static arguments, the rest are arrays, so the function is
deterministic and composes with `jit`, `vmap` (over observations, keys, planner states) and `scan`.

A return that is NaN is not hidden: `argmax` then selects it and `PlanInfo.best_return` is NaN.
"""
from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from mbrl_jax.configs import PlannerConfig

DynamicsFn = Callable[[Any, jax.Array, jax.Array], jax.Array]  # (params, obs [K, O], act [K, A]) -> [K, O]
RewardFn = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]  # (obs, act, next_obs) -> [K]


class PlannerState(NamedTuple):
  """Carried between control steps. Random shooting ignores it on input; it returns the unexecuted
  tail of its best sequence here so that warm-starting planners (CEM, MPPI) share the signature."""
  plan: jax.Array  # [H, A]


class PlanInfo(NamedTuple):
  best_return: jax.Array  # scalar: predicted H-step return of the chosen sequence
  mean_return: jax.Array  # scalar: mean predicted return over the K candidates


class _HorizonCarry(NamedTuple):
  obs: jax.Array  # [K, O]
  ret: jax.Array  # [K]


def init_planner_state(config: PlannerConfig, action_dim: int) -> PlannerState:
  return PlannerState(plan=jnp.zeros((config.horizon, action_dim), jnp.float32))


def sample_candidates(config: PlannerConfig, key: jax.Array, action_dim: int) -> jax.Array:
  """[K, H, A] uniform in [action_low, action_high]."""
  shape = (config.num_candidates, config.horizon, action_dim)
  return jax.random.uniform(key, shape, minval=config.action_low, maxval=config.action_high)


def evaluate_sequences(dynamics_fn: DynamicsFn, reward_fn: RewardFn, params: Any, obs: jax.Array,
                       actions: jax.Array, unroll: int = 1) -> jax.Array:
  """Predicted return of each sequence from `obs`.

  Args:
    obs: [O] start observation.
    actions: [K, H, A] action sequences.
    unroll: horizon steps per loop iteration (`lax.scan`'s unroll); the result does not depend on it.
  Returns:
    [K] sum of rewards along each imagined trajectory.
  """
  def step(c: _HorizonCarry, action: jax.Array):
    next_obs = dynamics_fn(params, c.obs, action)
    return _HorizonCarry(obs=next_obs, ret=c.ret + reward_fn(c.obs, action, next_obs)), None

  k = actions.shape[0]
  start = _HorizonCarry(obs=jnp.broadcast_to(obs, (k,) + obs.shape), ret=jnp.zeros((k,), obs.dtype))
  final, _ = jax.lax.scan(step, start, jnp.swapaxes(actions, 0, 1), unroll=unroll)
  return final.ret


def plan(config: PlannerConfig, dynamics_fn: DynamicsFn, reward_fn: RewardFn, params: Any,
         obs: jax.Array, key: jax.Array, planner_state: PlannerState):
  """One MPC decision by random shooting.

  Args:
    config: static; K = num_candidates, H = horizon and the action bounds.
    dynamics_fn: static; (params, obs [K, O], action [K, A]) -> next obs [K, O], e.g.
      `DynamicsModel.predict`.
    reward_fn: static; (obs [K, O], action [K, A], next_obs [K, O]) -> [K].
    params: pytree passed to `dynamics_fn` (e.g. `DynamicsParams`).
    obs: [O] current observation.
    key: PRNG key for the candidates.
    planner_state: `PlannerState` (see there); shape [H, A].
  Returns:
    (action [A], new PlannerState, PlanInfo).
  """
  action_dim = planner_state.plan.shape[-1]
  actions = sample_candidates(config, key, action_dim)
  returns = evaluate_sequences(dynamics_fn, reward_fn, params, obs, actions, config.unroll)
  best = jnp.argmax(returns)
  best_seq = actions[best]  # [H, A]
  tail = jnp.concatenate([best_seq[1:], jnp.zeros_like(best_seq[:1])], axis=0)
  info = PlanInfo(best_return=returns[best], mean_return=jnp.mean(returns))
  return best_seq[0], PlannerState(plan=tail), info


def make_planner(config: PlannerConfig, dynamics_fn: DynamicsFn, reward_fn: RewardFn):
  """`plan` with its static arguments bound: (params, obs, key, planner_state) -> (action, state, info)."""
  return functools.partial(plan, config, dynamics_fn, reward_fn)
