import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax import data


def _transitions(start, m, o=3, a=2):
  base = jnp.arange(start, start + m, dtype=jnp.float32)[:, None]
  return data.Transitions(
    obs=jnp.tile(base, (1, o)), action=jnp.tile(base, (1, a)), next_obs=jnp.tile(base + 0.5, (1, o)), reward=base[:, 0]
  )


def test_add_fills_then_wraps_without_changing_shapes():
  ds = data.empty(5, 3, 2)
  ds = data.add(ds, _transitions(0, 3), jax.random.PRNGKey(0), 0.0)
  assert int(ds.size) == 3 and int(ds.cursor) == 3
  ds = data.add(ds, _transitions(3, 4), jax.random.PRNGKey(1), 0.0)
  assert ds.obs.shape == (5, 3)
  assert int(ds.size) == 5 and int(ds.cursor) == 2
  # slots 0, 1 were overwritten by items 5, 6 (the oldest went first)
  np.testing.assert_array_equal(ds.obs[:, 0], [5, 6, 2, 3, 4])
  np.testing.assert_array_equal(ds.next_obs[:, 0], [5.5, 6.5, 2.5, 3.5, 4.5])


def test_a_full_ring_keeps_its_transitions_when_a_masked_batch_comes():
  """A terminating body's dead steps are dropped, not written over counted transitions."""
  ds = data.add(data.empty(4, 3, 2), _transitions(0, 4), jax.random.PRNGKey(0), 0.0)  # full
  ds = data.add(ds, _transitions(10, 3)._replace(alive=jnp.array([False, True, False])), jax.random.PRNGKey(1), 0.0)
  assert int(ds.size) == 4 and int(ds.cursor) == 1
  np.testing.assert_array_equal(ds.obs[:, 0], [11, 1, 2, 3])


def test_add_is_jittable_and_clear_keeps_capacity():
  ds = jax.jit(data.add, static_argnums=3)(data.empty(8, 3, 2), _transitions(0, 4), jax.random.PRNGKey(0), 0.5)
  cleared = data.clear(ds)
  assert int(cleared.size) == 0 and cleared.capacity == 8
  assert not bool(jnp.any(cleared.valid))


def test_val_fraction_holds_out_about_that_share():
  ds = data.add(data.empty(4000, 3, 2), _transitions(0, 4000), jax.random.PRNGKey(0), 0.25)
  share = float(jnp.mean(ds.is_val))
  assert 0.22 < share < 0.28


def test_training_view_uniform_and_mixed_weights():
  d_rand = data.add(data.empty(100, 3, 2), _transitions(0, 100), jax.random.PRNGKey(0), 0.0)
  d_rl = data.add(data.empty(50, 3, 2), _transitions(100, 10), jax.random.PRNGKey(1), 0.0)
  view = data.training_view(d_rand, d_rl, None)
  assert view.obs.shape == (150, 3)
  w = np.asarray(view.train_weight)
  assert np.all(w[:110] == 1.0) and np.all(w[110:] == 0.0)  # empty D_RL slots are never sampled
  mixed = np.asarray(data.training_view(d_rand, d_rl, 0.9).train_weight)
  np.testing.assert_allclose(mixed[100:].sum() / mixed.sum(), 0.9, rtol=1e-5)
  # with an empty D_RL, all mass goes to D_RAND
  empty_rl = np.asarray(data.training_view(d_rand, data.empty(50, 3, 2), 0.9).train_weight)
  assert empty_rl[:100].sum() > 0 and empty_rl[100:].sum() == 0


def test_flatten_merges_time_and_env_axes():
  t = data.Transitions(
    obs=jnp.zeros((7, 4, 3)), action=jnp.zeros((7, 4, 2)), next_obs=jnp.zeros((7, 4, 3)), reward=jnp.zeros((7, 4))
  )
  f = data.flatten(t)
  assert f.obs.shape == (28, 3) and f.reward.shape == (28,)
