"""Oracle MPC: the planners scoring their candidates on copies of the true simulator.

The planner's "observation" is then the env's own state (an `envs.State` over `mjx.Data`) and the
dynamics step K x P copies of it as one batch, so each horizon step of each planning round is one
batched MJX step; the reward is the simulator's. No model is learned: this is the upper bound a
perfect model would reach with the same planner.
"""

from __future__ import annotations

from typing import Any

import jax

from mbrl_jax import envs


def make_oracle(env) -> tuple:
  """(dynamics_fn, reward_fn) over batched env states, for any planner."""

  def dynamics(params: Any, state, action: jax.Array, key: jax.Array):
    del params, key  # the simulator is deterministic and has no parameters to learn
    return envs.step_batch(env, state, action)

  def reward(state, action: jax.Array, next_state) -> jax.Array:
    del state, action
    return next_state.reward

  return dynamics, reward
