"""Choosing the planner's prediction dtype at run time (`dynamics.predict_dtype = 'auto'`).

bfloat16 matmuls are about twice as fast as float32 on a CPU with AMX and slower on one without
(docs/BENCHMARKS.md), so the choice is measured on the machine at hand: one `plan()` of the run's
own planner and model sizes is timed in both dtypes, and the same candidates are scored by both so
that bfloat16 is taken only where its choice stays close to float32's (mean regret below
`MAX_REGRET`; regret 0 = the same choice, 1 = a random candidate). The model is freshly
initialized: this checks the arithmetic at the run's shapes, not a trained model's sensitivity,
which docs/BENCHMARKS.md measures separately.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import statistics
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mbrl_jax import configs, envs, models, planning

logger = logging.getLogger(__name__)

MAX_REGRET = 0.05
MIN_SPEEDUP = 1.1


class Choice(NamedTuple):
  dtype: str
  float32_ms: float
  bfloat16_ms: float
  regret: float  # NaN where bfloat16 was not faster (not checked)

  def describe(self) -> str:
    quality = "not faster here" if math.isnan(self.regret) else f"regret {self.regret:.3f}"
    return (
      f"predict dtype {self.dtype} (auto: plan() {self.float32_ms:.0f} ms float32 vs "
      f"{self.bfloat16_ms:.0f} ms bfloat16, {quality}; a timing, so it may differ between runs: "
      f"--predict-dtype {self.dtype} repeats this run's choice)"
    )


def _timed(fn, *args, repeats: int) -> float:
  jax.block_until_ready(fn(*args))
  times = []
  for _ in range(repeats):
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    times.append(time.perf_counter() - start)
  return statistics.median(times) * 1e3


def choose(config: configs.MBRLConfig, repeats: int = 3, states: int = 8) -> Choice:
  """Measures float32 against bfloat16 for `config`'s planner and model (see the module doc)."""
  env = envs.make_env(config.env)
  obs_dim, action_dim = envs.observation_size(env), env.action_size
  low, high = envs.action_bounds(env)
  dyn = {d: dataclasses.replace(config.dynamics, predict_dtype=d) for d in ("float32", "bfloat16")}
  model = {d: models.make_model(c, obs_dim, action_dim) for d, c in dyn.items()}
  params = model["float32"].init(jax.random.PRNGKey(0))
  obs = jax.random.normal(jax.random.PRNGKey(1), (states, obs_dim))
  keys = jax.random.split(jax.random.PRNGKey(2), states)
  reward_fn = envs.get_objective_fn(config.env)
  pstate = planning.init_planner_state(config.planner, action_dim, low, high)
  ms = {}
  for d in dyn:
    fn = jax.jit(planning.make_planner(config.planner, models.make_dynamics_fn(model[d]), reward_fn))
    ms[d] = _timed(fn, params, obs[0], keys[0], pstate, repeats=repeats)
  fast = ms["bfloat16"] * MIN_SPEEDUP < ms["float32"]
  if not fast:  # no quality check needed (it costs two more compilations)
    return Choice(dtype="float32", float32_ms=ms["float32"], bfloat16_ms=ms["bfloat16"], regret=float("nan"))
  rs = configs.RandomShootingConfig(horizon=config.planner.horizon, num_candidates=config.planner.num_candidates)

  def scores(d):  # [S, K] returns of the same candidates, expectation over the members
    m = model[d]

    def one(o, key):
      acts = planning.sample_candidates(rs, key, action_dim, low, high)
      return planning.evaluate_sequences(models.mean_dynamics_fn(m), reward_fn, params, o, acts)

    return jax.jit(jax.vmap(one))(obs, keys)

  r32, r16 = scores("float32"), scores("bfloat16")
  chosen = jnp.take_along_axis(r32, jnp.argmax(r16, -1)[:, None], -1)[:, 0]
  best = jnp.max(r32, -1)
  regret = float(jnp.mean((best - chosen) / jnp.maximum(best - jnp.mean(r32, -1), 1e-6)))
  dtype = "bfloat16" if regret < MAX_REGRET else "float32"
  return Choice(dtype=dtype, float32_ms=ms["float32"], bfloat16_ms=ms["bfloat16"], regret=regret)


def resolve(config: configs.MBRLConfig) -> configs.MBRLConfig:
  """`config` with an 'auto' predict dtype decided (and said in one line); others unchanged."""
  if config.dynamics.predict_dtype != "auto" or config.dynamics.kind == "oracle":
    if config.dynamics.predict_dtype == "auto":
      return configs.replace(config, **{"dynamics.predict_dtype": "float32"})
    return config
  choice = choose(config)
  logger.info(choice.describe())
  return configs.replace(config, **{"dynamics.predict_dtype": choice.dtype})
