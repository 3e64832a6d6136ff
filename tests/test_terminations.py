"""Episodes that end early: the done mask through real episodes, datasets, returns and the planner's
imagined rollouts, on InvertedPendulum (it falls within a few random steps). A whole run with
terminations: tests/test_own_env.py."""

import jax
import jax.numpy as jnp
import numpy as np
from tiny_runs import SMALL

from mbrl_jax import data, envs, planning, rollout
from mbrl_jax.configs import RandomShootingConfig

PENDULUM = SMALL.__class__.from_dict(
  {**SMALL.to_dict(), "env": {**SMALL.to_dict()["env"], "name": "inverted_pendulum"}}
)


def test_an_imagined_trajectory_earns_nothing_after_its_predicted_termination():
  dynamics = lambda params, obs, action: obs + action  # [N, 1]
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


def test_a_random_rollout_stops_counting_after_done():
  env = envs.make_env(PENDULUM.env)
  low, high = envs.action_bounds(env)
  roll = jax.jit(rollout.make_rollout(env, rollout.random_policy(env.action_size, low, high), 60))
  out = roll(None, envs.reset_batch(env, jax.random.PRNGKey(0), 3), (), jax.random.PRNGKey(1))
  alive = np.asarray(out.transitions.alive)  # [T, N]
  lengths = np.asarray(rollout.episode_lengths(out.transitions))
  assert (lengths < 60).all() and (alive.sum(0) == lengths).all()
  assert all(not alive[n:, i].any() for i, n in enumerate(lengths))  # dead from the end on, never alive again
  assert np.asarray(rollout.episode_returns(out.transitions)).tolist() == lengths.astype(float).tolist()
