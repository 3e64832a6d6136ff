import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax import configs, models, normalization


def _model(**kw):
  cfg = configs.DynamicsConfig(hidden_sizes=(16, 16), **kw)
  return models.make_model(cfg, obs_dim=5, action_dim=2)


def test_ensemble_members_are_stacked_and_differ():
  model = _model(ensemble_size=3)
  params = model.init(jax.random.PRNGKey(0))
  kernel = params.net["params"]["Dense_0"]["kernel"]
  assert kernel.shape == (3, 7, 16)
  assert not np.allclose(kernel[0], kernel[1])
  obs, act = jnp.ones((11, 5)), jnp.ones((11, 2))
  assert model.predict_members(params, obs, act).shape == (3, 11, 5)
  np.testing.assert_allclose(
    model.predict(params, obs, act), model.predict_members(params, obs, act).mean(0), rtol=1e-6
  )


def test_delta_model_adds_prediction_to_state_and_next_state_model_does_not():
  obs, act = jnp.full((4, 5), 3.0), jnp.zeros((4, 2))
  for delta in (True, False):
    model = _model(predict_delta=delta)
    params = model.init(jax.random.PRNGKey(1))
    # A zeroed last layer outputs exactly the target mean: 0 with the identity normalizer.
    net = jax.tree_util.tree_map_with_path(
      lambda p, x: jnp.zeros_like(x) if "Dense_2" in jax.tree_util.keystr(p) else x, params.net
    )
    pred = model.predict(params.replace(net=net), obs, act)
    np.testing.assert_allclose(pred, obs if delta else jnp.zeros_like(obs))
    np.testing.assert_allclose(model.target(obs, obs + 1.0), jnp.ones_like(obs) if delta else obs + 1.0)


def test_normalizer_is_applied_to_inputs_and_outputs():
  model = _model()
  params = model.init(jax.random.PRNGKey(2))
  norm = params.normalizer._replace(target=normalization.Normalizer(mean=jnp.full((5,), 2.0), std=jnp.full((5,), 10.0)))
  p2 = params.replace(normalizer=norm)
  obs, act = jnp.zeros((1, 5)), jnp.zeros((1, 2))
  raw = model.apply_members(params, model.inputs(params.normalizer, obs, act))[0]
  np.testing.assert_allclose(model.predict(p2, obs, act), obs + raw * 10.0 + 2.0, rtol=1e-5)


def test_folded_normalizer_predicts_what_normalize_apply_denormalize_does():
  for hidden, delta in (((16, 16), True), ((8,), False)):
    model = models.make_model(
      configs.DynamicsConfig(hidden_sizes=hidden, ensemble_size=2, predict_delta=delta), obs_dim=5, action_dim=2
    )
    params = model.init(jax.random.PRNGKey(3))
    keys = iter(jax.random.split(jax.random.PRNGKey(4), 6))
    rnd = lambda d: normalization.Normalizer(
      mean=jax.random.normal(next(keys), (d,)), std=jnp.exp(jax.random.normal(next(keys), (d,)))
    )
    params = params.replace(normalizer=models.DynamicsNormalizer(obs=rnd(5), action=rnd(2), target=rnd(5)))
    obs, act = jax.random.normal(jax.random.PRNGKey(5), (9, 5)), jax.random.uniform(jax.random.PRNGKey(6), (9, 2))

    @jax.jit  # one program each, not a compilation per eager op
    def unfolded(params, obs, act):
      norm = params.normalizer
      out = normalization.denormalize(norm.target, model.apply_members(params, model.inputs(norm, obs, act)))
      return obs + out if delta else out

    got = jax.jit(model.predict_members)(params, obs, act)
    np.testing.assert_allclose(got, unfolded(params, obs, act), rtol=1e-4, atol=1e-4)


def test_bfloat16_predictions_stay_close_to_float32():
  model32 = _model()
  model16 = models.make_model(configs.DynamicsConfig(hidden_sizes=(16, 16), predict_dtype="bfloat16"), 5, 2)
  params = model32.init(jax.random.PRNGKey(7))
  obs, act = jax.random.normal(jax.random.PRNGKey(8), (64, 5)), jax.random.uniform(jax.random.PRNGKey(9), (64, 2))
  p32, p16 = model32.predict(params, obs, act), model16.predict(params, obs, act)
  assert p16.dtype == jnp.float32
  np.testing.assert_allclose(p16, p32, atol=0.05)
  assert not np.array_equal(p16, p32)  # the bf16 path really ran
