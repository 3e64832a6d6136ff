"""Random shooting: plan() on toy problems whose optimum is known, with a perfect model."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax import RandomShootingConfig, configs, envs, init_planner_state, make_planner, models, plan

GOAL = jnp.array([0.6, -0.3])


def integrator(params, obs, action, key):
  """Perfect model of s' = s + scale * a (deterministic: the key goes unused)."""
  del key
  return obs + params["scale"] * action


def goal_reward(obs, action, next_obs):
  return -jnp.sum(jnp.square(next_obs - GOAL), axis=-1)


PARAMS = {"scale": jnp.float32(1.0)}
CFG = RandomShootingConfig(horizon=1, num_candidates=4000)


def test_one_step_optimum_is_found():
  obs = jnp.zeros((2,))
  action, state, info = jax.jit(make_planner(CFG, integrator, goal_reward))(
    PARAMS, obs, jax.random.PRNGKey(0), init_planner_state(CFG, 2)
  )
  np.testing.assert_allclose(action, GOAL, atol=0.05)
  assert float(info.best_return) > -0.005
  assert float(info.best_return) >= float(info.mean_return)
  assert state.mean.shape == (1, 2)


def test_clipped_optimum_lies_on_the_action_bound():
  # Goal beyond reach: the best action is the corner of the action box.
  far = lambda o, a, n: -jnp.sum(jnp.square(n - jnp.array([5.0, -5.0])), axis=-1)
  action, _, _ = plan(CFG, integrator, far, PARAMS, jnp.zeros((2,)), jax.random.PRNGKey(1), init_planner_state(CFG, 2))
  np.testing.assert_allclose(action, [1.0, -1.0], atol=0.05)


def test_multi_step_horizon_prefers_delayed_reward():
  # Reward only for the final position after H steps: any first action that can still reach the
  # goal works, but reaching x = 2.4 in 3 steps of |a| <= 1 requires a first action near +1.
  cfg = RandomShootingConfig(horizon=3, num_candidates=4000)

  def final_only(obs, action, next_obs):
    return -jnp.square(next_obs[..., 0] - 2.4) * (obs[..., 1] > 1.5)

  def counting(params, obs, action, key):  # obs[1] counts steps
    return jnp.stack([obs[..., 0] + action[..., 0], obs[..., 1] + 1.0], axis=-1)

  action, _, info = plan(
    cfg, counting, final_only, PARAMS, jnp.zeros((2,)), jax.random.PRNGKey(2), init_planner_state(cfg, 2)
  )
  assert float(action[0]) > 0.4
  assert float(info.best_return) > -0.02


def test_jit_vmap_and_determinism():
  fn = make_planner(CFG, integrator, goal_reward)
  obs = jnp.array([[0.0, 0.0], [0.5, 0.5], [-0.2, 0.2]])  # goal within one step
  keys = jax.random.split(jax.random.PRNGKey(3), 3)
  states = jax.vmap(lambda _: init_planner_state(CFG, 2))(jnp.arange(3))
  batched = jax.jit(jax.vmap(fn, in_axes=(None, 0, 0, 0)))
  a1, s1, i1 = batched(PARAMS, obs, keys, states)
  a2, s2, i2 = batched(PARAMS, obs, keys, states)
  np.testing.assert_array_equal(a1, a2)
  np.testing.assert_array_equal(i1.best_return, i2.best_return)
  np.testing.assert_allclose(obs + a1, jnp.broadcast_to(GOAL, (3, 2)), atol=0.06)
  # vmapped and single-observation results agree
  single = jax.jit(fn)(PARAMS, obs[1], keys[1], init_planner_state(CFG, 2))
  np.testing.assert_allclose(single[0], a1[1], rtol=1e-6)


def test_different_keys_give_different_candidates():
  fn = jax.jit(make_planner(RandomShootingConfig(horizon=2, num_candidates=8), integrator, goal_reward))
  s = init_planner_state(RandomShootingConfig(horizon=2, num_candidates=8), 2)
  a1, _, _ = fn(PARAMS, jnp.zeros(2), jax.random.PRNGKey(0), s)
  a2, _, _ = fn(PARAMS, jnp.zeros(2), jax.random.PRNGKey(1), s)
  assert not np.allclose(a1, a2)


def test_nan_returns_are_not_hidden():
  nan_model = lambda p, o, a, k: o * jnp.nan
  _, _, info = plan(
    CFG, nan_model, goal_reward, PARAMS, jnp.zeros((2,)), jax.random.PRNGKey(0), init_planner_state(CFG, 2)
  )
  assert np.isnan(float(info.best_return))


def test_works_inside_scan_as_mpc():
  """Closed loop with the perfect model: the state reaches the goal and stays."""
  fn = make_planner(RandomShootingConfig(horizon=2, num_candidates=500), integrator, goal_reward)

  def step(carry, key):
    obs, ps = carry
    a, ps, _ = fn(PARAMS, obs, key, ps)
    return (obs + 0.5 * a, ps), obs

  (final, _), _ = jax.jit(
    lambda k: jax.lax.scan(
      step, (jnp.array([-1.0, 1.0]), init_planner_state(RandomShootingConfig(horizon=2), 2)), jax.random.split(k, 10)
    )
  )(jax.random.PRNGKey(0))
  # the planner's model says scale 1 while the plant moves 0.5: MPC still converges by feedback
  np.testing.assert_allclose(final, GOAL, atol=0.1)


def test_unrolled_horizon_loop_plans_the_same():
  cfg = RandomShootingConfig(horizon=6, num_candidates=64)
  args = (PARAMS, jnp.zeros((2,)), jax.random.PRNGKey(3), init_planner_state(cfg, 2))
  rolled = jax.jit(make_planner(cfg, integrator, goal_reward))(*args)
  unrolled = jax.jit(
    make_planner(RandomShootingConfig(horizon=6, num_candidates=64, unroll=6), integrator, goal_reward)
  )(*args)
  jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6), rolled, unrolled)


def test_random_shooting_is_bit_identical_to_before_the_planning_package():
  """tests/data/rs_regression.npz was written by the planner of main before planning/ existed
  (a 2-member 2x32 ensemble, K=64, H=5, HalfCheetah's reward, fixed keys)."""
  ref = np.load(pathlib.Path(__file__).parent / "data" / "rs_regression.npz")
  model = models.make_model(configs.DynamicsConfig(hidden_sizes=(32, 32), ensemble_size=2), 17, 6)
  params = model.init(jax.random.PRNGKey(0))
  cfg = RandomShootingConfig(horizon=5, num_candidates=64)
  fn = jax.jit(make_planner(cfg, models.mean_dynamics_fn(model), envs.halfcheetah_reward))
  obs = jax.random.normal(jax.random.PRNGKey(1), (17,))
  action, state, info = fn(params, obs, jax.random.PRNGKey(2), init_planner_state(cfg, 6))
  np.testing.assert_array_equal(action, ref["action"])
  np.testing.assert_array_equal(state.mean, ref["tail"])
  # The chosen sequence is exact; its float32 return sums may differ in the last bit between CPUs
  # (the file was written on another instruction set than some machines this suite runs on).
  np.testing.assert_allclose(info.best_return, ref["best_return"], rtol=1e-6, atol=0)
  np.testing.assert_allclose(info.mean_return, ref["mean_return"], rtol=1e-6, atol=0)
  # The keyed form of the same model, through make_dynamics_fn, plans the same.
  keyed = jax.jit(make_planner(cfg, models.make_dynamics_fn(model), envs.halfcheetah_reward))
  np.testing.assert_array_equal(keyed(params, obs, jax.random.PRNGKey(2), init_planner_state(cfg, 6))[0], action)
