"""Pieces of Algorithm 1 that need no simulator: aggregation on/off and the open-loop model error."""

import types
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from mbrl_jax import configs, data, mbrl, normalization, runner
from mbrl_jax.data import Transitions

T, N = 40, 2


def _episode(offset):
  obs = jnp.full((T, N, 17), float(offset))
  return Transitions(obs=obs, action=jnp.zeros((T, N, 6)), next_obs=obs + 1.0, reward=jnp.zeros((T, N)))


def _aggregate_twice(aggregate: bool):
  cfg = configs.replace(
    configs.CPU,
    **{
      "dynamics.predict_dtype": "float32",
      "env.episode_length": T,
      "data.mpc_episodes": N,
      "iterations": 3,
      "data.aggregate": aggregate,
    },
  )
  m = mbrl.make_mbrl(cfg)
  state = mbrl.MBRLState(
    model=None,
    d_rand=data.empty(1, 17, 6),
    d_rl=data.empty(mbrl.d_rl_capacity(cfg), 17, 6),
    iteration=jnp.zeros((), jnp.int32),
    hparams=mbrl.run_params(cfg),
  )
  for offset in (1, 2):
    state, sizes = m.aggregate(state, _episode(offset), jnp.array([0, offset], jnp.uint32))
    assert int(sizes["d_rl_size"]) == int(state.d_rl.size)
  return state


def test_aggregation_keeps_every_iteration():
  state = _aggregate_twice(True)
  assert state.d_rl.capacity == 3 * T * N
  assert int(state.d_rl.size) == 2 * T * N and int(state.iteration) == 2
  held = np.asarray(state.d_rl.obs[: 2 * T * N, 0])
  assert set(held.tolist()) == {1.0, 2.0}


def test_without_aggregation_only_the_latest_iteration_remains():
  state = _aggregate_twice(False)
  # The capacity is a shape, equal with and without aggregation, so both kinds of run pack into
  # one program; without it D_RL restarts at slot 0 every iteration.
  assert state.d_rl.capacity == 3 * T * N
  assert int(state.d_rl.size) == T * N
  assert set(np.asarray(state.d_rl.obs[: T * N, 0]).tolist()) == {2.0}


def _params(std=1.0):
  norm = normalization.Normalizer(mean=jnp.zeros(17), std=jnp.full((17,), std))
  return types.SimpleNamespace(normalizer=types.SimpleNamespace(obs=norm))


def test_open_loop_error_is_zero_for_a_perfect_model_and_grows_for_a_biased_one():
  steps = jnp.arange(T, dtype=jnp.float32)[:, None, None] * jnp.ones((T, N, 17))
  t = Transitions(obs=steps, action=jnp.zeros((T, N, 6)), next_obs=steps + 1.0, reward=jnp.zeros((T, N)))
  perfect = types.SimpleNamespace(predict=lambda p, o, a: o + 1.0)
  biased = types.SimpleNamespace(predict=lambda p, o, a: o + 1.1)
  horizons = (1, 5, 10, 15)
  err = np.asarray(mbrl.open_loop_error(perfect, _params(), t, horizons, stride=5))
  np.testing.assert_allclose(err, 0.0, atol=1e-10)
  err_b = np.asarray(mbrl.open_loop_error(biased, _params(2.0), t, horizons, stride=5))
  # drift 0.1 per step, measured in units of std 2: ((0.1 h) / 2)^2
  np.testing.assert_allclose(err_b, [(0.1 * h / 2.0) ** 2 for h in horizons], rtol=1e-3)


class _Collected(NamedTuple):
  transitions: jnp.ndarray


def test_compile_ahead_builds_the_programs_the_later_calls_use():
  """The iteration's programs compile on background threads; the ordinary calls then compile nothing."""
  import jax

  compiles = []
  jax.monitoring.register_event_duration_secs_listener(
    lambda event, secs, **kw: compiles.append(event) if event.endswith("backend_compile_duration") else None
  )
  train = jax.jit(lambda s, k: (s * 2.0, jnp.sum(s)))
  collect = jax.jit(lambda s, k: _Collected(s[:, :3] + k[:, :1].astype(jnp.float32)))
  evaluate = jax.jit(lambda s, t: jnp.mean(t, axis=1) + 0.125)
  fails = jax.jit(lambda s, t, k: s @ t)  # [2, 5] @ [2, 3]: its own call reports the error, not the thread
  state, key = jnp.ones((2, 5)), jnp.zeros((2, 2), jnp.uint32)
  futures = runner._compile_ahead(train, collect, evaluate, fails, jax.eval_shape(lambda: state), key)
  for f in futures.values():
    f.result(timeout=60)
  compiles.clear()
  s, _ = train(state, key)
  t = collect(s, key).transitions
  evaluate(s, t)
  assert compiles == []  # every program came from the background compile
  unique = float(np.random.default_rng().uniform())  # a program no cache holds
  jax.jit(lambda x: x * unique)(state)
  assert compiles  # and one that was not compiled ahead does record a compilation
