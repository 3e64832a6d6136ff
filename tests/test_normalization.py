import jax.numpy as jnp
import numpy as np

from mbrl_jax import normalization


def test_fit_matches_numpy_and_round_trips():
  x = np.random.default_rng(0).normal(3.0, 2.0, size=(500, 4)).astype(np.float32)
  n = normalization.fit(jnp.asarray(x))
  np.testing.assert_allclose(n.mean, x.mean(0), rtol=1e-5)
  np.testing.assert_allclose(n.std, x.std(0), rtol=1e-4)
  z = normalization.normalize(n, x)
  np.testing.assert_allclose(normalization.denormalize(n, z), x, rtol=1e-5, atol=1e-5)


def test_weights_exclude_empty_slots():
  x = jnp.array([[1.0], [3.0], [100.0]])
  n = normalization.fit(x, jnp.array([1.0, 1.0, 0.0]))
  np.testing.assert_allclose(n.mean, [2.0])
  np.testing.assert_allclose(n.std, [1.0])


def test_constant_dimension_gets_unit_std_not_a_blow_up():
  x = jnp.stack([jnp.linspace(0, 1, 10), jnp.full((10,), 5.0) + 1e-7 * jnp.arange(10)], axis=1)
  n = normalization.fit(x, eps=1e-4)
  assert float(n.std[1]) == 1.0
  assert float(n.std[0]) > 0.1
  assert np.all(np.isfinite(normalization.normalize(n, x)))


def test_no_data_gives_identity():
  n = normalization.fit(jnp.ones((3, 2)), jnp.zeros((3,)))
  np.testing.assert_array_equal(n.mean, [0.0, 0.0])
  np.testing.assert_array_equal(n.std, [1.0, 1.0])
