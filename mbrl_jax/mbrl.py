"""Algorithm 1 of the paper: D_RAND -> train model -> MPC rollouts -> aggregate D_RL -> retrain.

`make_mbrl(config)` returns the stages as pure functions of (state, key). `MBRL.iteration` composes
them into one function of (state, key), which `jit(vmap(...))` can run over seeds or shard over
devices. `run_seeds()` (and `run()`, its one-seed case) calls the same stages one by one, each
`jit(vmap(stage))` over a seed axis and compiled once, so that it can time them, print progress
and checkpoint between iterations; `time_aggregate_s` covers the open-loop evaluation and the
aggregation.
"""
from __future__ import annotations

import concurrent.futures
import errno
import dataclasses
import functools
import threading
import time
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mbrl_jax import data as data_lib
from mbrl_jax import envs, models, planning, rollout, rundir
from mbrl_jax.configs import MBRLConfig
from mbrl_jax.data import Dataset, Transitions
from mbrl_jax.models import DynamicsModel
from mbrl_jax.training import ModelState, TrainMetrics, make_trainer


@struct.dataclass
class MBRLState:
  """Everything Algorithm 1 carries between iterations (and what a checkpoint holds)."""
  model: ModelState
  d_rand: Dataset
  d_rl: Dataset
  iteration: jax.Array  # scalar int32: completed iterations


class MPCResult(NamedTuple):
  transitions: Transitions  # [T, N]
  plan_info: planning.PlanInfo  # [T, N]
  qpos: jax.Array  # [T + 1, N, nq], what `render` replays


class IterationMetrics(NamedTuple):
  returns: jax.Array  # [N] simulator return of each MPC episode
  pred_return: jax.Array  # scalar: mean over steps and envs of the planner's best predicted H-step return
  train: TrainMetrics
  pred_error: jax.Array  # [len(eval_horizons)] open-loop normalized MSE on this iteration's MPC episodes
  d_rl_size: jax.Array  # scalar


class MBRL(NamedTuple):
  """Pure stage functions; jit them at the call site."""
  model: DynamicsModel
  init: Callable  # (key) -> (MBRLState, Transitions of D_RAND [T, N])
  train: Callable  # (MBRLState, key) -> (MBRLState, TrainMetrics)
  collect: Callable  # (MBRLState, key) -> MPCResult
  evaluate: Callable  # (MBRLState, Transitions [T, N]) -> pred_error [len(eval_horizons)]
  aggregate: Callable  # (MBRLState, Transitions [T, N], key) -> MBRLState
  iteration: Callable  # (MBRLState, key) -> (MBRLState, IterationMetrics)


def iteration_keys(key: jax.Array):
  """The per-stage keys of one iteration; `run()` and `MBRL.iteration` share this split."""
  train_key, collect_key, aggregate_key = jax.random.split(key, 3)
  return train_key, collect_key, aggregate_key


def d_rl_capacity(config: MBRLConfig) -> int:
  per_iteration = config.data.mpc_episodes * config.env.episode_length
  return per_iteration * (config.iterations if config.data.aggregate else 1)


def open_loop_error(model: DynamicsModel, params: Any, t: Transitions, horizons: tuple,
                    stride: int) -> jax.Array:
  """Multi-step prediction error of the model fed the episodes' real actions.

  From start states every `stride` steps, the model is rolled open loop; the error at step h is the
  mean squared difference to the real observation, per dimension, in units of the data's std.

  Args:
    t: Transitions [T, N].
    horizons: static tuple of steps h >= 1 to report.
  Returns:
    [len(horizons)] errors.
  """
  h_max = max(horizons)
  num_steps = t.obs.shape[0]
  starts = np.arange(0, num_steps - h_max + 1, stride)
  window = starts[:, None] + np.arange(h_max)[None, :]  # [S, h_max]
  actions = jnp.swapaxes(t.action[window], 0, 1)  # [h_max, S, N, A]
  truth = jnp.swapaxes(t.next_obs[window], 0, 1)  # [h_max, S, N, O]
  std = params.normalizer.obs.std

  def step(obs, xs):
    action, true_next = xs
    pred = model.predict(params, obs, action)
    return pred, jnp.mean(jnp.square((pred - true_next) / std))

  _, err = jax.lax.scan(step, t.obs[starts], (actions, truth))  # [h_max]
  return err[np.asarray(horizons) - 1]


def make_model_planner(config: MBRLConfig, model: DynamicsModel, env=None):
  """The run's planner, (params, obs, key, planner_state) -> (action, state, info).

  The config's planner over the model's keyed dynamics (its propagation), or, for the oracle
  (`dynamics.kind == 'oracle'`), over copies of `env`: then `obs` is the env's state.
  """
  if config.dynamics.kind == "oracle":
    if env is None:
      raise ValueError("dynamics.kind: the oracle plans on the simulator; pass the env")
    dynamics_fn, reward_fn = planning.make_oracle(env)
  else:
    dynamics_fn, reward_fn = models.make_dynamics_fn(model), envs.get_reward_fn(config.env)
  return planning.make_planner(config.planner, dynamics_fn, reward_fn)


@functools.lru_cache(maxsize=16)
def make_mbrl(config: MBRLConfig) -> MBRL:
  """Builds Algorithm 1's stages for `config` (cached: one set of functions, hence one compile, per config)."""
  if config.dynamics.predict_dtype == "auto":
    raise ValueError("dynamics.predict_dtype: 'auto' is decided when a run starts (precision.resolve)")
  env = envs.make_env(config.env)
  reward_fn = envs.get_reward_fn(config.env)
  obs_dim, action_dim = envs.observation_size(env), env.action_size
  model = models.make_model(config.dynamics, obs_dim, action_dim)
  trainer = make_trainer(model)
  episode_length = config.env.episode_length
  val_fraction = config.dynamics.val_fraction
  low, high = envs.action_bounds(env)
  oracle = config.dynamics.kind == "oracle"

  plan_fn = make_model_planner(config, model, env)
  random_rollout = rollout.make_rollout(
      env, rollout.random_policy(action_dim, low, high), episode_length)
  # The oracle plans from the simulator state itself, a learned model from the observation.
  mpc_rollout = rollout.make_rollout(env, rollout.batched_planner_policy(plan_fn), episode_length,
                                     observe=(lambda s: s) if oracle else None)

  def init(key):
    model_key, reset_key, rollout_key, split_key = jax.random.split(key, 4)
    n = config.data.random_episodes
    env_state = envs.reset_batch(env, reset_key, n)
    transitions = random_rollout(None, env_state, (), rollout_key).transitions
    d_rand = data_lib.add(data_lib.empty(n * episode_length, obs_dim, action_dim),
                          data_lib.flatten(transitions), split_key, val_fraction)
    state = MBRLState(
        model=trainer.init(model_key), d_rand=d_rand,
        d_rl=data_lib.empty(d_rl_capacity(config), obs_dim, action_dim),
        iteration=jnp.zeros((), jnp.int32))
    return state, transitions

  def train(state: MBRLState, key):
    view = data_lib.training_view(state.d_rand, state.d_rl, config.data.rl_fraction)
    if oracle:  # nothing to learn; the metrics' shapes stay those of a trained model
      nan = jnp.full((), jnp.nan, jnp.float32)
      return state, TrainMetrics(train_loss=nan, val_loss=nan, epoch_loss=jnp.full((config.dynamics.epochs,), jnp.nan),
                                 steps=jnp.zeros((), jnp.int32),
                                 member_score=jnp.zeros((config.dynamics.ensemble_size,), jnp.float32))
    model_state, metrics = trainer.train(state.model, view, key)
    return state.replace(model=model_state), metrics

  def collect(state: MBRLState, key) -> MPCResult:
    reset_key, rollout_key = jax.random.split(key)
    n = config.data.mpc_episodes
    env_state = envs.reset_batch(env, reset_key, n)
    planner_state = jax.tree.map(
        lambda x: jnp.broadcast_to(x, (n,) + x.shape),
        planning.init_planner_state(config.planner, action_dim, low, high))
    out = mpc_rollout(state.model.params, env_state, planner_state, rollout_key)
    return MPCResult(transitions=out.transitions, plan_info=out.infos, qpos=out.qpos)

  def evaluate(state: MBRLState, transitions: Transitions):
    if oracle:
      return jnp.full((len(config.eval_horizons),), jnp.nan, jnp.float32)
    return open_loop_error(model, state.model.params, transitions, config.eval_horizons,
                           config.eval_stride)

  def aggregate(state: MBRLState, transitions: Transitions, key):
    d_rl = state.d_rl if config.data.aggregate else data_lib.clear(state.d_rl)
    d_rl = data_lib.add(d_rl, data_lib.flatten(transitions), key, val_fraction)
    return state.replace(d_rl=d_rl, iteration=state.iteration + 1)

  def iteration(state: MBRLState, key):
    train_key, collect_key, aggregate_key = iteration_keys(key)
    state, train_metrics = train(state, train_key)
    mpc = collect(state, collect_key)
    pred_error = evaluate(state, mpc.transitions)
    state = aggregate(state, mpc.transitions, aggregate_key)
    metrics = IterationMetrics(
        returns=rollout.episode_returns(mpc.transitions),
        pred_return=jnp.mean(mpc.plan_info.best_return),
        train=train_metrics, pred_error=pred_error, d_rl_size=state.d_rl.size)
    return state, metrics

  return MBRL(model=model, init=init, train=train, collect=collect, evaluate=evaluate,
              aggregate=aggregate, iteration=iteration)


@functools.lru_cache(maxsize=16)
def batched_stages(mbrl: MBRL) -> tuple:
  """`jit(vmap(stage))` over a leading seed axis for init, train, collect, evaluate, aggregate.

  Cached per set of stages, so a run resumed (or repeated) in the same process reuses the compiled
  programs instead of tracing and compiling them again."""
  batched = lambda f: jax.jit(jax.vmap(f))
  return (batched(mbrl.init), batched(mbrl.train), batched(mbrl.collect), batched(mbrl.evaluate),
          batched(mbrl.aggregate))


def metrics_row(config: MBRLConfig, iteration: int, returns: np.ndarray, **extra: Any) -> dict:
  """One metrics.csv row; model columns are NaN where they do not apply (iteration 0 = D_RAND)."""
  row = {
      "iteration": iteration,
      "return_mean": float(np.mean(returns)),
      "return_min": float(np.min(returns)),
      "return_max": float(np.max(returns)),
      "pred_return": float("nan"),
      "train_loss": float("nan"),
      "val_loss": float("nan"),
  }
  for h in config.eval_horizons:
    row[f"pred_err_h{h}"] = float("nan")
  row.update({"train_steps": 0, "d_rand_size": 0, "d_rl_size": 0,
              "time_train_s": 0.0, "time_mpc_s": 0.0, "time_aggregate_s": 0.0, "time_iteration_s": 0.0})
  row.update(extra)
  return row


TIME_COLUMNS = ("time_train_s", "time_mpc_s", "time_aggregate_s", "time_iteration_s", "time_random_s",
                "wall_s")


def _timed(fn, *args):
  start = time.perf_counter()
  out = jax.block_until_ready(fn(*args))
  return out, time.perf_counter() - start


class Progress(NamedTuple):
  iteration: int
  total: int
  rows: list  # this iteration's metrics row, one per seed
  eta_s: float
  histories: list  # every row so far, one list per seed

  @property
  def row(self) -> dict:
    return self.rows[0]

  @property
  def history(self) -> list:
    return self.histories[0]


def _seed_rows(config: MBRLConfig, iteration: int, returns: np.ndarray, per_seed: dict, shared: dict) -> list:
  """Splits batched [S, ...] metrics into one row per seed."""
  rows = []
  for i in range(returns.shape[0]):
    extra = {k: (float(v[i]) if np.issubdtype(np.asarray(v).dtype, np.floating) else int(v[i]))
             for k, v in per_seed.items()}
    rows.append(metrics_row(config, iteration, returns[i], **extra, **shared))
  return rows


def _compile_ahead(train_fn, collect_fn, evaluate_fn, aggregate_fn, state: Any, key: jax.Array) -> dict:
  """Compiles the iteration's programs on background threads while D_RAND is collected.

  XLA compiles outside the GIL, so on a multi-core host the training and MPC programs (~30 s of
  compilation for the paper preset on the GPU) build while the device runs the random episodes. A
  compiled program lands in jit's own cache, so the later ordinary call finds it; where the
  arguments' types differ after all (or compiling fails), that call compiles (or fails) as usual.
  Not daemon threads: a process that ends while XLA is still compiling (an interrupted run, a
  script that returns early) waits for the compile instead of tearing the interpreter down under
  it, which crashes (SIGSEGV).

  Args:
    state: the abstract [S]-batched MBRLState (`jax.eval_shape` of the init stage).
    key: [S, 2] keys, or their shape.
  Returns:
    {'train' | 'collect' | 'evaluate' | 'aggregate': Future}, each done when its program is.
  """
  key_abs = jax.ShapeDtypeStruct(key.shape, key.dtype)
  futures = {name: concurrent.futures.Future() for name in ("train", "collect", "evaluate", "aggregate")}

  def build(names, make_args):
    for name, fn in names:
      try:
        fn.lower(*make_args(name)).compile()
      except Exception:  # the stage's own call reports it
        pass
      futures[name].set_result(None)

  def args(name):
    if name in ("train", "collect"):
      return state, key_abs
    transitions = jax.eval_shape(collect_fn, state, key_abs).transitions
    return (state, transitions) if name == "evaluate" else (state, transitions, key_abs)

  for group in ((("train", train_fn),), (("collect", collect_fn), ("evaluate", evaluate_fn),
                                         ("aggregate", aggregate_fn))):
    threading.Thread(target=build, args=(group, args), name=f"compile-ahead-{group[0][0]}").start()
  return futures


def run(config: MBRLConfig, out_dir: Path, resume: bool = False,
        progress_fn: Optional[Callable[[Progress], None]] = None,
        log: Callable[[str], None] = print) -> list:
  """Runs Algorithm 1 for `config.seed`; returns its metrics history (see `run_seeds`)."""
  return run_seeds(config, (config.seed,), out_dir, resume, progress_fn, log)[0]


def run_seeds(config: MBRLConfig, seeds: Sequence[int], out_dir: Path, resume: bool = False,
              progress_fn: Optional[Callable[[Progress], None]] = None,
              log: Callable[[str], None] = print) -> list:
  """Runs Algorithm 1 for several seeds at once, with a checkpoint after D_RAND and every iteration.

  Every stage is `jit(vmap(stage))` over a leading seed axis S, so S seeds cost one compilation
  and, on an accelerator, about one seed's latency. `config.seed` is ignored in favour of `seeds`.

  Args:
    config: the run's config.
    seeds: S root seeds.
    out_dir: run directory; checkpoints (all seeds in one) go to out_dir/checkpoints.
    resume: continue from the last complete checkpoint in out_dir (its metrics history included).
    progress_fn: called after D_RAND and after each iteration (after its checkpoint is written).
    log: where stage messages go.
  Returns:
    One metrics history per seed, one dict per iteration (iteration 0 = the random-data episodes).
  """
  from mbrl_jax.checkpoint import Checkpointer  # orbax is heavy; import where needed

  from mbrl_jax import precision

  out_dir = Path(out_dir)
  seeds = tuple(int(s) for s in seeds)
  if config.dynamics.predict_dtype == "auto":
    config = precision.resolve(config, log)
  # The stages never read the seed (it only makes the root key): one compilation serves all seeds.
  mbrl = make_mbrl(dataclasses.replace(config, seed=0))
  init_fn, train_fn, collect_fn, evaluate_fn, aggregate_fn = batched_stages(mbrl)
  if resume:  # Orbax reads every step's metrics JSON when it opens the directory
    for step in damaged_metrics(out_dir / "checkpoints"):
      _set_aside(out_dir, out_dir / "checkpoints" / str(step), step, "its metrics JSON does not parse", log)
  ckpt = Checkpointer(out_dir / "checkpoints")
  progress_fn = progress_fn or (lambda p: None)
  run_start = time.perf_counter()
  def record(step, state, key, histories):
    # Waits for the write to commit: an iteration counts (progress line, metrics.csv) only then.
    try:
      ckpt.save(step, (state, key), config, {"seeds": list(seeds), "histories": histories})
      ckpt.wait()
    except Exception as e:  # Orbax wraps the OS error (disk full, permissions) in its own types
      text = str(e)
      cause = next((c for c in ("No space left on device", "Permission denied", "Read-only file system",
                                "Disk quota exceeded") if c in text), text.strip().splitlines()[0][:200] if text else "")
      raise OSError(errno.EIO, f"checkpoint {step} did not commit ({cause})", str(ckpt.directory / str(step))) from e

  key, init_key = _split_batch(_root_keys(seeds))
  # Traced here once; the init call below reuses the trace.
  state_like = jax.eval_shape(init_fn, init_key)[0]
  compiled = {}
  compile_ahead = lambda: compiled.update(
      _compile_ahead(train_fn, collect_fn, evaluate_fn, aggregate_fn, state_like, init_key))
  try:
    restored = _restore_newest_intact(ckpt, checkpoint_like(mbrl, seeds), out_dir, log) if resume else None
    if resume and restored is None:
      log(f"no committed checkpoint in {ckpt.directory}: starting the run from the beginning")
    if restored is not None:
      latest, (state, key), saved = restored
      if saved["seeds"] != list(seeds):
        raise ValueError(f"checkpoint in {ckpt.directory} holds seeds {saved['seeds']}, not {list(seeds)}")
      histories = saved["histories"]
      log(f"resumed from {ckpt.directory} at iteration {latest}")
      wall_offset = histories[0][-1]["wall_s"]
      if int(state.iteration[0]) < config.iterations:  # a finished run compiles nothing
        compile_ahead()
    else:
      out_dir.mkdir(parents=True, exist_ok=True)
      rundir.write_text(out_dir / "config.json", config.to_json() + "\n")
      if config.iterations:
        compile_ahead()
      log(f"collecting D_RAND: {config.data.random_episodes} random episodes x {config.env.episode_length} steps "
          f"x {len(seeds)} seed(s) (includes compilation; the iteration's programs compile meanwhile)")
      (state, random_t), t_random = _timed(init_fn, init_key)
      wall_offset = 0.0
      rows = _seed_rows(config, 0, np.asarray(jnp.sum(random_t.reward, axis=1)),
                        {"d_rand_size": np.asarray(state.d_rand.size)},
                        {"time_random_s": t_random, "wall_s": time.perf_counter() - run_start})
      histories = [[r] for r in rows]
      record(0, state, key, histories)
      progress_fn(Progress(0, config.iterations, rows, float("nan"), histories))

    start_iteration = int(state.iteration[0])
    for it in range(start_iteration, config.iterations):
      key, (train_key, collect_key, aggregate_key) = next_iteration_keys(key)
      for future in compiled.values():  # a no-op after the first iteration
        future.result()
      it_start = time.perf_counter()
      (state, train_m), t_train = _timed(train_fn, state, train_key)
      if config.dynamics.kind != "oracle":  # the oracle learns nothing: its losses are NaN by design
        _check_training(it + 1, train_m, histories, log)
      mpc, t_mpc = _timed(collect_fn, state, collect_key)
      agg_start = time.perf_counter()
      pred_error = evaluate_fn(state, mpc.transitions)
      state = jax.block_until_ready(aggregate_fn(state, mpc.transitions, aggregate_key))
      t_agg = time.perf_counter() - agg_start
      t_iter = time.perf_counter() - it_start

      returns = np.asarray(jnp.sum(mpc.transitions.reward, axis=1))  # [S, N]
      pred_return = np.asarray(jnp.mean(mpc.plan_info.best_return, axis=(1, 2)))  # [S]
      if not np.all(np.isfinite(returns)) or not np.all(np.isfinite(pred_return)):
        raise FloatingPointError(f"iteration {it + 1}, stage mpc: non-finite return in the MPC episode "
                                 f"(simulator {returns.tolist()}, predicted {pred_return.tolist()})")
      per_seed = {"pred_return": pred_return, "train_loss": np.asarray(train_m.train_loss),
                  "val_loss": np.asarray(train_m.val_loss), "train_steps": np.asarray(train_m.steps),
                  "d_rand_size": np.asarray(state.d_rand.size), "d_rl_size": np.asarray(state.d_rl.size)}
      per_seed.update({f"pred_err_h{h}": np.asarray(pred_error[:, j]) for j, h in enumerate(config.eval_horizons)})
      rows = _seed_rows(config, it + 1, returns, per_seed, {
          "time_train_s": t_train, "time_mpc_s": t_mpc, "time_aggregate_s": t_agg, "time_iteration_s": t_iter,
          "wall_s": wall_offset + time.perf_counter() - run_start})
      for h, r in zip(histories, rows):
        h.append(r)
      record(it + 1, state, key, histories)
      done_times = [r["time_iteration_s"] for r in histories[0][1:]]
      # The first iteration pays for compilation; later ones predict the rest better.
      per_it = np.mean(done_times[1:]) if len(done_times) > 1 else done_times[0]
      progress_fn(Progress(it + 1, config.iterations, rows, per_it * (config.iterations - it - 1), histories))
  finally:
    ckpt.close()
  return histories


class ConfigMismatch(ValueError):
  """The run directory's checkpoints were written with another config."""


def _check_training(iteration: int, metrics: TrainMetrics, histories: list, log: Callable[[str], None]) -> None:
  """Stops on a non-finite training loss (before the MPC uses the model); warns on a diverging one."""
  train_loss, val_loss = np.asarray(metrics.train_loss), np.asarray(metrics.val_loss)
  if not np.all(np.isfinite(train_loss)):
    raise FloatingPointError(f"iteration {iteration}, stage train: non-finite model loss {train_loss.tolist()}")
  previous = [h[-1].get("val_loss", float("nan")) for h in histories]
  for seed, (v, p) in enumerate(zip(np.atleast_1d(val_loss), previous)):
    if np.isfinite(v) and (v > 1e3 or (np.isfinite(p) and p > 0 and v > 10 * p)):
      log(f"warning: iteration {iteration}: validation loss {v:.4g} of seed #{seed} is diverging "
          f"(previous {p:.4g}); the model may be unusable (a smaller dynamics.learning_rate helps)")


def _restore_newest_intact(ckpt, like, out_dir: Path, log: Callable[[str], None]):
  """(step, state, metrics) of the newest checkpoint that restores, or None if there is none.

  A step that fails to restore (truncated or missing files) is reported with its step and moved to
  out_dir/corrupt/ (nothing is deleted), so the run continues from the one before it.
  """
  want = sorted((tuple(x.shape), str(x.dtype)) for x in jax.tree.leaves(like))
  failed = None  # the step set aside before this one
  for step in sorted(ckpt.all_steps(), reverse=True):
    try:
      saved_shapes = ckpt.array_shapes(step)
    except Exception:  # unreadable metadata: the restore below reports the damage
      saved_shapes = want
    if saved_shapes != want:
      differ = sum(a != b for a, b in zip(saved_shapes, want)) + abs(len(saved_shapes) - len(want))
      raise ConfigMismatch(f"the arrays in {ckpt.directory}/{step} do not have the shapes config.json gives "
                           f"({differ} differ): config.json was changed after the run started")
    try:
      state, saved = ckpt.restore(step, like)
      return step, state, saved
    except Exception as e:  # Orbax raises many types for damaged files
      reason = f"{type(e).__name__}: {str(e).strip().splitlines()[0][:200] if str(e).strip() else ''}"
      if failed is not None:  # two in a row: more likely this machine than the files; move nothing more
        raise OSError(errno.EIO, f"checkpoints {step} and {failed} both fail to restore ({reason}); left in place",
                      str(ckpt.directory)) from e
      _set_aside(out_dir, ckpt.directory / str(step), step, reason, log)
      failed = step
      ckpt.reload()
  return None


def damaged_metrics(directory: Path) -> list:
  """Steps under `directory` whose committed metrics JSON is unreadable (truncated, edited)."""
  import json
  bad = []
  for step_dir in sorted(Path(directory).glob("[0-9]*")):
    if not step_dir.name.isdigit():  # Orbax's temporary directories of an unfinished write
      continue
    f = step_dir / "metrics" / "metrics"
    if f.is_file():
      try:
        json.loads(f.read_text())
      except (ValueError, UnicodeDecodeError):
        bad.append(int(step_dir.name))
  return bad


def _set_aside(out_dir: Path, step_dir: Path, step: int, reason: str, log: Callable[[str], None]) -> None:
  """Moves a damaged checkpoint step to out_dir/corrupt/ (nothing is deleted) and says so."""
  aside = out_dir / "corrupt" / f"{step}-{int(time.time())}"
  aside.parent.mkdir(parents=True, exist_ok=True)
  step_dir.rename(aside)
  log(f"checkpoint {step} is damaged ({reason}); moved to {aside}, trying the one before")


def _root_keys(seeds: Sequence[int]) -> jax.Array:
  return jnp.stack([jax.random.PRNGKey(s) for s in seeds])  # [S, 2]


def checkpoint_like(mbrl: MBRL, seeds: Sequence[int]):
  """The abstract (state, key) pytree that `run_seeds` checkpoints for these seeds."""
  return jax.eval_shape(lambda k: (jax.vmap(mbrl.init)(k)[0], k), _root_keys(seeds))


def next_iteration_keys(key: jax.Array):
  """[S, 2] run keys -> (next run keys, (train, collect, aggregate) keys of this iteration).

  The key chain of `run_seeds`; `render` follows it to re-simulate an iteration's episode."""
  key, it_key = _split_batch(key)
  return key, jax.vmap(iteration_keys)(it_key)


def _split_batch(keys: jax.Array):
  """[S, 2] keys -> two [S, 2] batches of fresh keys."""
  both = jax.vmap(jax.random.split)(keys)  # [S, 2, 2]
  return both[:, 0], both[:, 1]
