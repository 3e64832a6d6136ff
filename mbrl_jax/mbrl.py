"""Algorithm 1 of the paper: D_RAND -> train model -> MPC rollouts -> aggregate D_RL -> retrain.

`make_mbrl(config)` returns the stages as pure functions of (state, key), each run by
`jit(vmap(...))` over a leading run axis. The order of an iteration's stages (train, collect,
evaluate, aggregate, with `iteration_keys` splitting the key) lives in one place, runner.py's loop,
which times and checks each stage and stops between them on an interrupt.
The settings in `RunParams` (target, aggregation, D_RL share, learning rate) are arrays in the
state, not constants of the program, so runs that differ only in them (and in the seed) share one
compiled program: `program_config(config)` is what decides the program. The run loop (timing,
progress, checkpoints, packing and sharding runs over devices) is runner.py's.
"""

from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mbrl_jax import configs, envs, models, planning, rollout
from mbrl_jax import data as data_lib
from mbrl_jax.configs import MBRLConfig
from mbrl_jax.data import Dataset, Transitions
from mbrl_jax.models import DynamicsModel
from mbrl_jax.training import ModelState, make_trainer

# A run's settings that its program takes as data, one field per config field marked `packed`
# (but the seed, which only makes the root key): scalars for one run, [R] for R packed runs.
# predict_delta (bool: the model predicts s' - s, else s'), learning_rate (float32: the model's
# Adam step size), aggregate (bool: keep every iteration's D_RL, else only the latest),
# rl_fraction (float32: D_RL's share of a minibatch; NaN samples the union uniformly).
_PACKED = {f: v for f, v in configs.PACKED_FIELDS.items() if f != "seed"}
RunParams = NamedTuple("RunParams", [(f.rpartition(".")[2], jax.Array) for f in _PACKED])


def run_params(config: MBRLConfig) -> RunParams:
  """The config's `RunParams` (NumPy scalars: bool where the field is, else float32 with None as NaN)."""
  values = []
  for field, program_value in _PACKED.items():
    group, _, leaf = field.rpartition(".")
    value = getattr(getattr(config, group) if group else config, leaf)
    if isinstance(program_value, bool):
      values.append(np.asarray(value, bool))
    else:
      values.append(np.asarray(np.nan if value is None else value, np.float32))
  return RunParams(*values)


@struct.dataclass
class MBRLState:
  """Everything Algorithm 1 carries between iterations (and what a checkpoint holds)."""

  model: ModelState
  d_rand: Dataset
  d_rl: Dataset
  iteration: jax.Array  # scalar int32: completed iterations
  hparams: RunParams  # this run's packed settings


class MPCResult(NamedTuple):
  transitions: Transitions  # [T, N]
  qpos: jax.Array  # [T + 1, N, nq], what `render` replays
  metrics: dict  # episode_metrics's, and 'pred_return' (scalar): the planner's mean predicted return


def episode_metrics(t: Transitions) -> dict:
  """Transitions [T, N] -> {'return': [N] undiscounted returns, 'episode_length': [N] int32 steps}."""
  return {"return": rollout.episode_returns(t), "episode_length": rollout.episode_lengths(t)}


def predicted_return(best_return: jax.Array, alive) -> jax.Array:
  """The planner's mean predicted return over the steps its episode was alive: [T, N] -> scalar."""
  if alive is None:
    return jnp.mean(best_return)
  return jnp.sum(jnp.where(alive, best_return, 0.0)) / jnp.sum(alive)


def dataset_sizes(state: "MBRLState") -> dict:
  return {"d_rand_size": state.d_rand.size, "d_rl_size": state.d_rl.size}


class MBRL(NamedTuple):
  """Pure stage functions; jit them at the call site."""

  model: DynamicsModel
  env: envs.Env  # the body the stages simulate (built once here; MB-MF's expert reuses it)
  # Each stage's metrics are a dict named as metrics.csv's columns ([N] per episode, else scalars).
  init: Callable  # (key, RunParams = the config's) -> (MBRLState, D_RAND's episode_metrics and sizes)
  blank: Callable  # (key, RunParams = the config's) -> init's MBRLState before D_RAND (its types, no simulation)
  train: Callable  # (MBRLState, key) -> (MBRLState, {'train_loss', 'val_loss', 'train_steps'})
  collect: Callable  # (MBRLState, key) -> MPCResult
  evaluate: Callable  # (MBRLState, Transitions [T, N]) -> {'pred_err_h{h}': open-loop error at h}
  aggregate: Callable  # (MBRLState, Transitions [T, N], key) -> (MBRLState, dataset_sizes)


def iteration_keys(key: jax.Array):
  """The per-stage keys (train, collect, aggregate) of one iteration; runner.py and render.py share it."""
  train_key, collect_key, aggregate_key = jax.random.split(key, 3)
  return train_key, collect_key, aggregate_key


def d_rl_capacity(config: MBRLConfig) -> int:
  """Room for every iteration's MPC episodes, with or without aggregation: the capacity is a shape,
  and aggregation is per-run data (`RunParams`); without it D_RL is cleared each iteration."""
  return configs.real_steps(config, config.iterations) - configs.real_steps(config, 0)


def open_loop_error(model: DynamicsModel, params: Any, t: Transitions, horizons: tuple, stride: int) -> jax.Array:
  """Multi-step prediction error of the model fed the episodes' real actions.

  From start states every `stride` steps, the model is rolled open loop; the error at step h is the
  mean squared difference to the real observation, per dimension, in units of the data's std.

  Args:
    t: Transitions [T, N]; with `t.alive`, a window counts only if its episode lasted through it.
    horizons: static tuple of steps h >= 1 to report.
  Returns:
    [len(horizons)] errors (NaN where no window lies inside an episode).
  """
  h_max = max(horizons)
  num_steps = t.obs.shape[0]
  starts = np.arange(0, num_steps - h_max + 1, stride)
  window = starts[:, None] + np.arange(h_max)[None, :]  # [S, h_max]
  actions = jnp.swapaxes(t.action[window], 0, 1)  # [h_max, S, N, A]
  truth = jnp.swapaxes(t.next_obs[window], 0, 1)  # [h_max, S, N, O]
  std = params.normalizer.obs.std

  if t.alive is None:

    def step(obs, xs):
      action, true_next = xs
      pred = model.predict(params, obs, action)
      return pred, jnp.mean(jnp.square((pred - true_next) / std))

    _, err = jax.lax.scan(step, t.obs[starts], (actions, truth))  # [h_max]
    return err[np.asarray(horizons) - 1]
  alive = jnp.swapaxes(t.alive[window], 0, 1)  # [h_max, S, N]: the window's step h is a real one

  def masked_step(obs, xs):
    action, true_next, live = xs
    pred = model.predict(params, obs, action)
    sq = jnp.mean(jnp.square((pred - true_next) / std), axis=-1)  # [S, N]
    return pred, jnp.sum(jnp.where(live, sq, 0.0)) / jnp.sum(live)

  _, err = jax.lax.scan(masked_step, t.obs[starts], (actions, truth, alive))
  return err[np.asarray(horizons) - 1]


def make_model_planner(config: MBRLConfig, model: DynamicsModel, env=None, objective_fn=None):
  """The run's planner, (params, obs, key, planner_state) -> (action, state, info).

  The config's planner over the model's keyed dynamics (its propagation), or, for the oracle
  (`dynamics.kind == 'oracle'`), over copies of `env`: then `obs` is the env's state.
  objective_fn replaces what a model's planner maximises (None: `envs.get_objective_fn`).
  """
  termination_fn = envs.get_termination_fn(config.env)  # None where the env never terminates
  if config.dynamics.kind == "oracle":
    if env is None:
      raise ValueError("dynamics.kind: the oracle plans on the simulator; pass the env")
    dynamics_fn, reward_fn = planning.make_oracle(env)
    if termination_fn is not None:  # the simulator's own done
      termination_fn = lambda state, action, next_state: next_state.done > 0
  else:
    dynamics_fn, reward_fn = models.make_dynamics_fn(model), objective_fn or envs.get_objective_fn(config.env)
  return planning.make_planner(config.planner, dynamics_fn, reward_fn, termination_fn)


def make_mpc_rollout(config: MBRLConfig, model: DynamicsModel, env):
  """rollout(model_params, env_state [N], planner_state [N], key) -> rollout.Rollout: N MPC episodes
  of the run's planner over `model`, as Algorithm 1 collects them (MB-MF scores its expert so)."""
  # The oracle plans from the simulator state itself, a learned model from the observation.
  observe = (lambda s: s) if config.dynamics.kind == "oracle" else None
  policy = rollout.batched_planner_policy(make_model_planner(config, model, env))
  return rollout.make_rollout(env, policy, config.env.episode_length, observe=observe)


@functools.lru_cache(maxsize=16)
def make_mbrl(config: MBRLConfig) -> MBRL:
  """Builds Algorithm 1's stages for `config` (cached: one set of functions, hence one compile, per config).

  The stages read the `RunParams` fields from the state; `init` takes them (default: `config`'s).
  """
  if config.dynamics.predict_dtype == "auto":
    raise ValueError("dynamics.predict_dtype: 'auto' is decided when a run starts (precision.resolve)")
  env = envs.make_env(config.env)
  obs_dim, action_dim = envs.observation_size(env), env.action_size
  model = models.make_model(config.dynamics, obs_dim, action_dim)
  trainer = make_trainer(model)
  episode_length, val_fraction = config.env.episode_length, config.dynamics.val_fraction
  low, high = envs.action_bounds(env)
  oracle = config.dynamics.kind == "oracle"

  random_rollout = rollout.make_rollout(env, rollout.random_policy(action_dim, low, high), episode_length)
  mpc_rollout = make_mpc_rollout(config, model, env)

  default_hparams = run_params(config)

  def blank(key, hparams: RunParams = None):
    hparams = default_hparams if hparams is None else hparams
    hparams = jax.tree.map(jnp.asarray, hparams)
    model_key = jax.random.split(key, 4)[0]  # init's split: the same model parameters
    return MBRLState(
      model=trainer.init(model_key, hparams.predict_delta),
      d_rand=data_lib.empty(config.data.random_episodes * episode_length, obs_dim, action_dim),
      d_rl=data_lib.empty(d_rl_capacity(config), obs_dim, action_dim),
      iteration=jnp.zeros((), jnp.int32),
      hparams=hparams,
    )

  def init(key, hparams: RunParams = None):
    _, reset_key, rollout_key, split_key = jax.random.split(key, 4)
    state = blank(key, hparams)
    env_state = envs.reset_batch(env, reset_key, config.data.random_episodes)
    transitions = random_rollout(None, env_state, (), rollout_key).transitions
    d_rand = data_lib.add(state.d_rand, data_lib.flatten(transitions), split_key, val_fraction)
    state = state.replace(d_rand=d_rand)
    return state, {**episode_metrics(transitions), **dataset_sizes(state)}

  def train(state: MBRLState, key):
    view = data_lib.training_view(state.d_rand, state.d_rl, state.hparams.rl_fraction)
    if oracle:  # nothing to learn: NaN losses by design
      nan = jnp.full((), jnp.nan, jnp.float32)
      return state, {"train_loss": nan, "val_loss": nan, "train_steps": jnp.zeros((), jnp.int32)}
    model_state, m = trainer.train(state.model, view, key, state.hparams.learning_rate)
    metrics = {"train_loss": m.train_loss, "val_loss": m.val_loss, "train_steps": m.steps}
    return state.replace(model=model_state), metrics

  def collect(state: MBRLState, key) -> MPCResult:
    reset_key, rollout_key = jax.random.split(key)
    n = config.data.mpc_episodes
    env_state = envs.reset_batch(env, reset_key, n)
    planner_state = jax.tree.map(
      lambda x: jnp.broadcast_to(x, (n,) + x.shape), planning.init_planner_state(config.planner, action_dim, low, high)
    )
    out = mpc_rollout(state.model.params, env_state, planner_state, rollout_key)
    t = out.transitions
    metrics = {**episode_metrics(t), "pred_return": predicted_return(out.infos.best_return, t.alive)}
    return MPCResult(transitions=t, qpos=out.qpos, metrics=metrics)

  def evaluate(state: MBRLState, transitions: Transitions):
    if oracle:
      errors = jnp.full((len(config.eval_horizons),), jnp.nan, jnp.float32)
    else:
      errors = open_loop_error(model, state.model.params, transitions, config.eval_horizons, config.eval_stride)
    return {f"pred_err_h{h}": errors[j] for j, h in enumerate(config.eval_horizons)}

  def aggregate(state: MBRLState, transitions: Transitions, key):
    # Per run: the kept D_RL, or the cleared one (aggregation is data, mbrl.RunParams).
    d_rl = jax.tree.map(functools.partial(jnp.where, state.hparams.aggregate), state.d_rl, data_lib.clear(state.d_rl))
    d_rl = data_lib.add(d_rl, data_lib.flatten(transitions), key, val_fraction)
    state = state.replace(d_rl=d_rl, iteration=state.iteration + 1)
    return state, dataset_sizes(state)

  return MBRL(
    model=model, env=env, init=init, blank=blank, train=train, collect=collect, evaluate=evaluate, aggregate=aggregate
  )


def root_keys(seeds: Sequence[int]) -> jax.Array:
  """[S, 2] root keys of the runs with these seeds."""
  return jnp.stack([jax.random.PRNGKey(s) for s in seeds])


def checkpoint_like(mbrl: MBRL, num_runs: Any):
  """The abstract (state, key) pytree a runner checkpoint holds for `num_runs` runs (or a list of seeds)."""
  n = num_runs if isinstance(num_runs, int) else len(num_runs)
  # `blank`, not `init`: the same types without tracing the simulator's reset and step (seconds).
  return jax.eval_shape(lambda k: (jax.vmap(mbrl.blank)(k), k), root_keys(range(n)))


def next_iteration_keys(key: jax.Array):
  """[S, 2] run keys -> (next run keys, (train, collect, aggregate) keys of this iteration).

  The key chain of the runner; `render` follows it to re-simulate an iteration's episode."""
  key, it_key = split_batch(key)
  return key, jax.vmap(iteration_keys)(it_key)


def split_batch(keys: jax.Array):
  """[S, 2] keys -> two [S, 2] batches of fresh keys."""
  both = jax.vmap(jax.random.split)(keys)  # [S, 2, 2]
  return both[:, 0], both[:, 1]
