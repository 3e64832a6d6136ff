"""Episodes that end early: what the done mask does to datasets and to the planner's imagined
rollouts. Real episodes and a whole run with terminations: tests/test_own_env.py (a sled that
leaves its rail)."""

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax import data, planning
from mbrl_jax.configs import RandomShootingConfig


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


def test_a_rollout_stops_with_its_last_living_episode_and_keeps_the_full_scans_steps():
  from mbrl_jax import configs, envs, rollout

  env = envs.make_env(configs.EnvConfig(name="inverted_pendulum", episode_length=60))
  policy = rollout.random_policy(1)
  start = envs.reset_batch(env, jax.random.PRNGKey(0), 3)
  key = jax.random.PRNGKey(1)
  early = jax.jit(rollout.make_rollout(env, policy, 60))(None, start, (), key)
  full = jax.jit(rollout.make_rollout(env, policy, 60, stop_when_all_ended=False))(None, start, (), key)
  alive = np.asarray(full.transitions.alive)
  assert not alive[-1].any() and alive[0].all()  # random actions drop the pole within 60 steps
  np.testing.assert_array_equal(np.asarray(early.transitions.alive), alive)
  for field in ("obs", "action", "next_obs", "reward"):  # the steps that count are the scan's, exactly
    a, b = np.asarray(getattr(early.transitions, field)), np.asarray(getattr(full.transitions, field))
    np.testing.assert_array_equal(a[alive], b[alive])
  np.testing.assert_array_equal(rollout.episode_returns(early.transitions), rollout.episode_returns(full.transitions))
  ran = int(alive.any(axis=1).sum())  # the loop ran until the last episode ended, then stood still
  assert ran < 60 and early.qpos.shape == full.qpos.shape
  np.testing.assert_array_equal(np.asarray(early.qpos[ran + 1 :]), np.asarray(early.qpos[ran:-1]))
