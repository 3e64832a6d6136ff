"""The cross-entropy method (PETS, Chua et al. 2018) and iCEM (Pinneri et al. 2020).

CEM refines a per-step Gaussian over action sequences for a fixed number of rounds
(`lax.scan` over rounds). iCEM's population shrinks every round, so its rounds have different
shapes and are a Python loop over the config's (few, static) iterations; each round is still one
batched scoring of all its samples.

Elites are chosen among finite scores only; a NaN score is reported in `PlanInfo.best_return`
(which the run checks) instead of being ranked.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.configs import CEMConfig, ICEMConfig
from mbrl_jax.planning import core
from mbrl_jax.planning.core import PlannerState


class _Round(NamedTuple):
  mean: jax.Array  # [H, A]
  var: jax.Array  # [H, A]
  best_return: jax.Array  # scalar
  best_seq: jax.Array  # [H, A]
  any_nan: jax.Array  # scalar bool
  last_returns_mean: jax.Array  # scalar


def colored_noise(key: jax.Array, beta: float, shape: tuple) -> jax.Array:
  """Unit-variance Gaussian noise [N, H, A] whose power spectrum along H falls as 1/f^beta.

  The construction of the `colorednoise` package (Timmer & Koenig 1995) that iCEM uses: scale the
  rfft of white noise by f^(-beta / 2) (frequencies below 1/H held at 1/H), invert, normalize by
  the expected std. beta = 0 (or H = 1) is white noise.
  """
  n, h, a = shape
  if beta == 0 or h == 1:
    return jax.random.normal(key, shape)
  f = np.fft.rfftfreq(h)
  f[0] = 1.0 / h
  scale = f ** (-beta / 2.0)
  w = scale[1:].copy()
  w[-1] *= (1 + (h % 2)) / 2.0
  sigma = 2 * np.sqrt(np.sum(w**2)) / h
  kr, ki = jax.random.split(key)
  sr = jax.random.normal(kr, (n, a, f.size)) * scale
  si = jax.random.normal(ki, (n, a, f.size)) * scale
  if h % 2 == 0:  # the Nyquist component of a real signal is real
    si = si.at[..., -1].set(0.0)
    sr = sr.at[..., -1].multiply(np.sqrt(2.0))
  si = si.at[..., 0].set(0.0)
  sr = sr.at[..., 0].multiply(np.sqrt(2.0))
  y = jnp.fft.irfft(sr + 1j * si, n=h, axis=-1) / sigma  # [N, A, H]
  return jnp.swapaxes(y, -1, -2).astype(jnp.float32)


def _select(samples: jax.Array, returns: jax.Array, n_elites: int):
  """Top `n_elites` of [N] finite returns: (elites [n, H, A] best first, their returns [n])."""
  finite = jnp.where(jnp.isnan(returns), -jnp.inf, returns)
  top, idx = jax.lax.top_k(finite, n_elites)
  return samples[idx], top


def _update(c: _Round, elites, top, returns, alpha: float) -> _Round:
  mean = alpha * c.mean + (1 - alpha) * jnp.mean(elites, axis=0)
  var = alpha * c.var + (1 - alpha) * jnp.var(elites, axis=0)
  better = top[0] > c.best_return
  return _Round(
    mean=mean,
    var=var,
    best_return=jnp.where(better, top[0], c.best_return),
    best_seq=jnp.where(better, elites[0], c.best_seq),
    any_nan=c.any_nan | jnp.any(jnp.isnan(returns)),
    last_returns_mean=jnp.mean(returns),
  )


def _start(config: Any, state: PlannerState) -> _Round:
  half = 0.5 * (state.high - state.low)
  mean = jnp.clip(state.mean, state.low, state.high)
  return _Round(
    mean=mean,
    var=jnp.square(config.init_std * half) * jnp.ones_like(mean),
    best_return=jnp.array(-jnp.inf, jnp.float32),
    best_seq=mean,
    any_nan=jnp.array(False),
    last_returns_mean=jnp.array(jnp.nan, jnp.float32),
  )


def _finish(config: Any, c: _Round, state: PlannerState, kept: jax.Array):
  seq = c.best_seq if config.return_best else c.mean
  centre = 0.5 * (state.low + state.high)
  new_state = state._replace(mean=core.shift(c.mean, centre), elites=core.shift(kept, centre), last_action=seq[0])
  info = core.PlanInfo(best_return=jnp.where(c.any_nan, jnp.nan, c.best_return), mean_return=c.last_returns_mean)
  return seq[0], new_state, info


def plan_cem(
  config: CEMConfig,
  dynamics_fn,
  reward_fn,
  params: Any,
  obs: Any,
  key: jax.Array,
  planner_state: PlannerState,
  termination_fn=None,
):
  """One MPC decision by CEM; see `mbrl_jax.planning.plan`."""
  low, high = planner_state.low, planner_state.high
  k, n_elites = config.num_candidates, core.num_elites(config, config.num_candidates)

  def round_(c: _Round, round_key):
    sample_key, model_key = jax.random.split(round_key)
    # PETS' bound: the std is at most half the distance from the mean to the nearer bound.
    std = jnp.minimum(jnp.sqrt(c.var), 0.5 * jnp.minimum(c.mean - low, high - c.mean))
    z = jax.random.truncated_normal(sample_key, -2.0, 2.0, (k,) + c.mean.shape)
    samples = jnp.clip(c.mean + std * z, low, high)
    returns = core.evaluate_sequences(
      dynamics_fn, reward_fn, params, obs, samples, model_key, config.num_particles, config.unroll, termination_fn
    )
    elites, top = _select(samples, returns, n_elites)
    return _update(c, elites, top, returns, config.alpha), None

  final, _ = jax.lax.scan(round_, _start(config, planner_state), jax.random.split(key, config.iterations))
  return _finish(config, final, planner_state, planner_state.elites)


def population(config: ICEMConfig, round_index: int) -> int:
  """Samples drawn in iCEM's round i: max(K / gamma^i, 2 * elites)."""
  n_elites = core.num_elites(config, config.num_candidates)
  return max(int(config.num_candidates * config.population_decay ** (-round_index)), 2 * n_elites)


def plan_icem(
  config: ICEMConfig,
  dynamics_fn,
  reward_fn,
  params: Any,
  obs: Any,
  key: jax.Array,
  planner_state: PlannerState,
  termination_fn=None,
):
  """One MPC decision by iCEM; see `mbrl_jax.planning.plan`."""
  low, high = planner_state.low, planner_state.high
  n_elites = core.num_elites(config, config.num_candidates)
  n_keep = core.num_kept_elites(config)
  c = _start(config, planner_state)
  kept = planner_state.elites  # [n_keep, H, A], the previous step's, shifted
  for i, round_key in enumerate(jax.random.split(key, config.iterations)):
    sample_key, model_key = jax.random.split(round_key)
    noise = colored_noise(sample_key, config.noise_beta, (population(config, i),) + c.mean.shape)
    parts = [jnp.clip(c.mean + jnp.sqrt(c.var) * noise, low, high), jnp.clip(kept, low, high)]
    if i == config.iterations - 1:
      parts.append(c.mean[None])  # iCEM evaluates the mean itself in the last round
    samples = jnp.concatenate(parts, axis=0)
    returns = core.evaluate_sequences(
      dynamics_fn, reward_fn, params, obs, samples, model_key, config.num_particles, config.unroll, termination_fn
    )
    elites, top = _select(samples, returns, n_elites)
    c = _update(c, elites, top, returns, config.alpha)
    kept = elites[:n_keep]
  return _finish(config, c, planner_state, kept)
