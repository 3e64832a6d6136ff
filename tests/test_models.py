"""The probabilistic ensemble (PETS) and trajectory sampling."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax import configs, data, models, training
from mbrl_jax.planning import evaluate_sequences

PE = configs.DynamicsConfig(
  kind="pe",
  hidden_sizes=(32, 32),
  activation="silu",
  ensemble_size=3,
  num_elites=2,
  epochs=40,
  batch_size=128,
  learning_rate=3e-3,
  val_fraction=0.2,
)


def _noise_std(x):
  return 0.02 + 0.2 * jnp.abs(x)


@pytest.fixture(scope="module")
def heteroscedastic():
  """s' = s + 0.5 a + N(0, (0.02 + 0.2 |s|)^2) on s in [-1, 1]: a PE fit and its data."""
  n = 4096
  k1, k2, k3, k4 = jax.random.split(jax.random.PRNGKey(0), 4)
  obs = jax.random.uniform(k1, (n, 1), minval=-1, maxval=1)
  act = jax.random.uniform(k2, (n, 1), minval=-1, maxval=1)
  nxt = obs + 0.5 * act + _noise_std(obs) * jax.random.normal(k3, (n, 1))
  t = data.Transitions(obs=obs, action=act, next_obs=nxt, reward=jnp.zeros((n,)))
  view = data.training_view(data.add(data.empty(n, 1, 1), t, k4, PE.val_fraction), data.empty(8, 1, 1), None)
  model = models.make_model(PE, 1, 1)
  trainer = training.make_trainer(model)
  state, metrics = jax.jit(trainer.train)(trainer.init(jax.random.PRNGKey(1)), view, jax.random.PRNGKey(2))
  return model, state.model if hasattr(state, "model") else state, metrics


def test_probabilistic_ensemble_recovers_heteroscedastic_noise(heteroscedastic):
  model, state, _ = heteroscedastic
  obs = jnp.array([[-0.9], [-0.5], [0.0], [0.5], [0.9]])
  act = jnp.zeros_like(obs)
  rows = jnp.tile(obs, (2, 1)), jnp.tile(act, (2, 1))  # one block per elite
  mean, std = model.member_predictions(state.params, *rows, 2)
  true = np.asarray(_noise_std(obs[:, 0]))
  for e in range(2):
    np.testing.assert_allclose(np.asarray(std[5 * e : 5 * (e + 1), 0]), true, rtol=0.35, atol=0.015)
    np.testing.assert_allclose(np.asarray(mean[5 * e : 5 * (e + 1), 0]), np.asarray(obs[:, 0]), atol=0.06)


def test_elites_are_the_members_with_the_lowest_validation_nll(heteroscedastic):
  _, state, metrics = heteroscedastic
  score = np.asarray(metrics.member_score)
  assert score.shape == (3,) and np.all(np.isfinite(score))
  np.testing.assert_array_equal(np.asarray(state.params.elites), np.argsort(score)[:2])


def test_log_variance_bounds_are_soft_and_learned(heteroscedastic):
  _, state, _ = heteroscedastic
  p = state.params.net["params"]
  assert np.all(np.asarray(p["max_logvar"]) > np.asarray(p["min_logvar"]))
  assert np.all(np.asarray(p["max_logvar"]) < 0.5)  # the penalty pulled the upper bound in


def test_ts_inf_keeps_each_particles_member_and_ts1_reshuffles():
  n, members = 40, 4  # K = 10 candidates x P = 4 particles, particle-major
  keys = jax.random.split(jax.random.PRNGKey(0), 5)
  inf = np.stack([models.member_of_rows("ts_inf", n, members, k) for k in keys])
  assert np.all(inf == inf[0])  # the same member at every step
  per_candidate = inf[0].reshape(4, 10)  # [P, K]
  for k in range(10):
    assert sorted(per_candidate[:, k]) == [0, 1, 2, 3]  # every candidate gets each member once
  one = np.stack([models.member_of_rows("ts1", n, members, k) for k in keys])
  assert not np.all(one == one[0])
  assert all(np.bincount(row, minlength=members).tolist() == [10] * 4 for row in one)


def test_ts_inf_scores_are_the_mean_over_each_members_own_rollout():
  cfg = configs.DynamicsConfig(hidden_sizes=(8,), ensemble_size=2, propagation="ts_inf")
  model = models.make_model(cfg, 3, 2)
  params = model.init(jax.random.PRNGKey(0))
  actions = jax.random.uniform(jax.random.PRNGKey(1), (5, 4, 2), minval=-1, maxval=1)
  obs = jnp.array([0.1, -0.2, 0.3])
  reward = lambda o, a, n: jnp.sum(n, axis=-1)
  got = evaluate_sequences(
    models.make_dynamics_fn(model), reward, params, obs, actions, jax.random.PRNGKey(2), num_particles=2
  )

  def member_rollout(e):
    one = jax.tree.map(lambda w: w[e : e + 1], params.net)
    single = params.replace(net=one)
    return evaluate_sequences(models.mean_dynamics_fn(model), reward, single, obs, actions)

  np.testing.assert_allclose(got, 0.5 * (member_rollout(0) + member_rollout(1)), rtol=1e-5, atol=1e-5)
  mean_model = evaluate_sequences(models.mean_dynamics_fn(model), reward, params, obs, actions)
  assert not np.allclose(got, mean_model)  # expectation is another propagation


def test_pe_sampling_uses_the_key_and_expectation_does_not(heteroscedastic):
  model, state, _ = heteroscedastic
  obs, act = jnp.full((4, 1), 0.8), jnp.zeros((4, 1))
  ts = models.make_dynamics_fn(dataclasses.replace(model, config=dataclasses.replace(PE, propagation="ts_inf")))
  a, b = ts(state.params, obs, act, jax.random.PRNGKey(0)), ts(state.params, obs, act, jax.random.PRNGKey(1))
  assert not np.allclose(a, b)
  ex = models.make_dynamics_fn(model)  # PE's default propagation: expectation
  np.testing.assert_array_equal(
    ex(state.params, obs, act, jax.random.PRNGKey(0)), ex(state.params, obs, act, jax.random.PRNGKey(1))
  )


def test_model_configs_validate():
  with pytest.raises(ValueError, match="num_elites"):
    configs.DynamicsConfig(kind="pe", ensemble_size=3, num_elites=4)
  with pytest.raises(ValueError, match="num_particles"):
    configs.replace(configs.PETS, **{"planner.num_particles": 7})  # not a multiple of 5 elites
  with pytest.raises(ValueError, match="propagation"):
    configs.DynamicsConfig(propagation="ts2")


def test_auto_predict_dtype_takes_bfloat16_only_where_faster_and_alike(monkeypatch):
  """The rule of precision.choose; test_pets runs the real measurement through the CLI."""
  from mbrl_jax import precision

  cfg = configs.replace(
    configs.CPU, **{"planner.num_candidates": 16, "planner.horizon": 3, "dynamics.hidden_sizes": (16,)}
  )
  times = iter([30.0, 10.0])  # float32 is timed first, then bfloat16
  monkeypatch.setattr(precision, "_timed", lambda fn, *a, repeats: next(times))
  choice = precision.choose(cfg, repeats=1, states=2)
  assert 0 <= choice.regret < precision.MAX_REGRET  # a fresh model's plans agree in bfloat16
  assert choice.dtype == "bfloat16" and "bfloat16 (auto: plan() 30 ms float32 vs 10 ms" in choice.describe()
  times = iter([30.0, 29.0])  # not faster enough: no quality check
  slow = precision.choose(cfg, repeats=1, states=2)
  assert slow.dtype == "float32" and "not faster here" in slow.describe()


def test_particles_that_do_not_split_over_the_members_are_refused():
  cfg = configs.DynamicsConfig(hidden_sizes=(8,), ensemble_size=2, propagation="ts_inf")
  model = models.make_model(cfg, 3, 2)
  actions = jnp.zeros((4, 2, 2))
  with pytest.raises(ValueError, match="num_particles"):
    evaluate_sequences(
      models.make_dynamics_fn(model),
      lambda o, a, n: n[..., 0],
      model.init(jax.random.PRNGKey(0)),
      jnp.zeros(3),
      actions,
      jax.random.PRNGKey(1),
      num_particles=3,
    )
