"""Model-predictive path integral control (Williams et al. 2017), as mbrl-lib's MPPIOptimizer.

Rounds are a `lax.scan`; the smoothing along the horizon is a `lax.scan` over steps. Scores that are
NaN get zero weight and are reported in `PlanInfo.best_return`.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from mbrl_jax.configs import MPPIConfig
from mbrl_jax.planning import core
from mbrl_jax.planning.core import PlannerState


class _Round(NamedTuple):
  mean: jax.Array  # [H, A]
  best_return: jax.Array
  any_nan: jax.Array
  last_returns_mean: jax.Array


def plan_mppi(
  config: MPPIConfig,
  dynamics_fn,
  reward_fn,
  params: Any,
  obs: Any,
  key: jax.Array,
  planner_state: PlannerState,
  termination_fn=None,
):
  """One MPC decision by MPPI; see `mbrl_jax.planning.plan`."""
  low, high = planner_state.low, planner_state.high
  k = config.num_candidates

  def round_(c: _Round, round_key):
    noise_key, model_key = jax.random.split(round_key)
    noise = config.sigma * jax.random.normal(noise_key, (config.horizon, k) + c.mean.shape[-1:])

    def smooth(prev, xs):  # a_t = beta (mean_t + noise_t) + (1 - beta) a_{t-1}
      mean_t, noise_t = xs
      a = config.beta * (mean_t + noise_t) + (1 - config.beta) * prev
      return a, a

    start = jnp.broadcast_to(planner_state.last_action, (k,) + c.mean.shape[-1:])
    _, seqs = jax.lax.scan(smooth, start, (c.mean[:, None, :] * jnp.ones_like(noise[:1]), noise))
    samples = jnp.clip(jnp.swapaxes(seqs, 0, 1), low, high)  # [K, H, A]
    returns = core.evaluate_sequences(
      dynamics_fn, reward_fn, params, obs, samples, model_key, config.num_particles, config.unroll, termination_fn
    )
    finite = jnp.where(jnp.isnan(returns), -jnp.inf, returns)
    weights = jax.nn.softmax((finite - jnp.max(finite)) / config.temperature)
    mean = jnp.einsum("k,kha->ha", weights, samples)
    return _Round(
      mean=mean,
      best_return=jnp.maximum(c.best_return, jnp.max(finite)),
      any_nan=c.any_nan | jnp.any(jnp.isnan(returns)),
      last_returns_mean=jnp.mean(returns),
    ), None

  start = _Round(
    mean=jnp.clip(planner_state.mean, low, high),
    best_return=jnp.array(-jnp.inf, jnp.float32),
    any_nan=jnp.array(False),
    last_returns_mean=jnp.array(jnp.nan, jnp.float32),
  )
  final, _ = jax.lax.scan(round_, start, jax.random.split(key, config.iterations))
  action = final.mean[0]
  centre = 0.5 * (low + high)
  info = core.PlanInfo(
    best_return=jnp.where(final.any_nan, jnp.nan, final.best_return), mean_return=final.last_returns_mean
  )
  return action, planner_state._replace(mean=core.shift(final.mean, centre), last_action=action), info
