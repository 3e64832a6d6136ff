"""Episodes that end early: what the done mask does to datasets and to the planner's imagined
rollouts. Real episodes (a rollout that stops with its last living episode) and a whole run with
terminations: tests/test_own_env.py (a sled that leaves its rail)."""

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax import data, planning
from mbrl_jax.configs import RandomShootingConfig


def test_an_imagined_trajectory_earns_nothing_after_its_predicted_termination():
  dynamics = lambda params, obs, action, key: obs + action  # [N, 1]
  reward = lambda obs, action, next_obs: jnp.ones(obs.shape[0])
  ends_past_2 = lambda obs, action, next_obs: next_obs[:, 0] > 2.0
  actions = jnp.ones((3, 5, 1)) * jnp.array([0.0, 1.0, 3.0])[:, None, None]  # K = 3 sequences of H = 5
  free = planning.evaluate_sequences(dynamics, reward, None, jnp.zeros(1), actions)
  ended = planning.evaluate_sequences(dynamics, reward, None, jnp.zeros(1), actions, termination_fn=ends_past_2)
  assert free.tolist() == [5.0, 5.0, 5.0]
  # 0: never ends; 1: obs 1, 2, 3 -> ends at the third step, which still earns; 3: ends at the first
  assert ended.tolist() == [5.0, 3.0, 1.0]
  cfg = RandomShootingConfig(horizon=5, num_candidates=16)
  state = planning.init_planner_state(cfg, 1)
  action, _, info = jax.jit(planning.make_planner(cfg, dynamics, reward, ends_past_2))(
    None, jnp.zeros(1), jax.random.PRNGKey(0), state
  )
  assert float(info.best_return) == 5.0 and action.shape == (1,)


def test_only_live_transitions_enter_a_dataset():
  t = data.Transitions(
    obs=jnp.arange(6.0)[:, None],
    action=jnp.zeros((6, 1)),
    next_obs=jnp.arange(6.0)[:, None] + 1,
    reward=jnp.ones(6),
    alive=jnp.array([True, True, False, True, False, False]),
  )
  ds = data.add(data.empty(10, 1, 1), t, jax.random.PRNGKey(0), 0.0)
  assert int(ds.size) == 3 and int(ds.cursor) == 3
  assert np.asarray(ds.obs[:3, 0]).tolist() == [0.0, 1.0, 3.0]
  ds = data.add(ds, t._replace(alive=None), jax.random.PRNGKey(1), 0.0)  # no mask: all of them
  assert int(ds.size) == 9 and np.asarray(ds.obs[3:9, 0]).tolist() == [0, 1, 2, 3, 4, 5]
