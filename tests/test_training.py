import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax import configs, data, models, training


def _linear_view(n=2048, val=0.1, seed=0):
  """s' = s + 0.1 * tanh(W [s, a]): a smooth system an MLP fits quickly."""
  k1, k2, k3 = jax.random.split(jax.random.PRNGKey(seed), 3)
  obs = jax.random.normal(k1, (n, 3))
  act = jax.random.uniform(k2, (n, 2), minval=-1, maxval=1)
  w = jnp.array([[0.5, -0.3, 0.2], [0.1, 0.4, -0.2], [-0.3, 0.2, 0.6], [0.8, 0.0, -0.5], [0.0, -0.7, 0.3]])
  nxt = obs + 0.1 * jnp.tanh(jnp.concatenate([obs, act], -1) @ w)
  t = data.Transitions(obs=obs, action=act, next_obs=nxt, reward=jnp.zeros((n,)))
  ds = data.add(data.empty(n, 3, 2), t, k3, val)
  return data.training_view(ds, data.empty(8, 3, 2), None), t


@pytest.fixture(scope="module")
def trained():
  view, t = _linear_view()
  cfg = configs.DynamicsConfig(hidden_sizes=(32, 32), ensemble_size=2, epochs=15, batch_size=128)
  model = models.make_model(cfg, 3, 2)
  trainer = training.make_trainer(model)
  state0 = trainer.init(jax.random.PRNGKey(0))
  train = jax.jit(trainer.train)
  state1, m1 = train(state0, view, jax.random.PRNGKey(1))
  return model, trainer, train, view, t, state0, state1, m1


def test_loss_decreases_and_val_is_reported(trained):
  model, trainer, train, view, t, state0, state1, m = trained
  epoch_loss = np.asarray(m.epoch_loss)
  assert epoch_loss.shape == (15,)
  assert epoch_loss[-1] < 0.1 * epoch_loss[0]
  assert np.isfinite(float(m.val_loss)) and float(m.val_loss) < 0.05
  # steps = epochs * ceil(n_train / batch)
  n_train = int(jnp.sum(view.train_weight > 0))
  assert int(m.steps) == 15 * ((n_train + 127) // 128)


def test_trained_model_predicts_next_state(trained):
  model, trainer, train, view, t, state0, state1, m = trained
  pred = model.predict(state1.params, t.obs, t.action)
  err = float(jnp.mean(jnp.square(pred - t.next_obs)))
  baseline = float(jnp.mean(jnp.square(t.obs - t.next_obs)))  # "no change" prediction
  assert err < 0.05 * baseline


def test_training_continues_from_state_and_is_deterministic(trained):
  model, trainer, train, view, t, state0, state1, m1 = trained
  again, m_again = train(state0, view, jax.random.PRNGKey(1))
  np.testing.assert_array_equal(m_again.epoch_loss, m1.epoch_loss)
  _, m2 = train(state1, view, jax.random.PRNGKey(2))
  assert float(m2.epoch_loss[0]) < float(m1.epoch_loss[0])  # warm start, not re-initialized


def test_members_train_on_different_minibatches(trained):
  model, trainer, train, view, t, state0, state1, m = trained
  k = state1.params.net["params"]["Dense_0"]["kernel"]
  k0 = state0.params.net["params"]["Dense_0"]["kernel"]
  # both members moved, and not by the same update
  assert not np.allclose(k[0] - k0[0], k[1] - k0[1])
