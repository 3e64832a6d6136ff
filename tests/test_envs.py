"""The MJX HalfCheetah env (against brax's), batched random rollouts, the planner reward's gap to the
simulator's reward, the env's options, and brax PPO's interface to it; brax's other locomotion tasks
(swimmer, hopper, walker2d, ant, inverted_pendulum) against brax's envs, with their planner reward
and termination functions against the env's own on real transitions."""

import subprocess
import sys
import warnings
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mbrl_jax import configs, envs, preflight
from mbrl_jax.envs import brax_env

N, T = 2, 1000
RESET_KEY = jax.random.PRNGKey(7)


def _episode(env, actions):
  """N envs reset from RESET_KEY, then stepped with actions [T, N, A]: (reset obs [N, O], obs [T, N, O],
  reward [T, N]); brax's env and this one run it as the same program (XLA's fusion, hence rounding,
  follows the program, and HalfCheetah's contacts amplify rounding within tens of steps)."""

  @jax.jit
  def run(actions):
    state = jax.vmap(env.reset)(jax.random.split(RESET_KEY, N))

    def step(s, a):
      s = jax.vmap(env.step)(s, a)
      return s, (s.obs, s.reward)

    _, (obs, reward) = jax.lax.scan(step, state, actions)
    return state.obs, obs, reward

  return run(actions)


@pytest.fixture(scope="module")
def random_rollout():
  """N x T uniform random-action steps of the HalfCheetah env as Transitions [T, N] (one compile of
  its episode; test_same_steps_as_brax_halfcheetah gives brax's env the same resets and actions)."""
  from mbrl_jax.data import Transitions

  env = envs.make_env(configs.EnvConfig(episode_length=T))
  actions = jax.random.uniform(jax.random.PRNGKey(0), (T, N, env.action_size), minval=-1.0, maxval=1.0)
  start, obs, reward = _episode(env, actions)
  first = jnp.concatenate([start[None], obs[:-1]])
  return env, Transitions(obs=first, action=actions, next_obs=obs, reward=reward)


def test_env_spaces_and_backend(random_rollout):
  env, t = random_rollout
  assert envs.observation_size(env) == 17 and env.action_size == 6
  assert abs(float(env.dt) - 0.05) < 1e-6
  assert env.impl == "jax" and isinstance(env, envs.Env)
  assert envs.names() == tuple(envs.REGISTRY)
  for name, spec in envs.REGISTRY.items():  # the sizes estimates use before building an env
    assert preflight.env_dims(name) == (spec.observation_size, spec.action_size)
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
  # per step: a mean of a few hundredths, a 99th percentile under 0.6 (end-velocity alone: mean ~0.35)
  assert gap.mean() < 0.12
  assert np.percentile(gap, 99) < 0.6
  # over an episode the per-step gaps mostly cancel: 1000-step returns (about -300 for random
  # actions) agree to within a few units
  ret_gap = np.abs(np.asarray(mine.sum(0) - t.reward.sum(0)))
  assert ret_gap.max() < 10.0
  # and the reward ranks transitions like brax's does
  assert np.corrcoef(np.asarray(mine).ravel(), np.asarray(t.reward).ravel())[0, 1] > 0.95


def test_random_policy_scores_badly(random_rollout):
  _, t = random_rollout
  per_step = float(jnp.mean(t.reward))
  assert -0.8 < per_step < 0.2  # about -0.3 per step: the reference for "learning" in test_mbrl.py


def test_options_reach_the_mjx_model():
  env = envs.make_env(configs.EnvConfig(ls_iterations=8, solver_iterations=2))
  assert (env.mjx_model.opt.ls_iterations, env.mjx_model.opt.iterations) == (8, 2)
  assert (env.mj_model.opt.ls_iterations, env.mj_model.opt.iterations) == (8, 2)  # put_model copied them
  assert envs.make_env(configs.EnvConfig()).mjx_model.opt.ls_iterations == 8
  model = envs.make_env(configs.EnvConfig(ls_iterations=None)).mjx_model
  assert (model.opt.ls_iterations, model.opt.iterations) == (50, 4)  # the XML's (brax's) own values
  assert float(model.opt.timestep) == pytest.approx(0.01) and float(model.opt.tolerance) == pytest.approx(1e-8)
  tol = envs.make_env(configs.EnvConfig(solver_tolerance=1e-5)).mjx_model
  assert float(tol.opt.tolerance) == pytest.approx(1e-5)
  assert str(getattr(tol, "impl", "jax")).lower().endswith("jax")  # mujoco's Impl.JAX


@pytest.mark.parametrize(
  "field, value",
  [
    ("impl", "cuda"),
    ("name", ""),
    ("ls_iterations", 0),
    ("solver_iterations", 1.5),
    ("solver_tolerance", 0.0),
  ],
)
def test_bad_env_options_name_the_field(field, value):
  with pytest.raises(ValueError, match=field):
    configs.EnvConfig(**{field: value})


def test_warp_options_are_checked():
  if envs.core.warp_available():
    pytest.skip("warp is importable here: impl='warp' builds")
  with pytest.raises(ValueError, match="env.impl.*warp"):
    envs.make_env(configs.EnvConfig(impl="warp"))


@pytest.mark.slow  # brax's HalfCheetah compiles on its own; the RS regression file pins this env's steps by default
def test_same_steps_as_brax_halfcheetah(random_rollout):
  """The fixture's 1000 random-action steps from the same reset keys: brax's halfcheetah (mjx
  backend, the solver options set on its System as mbrl_jax did before its own env) and this env agree."""
  env, t = random_rollout
  with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # brax's "not actively being maintained": the reference only
    from brax import envs as brax_envs

    ref = brax_envs.get_environment("halfcheetah", backend="mjx")
  ref.sys = ref.sys.replace(opt=ref.sys.opt.replace(ls_iterations=env.mjx_model.opt.ls_iterations))

  want = _episode(ref, t.action)
  # bit-identical on a CPU (jax 0.12.1, mujoco 4.0.1); the tolerance leaves room for other devices' fusion
  np.testing.assert_array_equal(t.obs[0], want[0])  # the same reset noise from the same keys
  scale = np.std(np.asarray(want[1]), axis=(0, 1))
  np.testing.assert_allclose(np.asarray(t.next_obs) / scale, np.asarray(want[1]) / scale, atol=1e-4)
  np.testing.assert_allclose(t.reward, want[2], atol=1e-3 * float(np.std(np.asarray(want[2]))))


def test_brax_training_wrappers_step_the_env():
  """brax PPO's view of the env (episode, auto-reset and vmap wrappers over `BraxEnv`): sizes and the
  shapes of a traced reset and step (traced, not compiled: test_mbmf.py runs brax's PPO on it)."""
  from brax.envs.base import Env as BraxBase
  from brax.envs.wrappers import training

  env = envs.make_env(configs.EnvConfig(episode_length=3))
  adapted = brax_env.as_brax_env(env)
  assert isinstance(adapted, BraxBase) and brax_env.as_brax_env(adapted) is adapted
  wrapped = training.wrap(adapted, episode_length=3)
  assert (wrapped.observation_size, wrapped.action_size) == (17, 6)
  assert envs.action_bounds(wrapped)[0].shape == (6,)  # through brax's `unwrapped`

  def reset_and_step(keys):
    state = wrapped.reset(keys)
    return state, wrapped.step(state, jnp.zeros((2, 6)))

  state, later = jax.eval_shape(reset_and_step, jax.random.split(jax.random.PRNGKey(0), 2))
  for s in (state, later):
    assert s.obs.shape == (2, 17) and s.reward.shape == (2,) and s.done.shape == (2,)
    assert s.pipeline_state.qpos.shape == (2, 9) and s.info["steps"].shape == (2,)
  assert jax.tree.structure(state) == jax.tree.structure(later)  # what PPO's scan over steps needs


def test_no_brax_warning_or_mjx_notice_on_a_normal_run():
  """Building and stepping the env, and importing brax's PPO after the CLI's setup, print nothing."""
  code = (
    "import warnings; warnings.simplefilter('always')\n"
    "from mbrl_jax import configs, envs, process\n"
    "process.setup_jax()\n"
    "import brax.training.agents.ppo.train\n"
    "from mbrl_jax import finetune, mbmf\n"
    "envs.make_env(configs.EnvConfig())\n"
  )
  env = {"JAX_PLATFORMS": "cpu", "MBRL_JAX_CACHE": "", "PYTHONPATH": ":".join(sys.path)}
  out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
  printed = out.stdout + out.stderr
  for noise in ("not actively being maintained", "Failed to import warp", "mujoco_warp", "settotalmass"):
    assert noise not in printed


# --- brax's other locomotion tasks: swimmer, hopper, walker2d, ant, inverted_pendulum ---

LOCOMOTION = ("swimmer", "hopper", "walker2d", "ant", "inverted_pendulum")
N_PAIRED, T_PAIRED = 4, 1000


class _Step(NamedTuple):
  """One recorded control step of a batch: obs, next_obs [N, O], action [N, A], reward, done [N]."""

  obs: jax.Array
  action: jax.Array
  next_obs: jax.Array
  reward: jax.Array
  done: jax.Array


class _Carry(NamedTuple):
  state: Any


def _brax_env(name):
  """brax's own env of the task on its mjx pipeline, with brax's defaults and solver options.

  brax's Swimmer refuses backend='mjx' in its constructor (only that check; its reset and step are
  backend-agnostic), so its instance gets brax's mjx pipeline set through brax's PipelineEnv init.
  """
  with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # brax's "not actively being maintained": the reference only
    from brax import envs as brax_envs
    from brax.envs.base import PipelineEnv

    if name != "swimmer":
      return brax_envs.get_environment(name, backend="mjx")
    ref = brax_envs.get_environment(name)
    PipelineEnv.__init__(ref, sys=ref.sys, backend="mjx", n_frames=ref._n_frames)
    return ref


def _rollout_with_resets(env, key, actions):
  """actions [T, N, A] -> _Step with [T, N, ...] leaves; an env that is done is reset (from a key of
  the step index) before its next step, so episodes that terminate early are all in the record."""

  def body(c, xs):
    t, action = xs
    nxt = jax.vmap(env.step)(c.state, action)
    fresh = jax.vmap(env.reset)(jax.random.split(jax.random.fold_in(key, t), action.shape[0]))
    done = nxt.done > 0
    pick = lambda f, s: jnp.where(done.reshape(done.shape + (1,) * (jnp.ndim(s) - 1)), f, s)
    out = _Step(c.state.obs, action, nxt.obs, jnp.broadcast_to(nxt.reward, done.shape), nxt.done)
    return _Carry(jax.tree.map(pick, fresh, nxt)), out

  state = jax.vmap(env.reset)(jax.random.split(key, actions.shape[1]))
  return jax.lax.scan(body, _Carry(state), (jnp.arange(actions.shape[0]), actions))[1]


# Each comparison compiles two MJX programs (ours and brax's: 10-47 s each with a cold cache on the
# 2-core CPU), so `make test-slow` runs them; the default suite compares HalfCheetah's with brax's
# (test_same_steps_as_brax_halfcheetah) and checks the terminations in tests/test_terminations.py.
@pytest.fixture(scope="module", params=[pytest.param(n, marks=pytest.mark.slow) for n in LOCOMOTION])
def paired(request):
  """(name, ours, brax's): the same random actions and reset keys through our env and brax's."""
  name = request.param
  spec = envs.REGISTRY[name]
  # ls_iterations None keeps the model's own options, brax's (EnvConfig's name check knows only
  # its own names; the constructor reads the solver options only)
  mine = spec.make(configs.EnvConfig(ls_iterations=None))
  action_key, reset_key = jax.random.split(jax.random.PRNGKey(11))
  actions = jax.random.uniform(action_key, (T_PAIRED, N_PAIRED, spec.action_size), minval=-1.0, maxval=1.0)
  got = jax.jit(lambda k, a: _rollout_with_resets(mine, k, a))(reset_key, actions)
  want = jax.jit(lambda k, a: _rollout_with_resets(_brax_env(name), k, a))(reset_key, actions)
  return name, jax.device_get(got), jax.device_get(want)


def test_locomotion_registry_and_boxes():
  for name in LOCOMOTION:
    spec = envs.REGISTRY[name]
    obs, act = jnp.zeros((2, spec.observation_size)), jnp.zeros((2, spec.action_size))
    assert spec.reward_fn(obs, act, obs).shape == (2,)
    assert spec.termination_fn(obs, act, obs).shape == (2,) and spec.termination_fn(obs, act, obs).dtype == bool
  cheetah = envs.REGISTRY["halfcheetah"].termination_fn(jnp.zeros((3, 17)), jnp.zeros((3, 6)), jnp.zeros((3, 17)))
  assert cheetah.shape == (3,) and not bool(jnp.any(cheetah))
  # InvertedPendulum's step takes [-1, 1] and rescales it to its motor's [-3, 3]
  pendulum = envs.REGISTRY["inverted_pendulum"].make(configs.EnvConfig())
  assert [b.tolist() for b in envs.action_bounds(pendulum)] == [[-1.0], [1.0]]
  assert envs.action_bounds(brax_env.as_brax_env(pendulum))[1].tolist() == [1.0]
  assert pendulum.mj_model.actuator_ctrlrange.tolist() == [[-3.0, 3.0]]


def test_same_steps_as_brax(paired):
  """Every step of 1000 x 4 random-action steps, resets after termination included: obs, reward and
  done as brax's env (mjx backend, brax's defaults) gives them."""
  name, got, want = paired
  np.testing.assert_array_equal(got.obs[0], want.obs[0])  # the same reset noise from the same keys
  np.testing.assert_array_equal(got.done, want.done)
  # bit-identical on a CPU (jax 0.12.1, mujoco 4.0.1); the tolerance leaves room for other devices' fusion
  scale = np.maximum(np.std(want.next_obs, axis=(0, 1)), 1e-6)
  np.testing.assert_allclose(got.next_obs / scale, want.next_obs / scale, atol=1e-4)
  np.testing.assert_allclose(got.reward, want.reward, atol=1e-3 * max(float(np.std(want.reward)), 1.0))
  if name in ("hopper", "walker2d", "inverted_pendulum"):  # random actions end these episodes
    assert want.done.sum() >= 10


def test_termination_fn_is_the_envs_done(paired):
  """From observations alone, the termination function gives the env's done on every real step."""
  name, got, _ = paired
  mine = envs.REGISTRY[name].termination_fn(got.obs, got.action, got.next_obs)
  np.testing.assert_array_equal(mine, got.done > 0)


# bounds on the planner reward's gap to the env's reward on these transitions: (mean, 99th percentile);
# measured (CPU): swimmer 0.028, 0.14; hopper 0.010, 0.036; walker2d 0.030, 0.10; ant 0.097, 0.66
_REWARD_GAP = {
  "swimmer": (0.04, 0.2),
  "hopper": (0.015, 0.05),
  "walker2d": (0.045, 0.15),
  "ant": (0.15, 1.0),
  "inverted_pendulum": (0.0, 0.0),
}


def test_planner_reward_is_close_to_env_reward(paired):
  name, got, _ = paired
  mine = np.asarray(envs.REGISTRY[name].reward_fn(got.obs, got.action, got.next_obs))
  gap = np.abs(mine - got.reward)
  mean_bound, p99_bound = _REWARD_GAP[name]
  assert gap.mean() <= mean_bound and np.percentile(gap, 99) <= p99_bound
  if name != "inverted_pendulum":  # the pendulum's reward is a constant; the others' must rank alike
    assert np.corrcoef(mine.ravel(), got.reward.ravel())[0, 1] > 0.9


def test_the_planners_objective_is_the_reward_unless_the_env_gives_its_own(paired):
  """The planner maximises `get_objective_fn`: the reward for every env but InvertedPendulum, whose
  objective breaks the reward's ties towards the rail's centre and never outweighs one living step."""
  name, got, _ = paired
  objective_fn = envs.get_objective_fn(configs.EnvConfig(name=name))
  assert envs.get_objective_fn(configs.EnvConfig()) is envs.REGISTRY["halfcheetah"].reward_fn
  if name != "inverted_pendulum":
    assert objective_fn is envs.REGISTRY[name].reward_fn
    return
  objective = np.asarray(objective_fn(got.obs, got.action, got.next_obs))
  x = got.next_obs[..., 0]
  np.testing.assert_allclose(objective, got.reward - 0.1 * x**2, rtol=1e-6)
  assert np.all(objective <= got.reward) and np.all(objective >= 0.9 * got.reward)  # |x| <= 1 m on the rail
  assert np.abs(x).max() <= 1.02
