"""The K x H random-shooting MPC planner of the paper (Sec. IV-B).

K action sequences of length H drawn uniformly in the action box are scored (planning/core.py) and
the best one's first action is executed. Bit-identical to this project's planner before the
planning package (tests/test_planning.py pins it).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from mbrl_jax.configs import RandomShootingConfig
from mbrl_jax.planning import core
from mbrl_jax.planning.core import PlannerState


def sample_candidates(config: Any, key: jax.Array, action_dim: int, low: Any = -1.0, high: Any = 1.0) -> jax.Array:
  """[K, H, A] uniform in [low, high] (scalars or [A])."""
  shape = (config.num_candidates, config.horizon, action_dim)
  return jax.random.uniform(key, shape, minval=low, maxval=high)


def plan(
  config: RandomShootingConfig,
  dynamics_fn,
  reward_fn,
  params: Any,
  obs: Any,
  key: jax.Array,
  planner_state: PlannerState,
  termination_fn=None,
):
  """One MPC decision by random shooting; see `mbrl_jax.planning.plan`."""
  action_dim = planner_state.mean.shape[-1]
  # The candidates use `key` itself, as before there were model keys: the regression test pins it.
  actions = sample_candidates(config, key, action_dim, planner_state.low, planner_state.high)
  returns = core.evaluate_sequences(
    dynamics_fn,
    reward_fn,
    params,
    obs,
    actions,
    jax.random.fold_in(key, 1),
    config.num_particles,
    config.unroll,
    termination_fn,
  )
  best = jnp.argmax(returns)
  best_seq = actions[best]  # [H, A]
  tail = jnp.concatenate([best_seq[1:], jnp.zeros_like(best_seq[:1])], axis=0)
  info = core.PlanInfo(best_return=returns[best], mean_return=jnp.mean(returns))
  return best_seq[0], planner_state._replace(mean=tail, last_action=best_seq[0]), info
