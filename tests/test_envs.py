"""The MJX HalfCheetah env, batched random rollouts, and the planner reward's gap to brax's reward."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax import configs, envs, rollout, small_linalg

N, T = 4, 150


@pytest.fixture(scope="module")
def random_rollout():
  env = envs.make_env(configs.EnvConfig(episode_length=T))
  run = rollout.make_rollout(env, rollout.random_policy(env.action_size), T)
  @jax.jit
  def collect(key):
    reset_key, key = jax.random.split(key)
    return run(None, envs.reset_batch(env, reset_key, N), (), key)
  out = collect(jax.random.PRNGKey(0))
  return env, out.transitions


def test_env_spaces_and_backend(random_rollout):
  env, t = random_rollout
  assert envs.observation_size(env) == 17 and env.action_size == 6
  assert abs(float(env.dt) - 0.05) < 1e-6
  assert env.backend == "mjx"
  assert t.obs.shape == (T, N, 17) and t.action.shape == (T, N, 6) and t.reward.shape == (T, N)
  assert float(jnp.min(t.action)) >= -1.0 and float(jnp.max(t.action)) <= 1.0
  assert bool(jnp.all(jnp.isfinite(t.obs)))


def test_transitions_chain_with_no_reset_swapped_in(random_rollout):
  _, t = random_rollout
  # each next_obs is the following step's obs: no reset observation replaces a real s'
  np.testing.assert_array_equal(t.next_obs[:-1], t.obs[1:])
  assert not np.allclose(t.obs[:, 0], t.obs[:, 1])  # envs differ (independent resets and actions)


def test_planner_reward_is_close_to_simulator_reward(random_rollout):
  _, t = random_rollout
  mine = envs.halfcheetah_reward(t.obs, t.action, t.next_obs)
  gap = np.abs(np.asarray(mine - t.reward))
  # measured on this rollout: mean ~0.07, max ~0.6 (end-velocity alone: mean ~0.35)
  assert gap.mean() < 0.12
  assert np.percentile(gap, 99) < 0.6
  # over an episode the per-step gaps cancel: returns agree to within a few units
  ret_gap = np.abs(np.asarray(mine.sum(0) - t.reward.sum(0)))
  assert ret_gap.max() < 5.0
  # and the reward ranks transitions like brax's does
  assert np.corrcoef(np.asarray(mine).ravel(), np.asarray(t.reward).ravel())[0, 1] > 0.95


def test_random_policy_scores_badly(random_rollout):
  _, t = random_rollout
  per_step = float(jnp.mean(t.reward))
  assert -0.8 < per_step < 0.2  # about -0.3 per step: the reference for "learning" in test_mbrl.py


def test_solver_caps_reach_the_mjx_model():
  env = envs.make_env(configs.EnvConfig(ls_iterations=8, solver_iterations=2))
  assert (env.sys.opt.ls_iterations, env.sys.opt.iterations) == (8, 2)
  assert envs.make_env(configs.EnvConfig()).sys.opt.ls_iterations == 8
  model = envs.make_env(configs.EnvConfig(ls_iterations=None))
  assert (model.sys.opt.ls_iterations, model.sys.opt.iterations) == (50, 4)  # brax's own values
  assert envs.make_env(configs.EnvConfig(solver_tolerance=1e-5)).sys.opt.tolerance == pytest.approx(1e-5)


def test_small_linalg_matches_jax_cholesky():
  a = jax.random.normal(jax.random.PRNGKey(1), (3, 9, 9))
  a = a @ jnp.swapaxes(a, -1, -2) + 0.5 * jnp.eye(9)
  b = jax.random.normal(jax.random.PRNGKey(2), (9, 2))
  for lower in (False, True):
    mine, ref = small_linalg.cho_factor(a, lower=lower)[0], jax.scipy.linalg.cho_factor(a, lower=lower)[0]
    tri = jnp.tril if lower else jnp.triu
    np.testing.assert_allclose(mine, tri(ref), rtol=1e-5, atol=1e-5)  # and the other triangle is zero
    for rhs in (b, b[:, 0]):
      np.testing.assert_allclose(small_linalg.cho_solve((mine[0], lower), rhs),
                                 jax.scipy.linalg.cho_solve((ref[0], lower), rhs), rtol=1e-4, atol=1e-4)
  assert bool(jnp.isnan(small_linalg.cholesky_lower(-jnp.eye(9))[0, 0]))  # not PD: NaN, as jax's
  with small_linalg.patched():
    with small_linalg.patched():  # nested (or another thread's): the outer block keeps the swap
      pass
    assert jax.scipy.linalg.cho_factor is small_linalg.cho_factor
  assert jax.scipy.linalg.cho_factor is not small_linalg.cho_factor  # restored outside the block


def test_small_linalg_env_steps_like_the_library_one(random_rollout):
  """The unrolled Cholesky is a float-rounding change: the fixture's actions give its states."""
  env, t = random_rollout
  fast = envs.make_env(configs.EnvConfig(episode_length=T, small_linalg=True))
  assert isinstance(fast, envs.brax_envs.Wrapper) and fast.sys.opt.ls_iterations == env.sys.opt.ls_iterations
  steps = 15
  @jax.jit
  def roll(actions):
    state = envs.reset_batch(fast, jax.random.split(jax.random.PRNGKey(0))[0], N)  # the fixture's reset
    return jax.lax.scan(lambda s, a: (envs.step_batch(fast, s, a),) * 2, state, actions)[1].obs
  mine = roll(t.action[:steps])
  scale = np.std(np.asarray(t.next_obs - t.obs), axis=(0, 1))
  assert float(np.max(np.abs(np.asarray(mine - t.next_obs[:steps])) / scale)) < 1e-2
