"""The run loop shared by `train` and `sweep`: R runs packed into one program, sharded over devices.

`run(configs, out_dir)` runs Algorithm 1's stages (mbrl.py) for runs whose configs differ
only in `configs.PACKED_FIELDS` (seed, target, aggregation, D_RL share, learning rate): every stage is
`jit(vmap(stage))` over a leading run axis R, compiled once, with the run axis sharded over a
`Mesh` of the devices (`NamedSharding`, no pmap), so D devices take D times the runs in about the
same time. R is padded to a multiple of the devices used (the padding repeats the last run and is
dropped from every output). Around the stages it times them, prints progress with an ETA, writes a
checkpoint after D_RAND and after every iteration (an iteration counts only once its checkpoint has
committed) and resumes from the newest intact one. `time_aggregate_s` covers the open-loop
evaluation and the aggregation. The program's layout (mesh, padding, batched stages, placement)
is layout.py's; finding the newest intact checkpoint and setting damaged ones aside is
checkpoint.py's.
"""

from __future__ import annotations

import concurrent.futures
import logging
import threading
import time
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional, Sequence

import jax
import numpy as np
from jax.sharding import NamedSharding

from mbrl_jax import configs, distributed, interrupts, layout, mbrl, rundir
from mbrl_jax import data as data_lib
from mbrl_jax.configs import MBRLConfig
from mbrl_jax.layout import Program, make_program, run_sharding

logger = logging.getLogger(__name__)


def metrics_row(config: MBRLConfig, iteration: int, metrics: dict) -> dict:
  """One metrics.csv row from one run's host metrics (the stages' dicts, merged, and the loop's
  times): its episodes' 'return' [N] become mean, min and max; model columns are NaN where they do
  not apply (iteration 0 = D_RAND)."""
  metrics = dict(metrics)
  returns = metrics.pop("return")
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
  row.update(
    {
      "train_steps": 0,
      "d_rand_size": 0,
      "d_rl_size": 0,
      "time_train_s": 0.0,
      "time_mpc_s": 0.0,
      "time_aggregate_s": 0.0,
      "time_iteration_s": 0.0,
    }
  )
  row.update(metrics)
  return row


def _timed(fn, *args):
  start = time.perf_counter()
  out = jax.block_until_ready(fn(*args))
  return out, time.perf_counter() - start


class Progress(NamedTuple):
  iteration: int
  total: int
  rows: list  # this iteration's metrics row, one per run
  eta_s: float
  histories: list  # every row so far, one list per run

  @property
  def row(self) -> dict:
    return self.rows[0]

  @property
  def history(self) -> list:
    return self.histories[0]


def _host(x: jax.Array) -> np.ndarray:
  """A (possibly multi-process) array as one NumPy array on every process."""
  if jax.process_count() > 1:
    from jax.experimental import multihost_utils

    try:
      return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    except Exception as e:  # a collective whose peer process ended
      raise distributed.lost(e) from e
  return np.asarray(x)


def _run_rows(runs: Sequence[MBRLConfig], iteration: int, metrics: dict, steps_before, shared: dict) -> list:
  """The stages' batched host metrics ({name: [R, ...]}) -> one row per run, with its episode
  lengths' mean and minimum and the real steps counted so far (`steps_before`: [R])."""
  rows = []
  for i, config in enumerate(runs):
    lengths = metrics["episode_length"][i]  # [N]
    run = {k: v[i] for k, v in metrics.items() if k != "episode_length"}
    run = {
      k: v if k == "return" else (float(v) if np.issubdtype(v.dtype, np.floating) else int(v)) for k, v in run.items()
    }
    run.update(
      episode_length_mean=float(lengths.mean()),
      episode_length_min=int(lengths.min()),
      real_steps=int(steps_before[i] + lengths.sum()),
    )
    rows.append(metrics_row(config, iteration, {**run, **shared}))
  return rows


def _compile_ahead(train_fn, collect_fn, evaluate_fn, aggregate_fn, state: Any, key: jax.Array) -> dict:
  """Compiles the iteration's programs on background threads while D_RAND is collected.

  XLA compiles outside the GIL, so on a multi-core host the training and MPC programs (tens of
  seconds of compilation for the paper preset) build while the device runs the random episodes. A
  compiled program lands in jit's own cache, so the later ordinary call finds it; where the
  arguments' types differ after all (or compiling fails), that call compiles (or fails) as usual.
  Not daemon threads: a process that ends while XLA is still compiling (an interrupted run, a
  script that returns early) waits for the compile instead of tearing the interpreter down under
  it, which crashes (SIGSEGV).

  Args:
    state: the abstract [R]-batched MBRLState (`jax.eval_shape` of the init stage).
    key: [R, 2] keys, or their shape.
  Returns:
    {'train' | 'collect' | 'evaluate' | 'aggregate': Future}, each done when its program is.
  """
  # With the keys' own sharding: a later call whose argument shardings differ from the lowered ones
  # would trace and lower its program again (only XLA's compile comes from the cache then).
  # (Keys placed on a mesh carry a NamedSharding; plain arrays are left to the call's default.)
  sharding = getattr(key, "sharding", None)
  key_abs = jax.ShapeDtypeStruct(
    key.shape, key.dtype, sharding=sharding if isinstance(sharding, NamedSharding) else None
  )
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
    transitions = jax.eval_shape(collect_fn, state, key_abs).transitions  # collect's [R, T, N]
    return (state, transitions) if name == "evaluate" else (state, transitions, key_abs)

  for group in (
    (("train", train_fn),),
    (("collect", collect_fn), ("evaluate", evaluate_fn), ("aggregate", aggregate_fn)),
  ):
    threading.Thread(target=build, args=(group, args), name=f"compile-ahead-{group[0][0]}").start()
  return futures


def compile_program_ahead(program: Program) -> concurrent.futures.Future:
  """Compiles all five of the program's stages on background threads (for the next program of a
  sweep while the current one runs); the Future is done when they are."""
  stages = program.batched
  init_fn, train_fn, collect_fn = stages.init, stages.train, stages.collect
  evaluate_fn, aggregate_fn = stages.evaluate, stages.aggregate
  sharding = run_sharding(program.mesh)
  key_abs = jax.ShapeDtypeStruct(program.keys.shape, program.keys.dtype, sharding=sharding)
  hp_abs = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), program.hparams)
  done: concurrent.futures.Future = concurrent.futures.Future()

  def build():
    try:
      init_fn.lower(key_abs, hp_abs).compile()
      state = jax.eval_shape(init_fn, key_abs, hp_abs)[0]
      for f in _compile_ahead(train_fn, collect_fn, evaluate_fn, aggregate_fn, state, key_abs).values():
        f.result()
    except Exception:  # the stage's own call reports it
      pass
    done.set_result(None)

  threading.Thread(target=build, name="compile-ahead-program").start()
  return done


def run(
  runs: Sequence[MBRLConfig],
  out_dir: Path,
  *,
  resume: bool = False,
  progress_fn: Optional[Callable[[Progress], None]] = None,
  devices: Optional[Sequence[Any]] = None,
  compile_ahead: bool = True,
) -> list:
  """Runs Algorithm 1 for R runs in one program, with a checkpoint after D_RAND and every iteration.

  Args:
    runs: R configs that differ only in `configs.PACKED_FIELDS` (a ValueError otherwise); a
      predict dtype 'auto' is decided for all from the first.
    out_dir: the program's directory; checkpoints (all runs in one) go to out_dir/checkpoints and
      the first run's config to out_dir/config.json.
    resume: continue from the newest intact checkpoint in out_dir (its metrics history included).
    progress_fn: called after D_RAND and after each iteration (after its checkpoint is written).
    devices: the devices to shard the runs over (default: all).
    compile_ahead: compile the iteration's programs on background threads while D_RAND runs
      (False: each compiles at its first call; the metrics are the same either way).
  Returns:
    One metrics history per run, one dict per iteration (iteration 0 = the random-data episodes).
  """
  from mbrl_jax import checkpoint  # orbax is heavy; import where needed

  if runs[0].dynamics.predict_dtype == "auto":
    from mbrl_jax import precision

    dtype = precision.resolve(runs[0]).dynamics.predict_dtype
    runs = [configs.replace(c, **{"dynamics.predict_dtype": dtype}) for c in runs]
  out_dir = Path(out_dir)
  # Several processes: XLA's compiles on other threads while a stage runs deadlocked gloo's CPU
  # collectives, so each program compiles at its first call there.
  compile_ahead = compile_ahead and jax.process_count() == 1
  loop = _Loop(make_program(runs, devices), out_dir, progress_fn or (lambda p: None))
  if resume and jax.process_count() == 1:  # Orbax reads every step's metrics JSON when it opens the directory
    for step in checkpoint.damaged_metrics(out_dir / "checkpoints"):
      checkpoint.set_aside(out_dir, out_dir / "checkpoints" / str(step), step, "its metrics JSON does not parse")
  loop.open()
  try:
    restored = loop.restore() if resume else None
    if restored is None:
      state, key, histories = loop.start(compile_ahead)
    else:
      state, key, histories = restored
      if int(_host(state.iteration)[0]) < loop.config.iterations and compile_ahead:  # a finished run compiles nothing
        # The restored arrays' own types: the stages' calls below take them (no trace of init).
        loop.compile(jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), state))
    for it in range(int(_host(state.iteration)[0]), loop.config.iterations):
      state, key = loop.iteration(it + 1, state, key, histories)
  finally:
    loop.ckpt.close()
  return histories


class _Loop:
  """The host side of one program's run: its checkpoints, metrics rows, progress and safe points.
  The device work is the program's batched stages (layout.Program.batched)."""

  def __init__(self, program: Program, out_dir: Path, progress_fn):
    self.program, self.out_dir, self.progress_fn = program, out_dir, progress_fn
    self.runs, self.config, self.num_runs = program.runs, program.runs[0], len(program.runs)
    self.seeds = [c.seed for c in program.runs]
    self.key, self.init_key = (layout.place(program, k) for k in mbrl.split_batch(program.keys))
    self.compiled: dict = {}
    self.start_time, self.wall_offset = time.perf_counter(), 0.0

  def open(self) -> None:
    from mbrl_jax.checkpoint import Checkpointer

    self.ckpt = Checkpointer(self.out_dir / "checkpoints")

  def compile(self, state_like) -> None:
    s = self.program.batched
    self.compiled.update(_compile_ahead(s.train, s.collect, s.evaluate, s.aggregate, state_like, self.init_key))

  def commit(self, step: int, state, key, histories: list) -> None:
    """Waits for the write to commit: an iteration counts (progress line, metrics.csv) only then."""
    interrupts.doing(f"writing checkpoint {step}")  # no check: the finished work is committed first
    meta = {"seeds": self.seeds, "runs": [c.to_dict() for c in self.runs], "padded": self.program.num_padded}
    self.ckpt.commit(step, (state, key), self.config, {**meta, "histories": histories})
    interrupts.doing(f"iteration {step}'s report (checkpoint {step} is committed)")

  def restore(self):
    """(state, key, histories) of the newest intact checkpoint, or None if none committed. A run
    whose configs differ only in more iterations is extended: its D_RL grows to the new capacity."""
    from mbrl_jax import checkpoint

    def stages_of(step):
      runs = _runs(self.ckpt.restore_metrics(step))
      return mbrl.make_mbrl(configs.program_config(runs[0])) if _extends(runs, self.runs) else self.program.stages

    restored = checkpoint.restore_newest_intact(self.ckpt, self.program, self.out_dir, stages_of)
    if restored is None:
      logger.info(f"no committed checkpoint in {self.ckpt.directory}: starting the run from the beginning")
      return None
    latest, (state, key), saved = restored
    runs = _runs(saved)
    if (runs != list(self.runs) and not _extends(runs, self.runs)) or saved["seeds"] != self.seeds:
      raise checkpoint.ConfigMismatch(
        f"checkpoint in {self.ckpt.directory} holds other runs (seeds {saved['seeds']}, "
        f"not {self.seeds}): resume with the same runs"
      )
    if runs != list(self.runs):
      capacity = mbrl.d_rl_capacity(self.config)
      grow = lambda s: s.replace(d_rl=data_lib.resized(s.d_rl, capacity))
      state = jax.jit(jax.vmap(grow), out_shardings=run_sharding(self.program.mesh))(state)
      if distributed.is_primary():
        rundir.write_text(self.out_dir / "config.json", self.config.to_json() + "\n")
      logger.info(f"extending the run from {runs[0].iterations} to {self.config.iterations} iterations")
    histories = saved["histories"]
    logger.info(f"resumed from {self.ckpt.directory} at iteration {latest}")
    self.wall_offset = histories[0][-1]["wall_s"]
    return state, key, histories

  def start(self, compile_ahead: bool):
    """D_RAND (iteration 0), committed: (state, key, histories)."""
    init_fn = self.program.batched.init
    hparams = layout.place(self.program, self.program.hparams)
    self.out_dir.mkdir(parents=True, exist_ok=True)
    if distributed.is_primary():  # one writer of the run's files (Orbax commits the checkpoints)
      rundir.write_text(self.out_dir / "config.json", self.config.to_json() + "\n")
    if compile_ahead:
      self.compile(jax.eval_shape(init_fn, self.init_key, hparams)[0])  # traced once: the init call reuses it
    interrupts.at("collecting D_RAND")
    c = self.config
    meanwhile = "; the iteration's programs compile meanwhile" if compile_ahead else ""
    logger.info(
      f"collecting D_RAND: {c.data.random_episodes} random episodes x {c.env.episode_length} steps "
      f"x {self.num_runs} run(s) on {self.program.mesh.size} device(s) (includes compilation{meanwhile})"
    )
    (state, metrics), t_random = _timed(init_fn, self.init_key, hparams)
    times = {"time_random_s": t_random, "wall_s": time.perf_counter() - self.start_time}
    rows = _run_rows(self.runs, 0, self._real(metrics), np.zeros(self.num_runs, np.int64), times)
    histories = [[r] for r in rows]
    self.commit(0, state, self.key, histories)
    self.progress_fn(Progress(0, c.iterations, rows, float("nan"), histories))
    interrupts.check()
    return state, self.key, histories

  def iteration(self, it: int, state, key, histories: list):
    """Iteration `it` (>= 1): train, MPC, aggregate; its rows appended to `histories`, committed."""
    stages = self.program.batched
    train_fn, collect_fn, evaluate_fn, aggregate_fn = stages.train, stages.collect, stages.evaluate, stages.aggregate
    config = self.config
    key, (train_key, collect_key, aggregate_key) = layout.key_chain(self.program.mesh)(key)
    interrupts.at(f"compiling iteration {it}'s programs")
    for future in self.compiled.values():  # a no-op after the first iteration
      interrupts.wait(future)
    it_start = time.perf_counter()
    interrupts.at(f"iteration {it}'s model training")
    (state, train_m), t_train = _timed(train_fn, state, train_key)
    if config.dynamics.kind != "oracle":  # the oracle learns nothing: its losses are NaN by design
      _check_training(it, self._real(train_m), histories)
    interrupts.at(f"iteration {it}'s MPC episodes")
    mpc, t_mpc = _timed(collect_fn, state, collect_key)
    interrupts.at(f"iteration {it}'s aggregation")
    agg_start = time.perf_counter()
    pred_error = evaluate_fn(state, mpc.transitions)
    state, sizes = jax.block_until_ready(aggregate_fn(state, mpc.transitions, aggregate_key))
    t_agg = time.perf_counter() - agg_start
    times = {"time_train_s": t_train, "time_mpc_s": t_mpc, "time_aggregate_s": t_agg}
    times["time_iteration_s"] = time.perf_counter() - it_start
    times["wall_s"] = self.wall_offset + time.perf_counter() - self.start_time
    metrics = self._real({**train_m, **mpc.metrics, **pred_error, **sizes})
    _check_returns(it, metrics)
    steps_before = np.array([h[-1].get("real_steps", 0) for h in histories])
    rows = _run_rows(self.runs, it, metrics, steps_before, times)
    for h, r in zip(histories, rows):
      h.append(r)
    self.commit(it, state, key, histories)
    done_times = [r["time_iteration_s"] for r in histories[0][1:]]
    # The first iteration pays for compilation; later ones predict the rest better.
    per_it = np.mean(done_times[1:]) if len(done_times) > 1 else done_times[0]
    self.progress_fn(Progress(it, config.iterations, rows, per_it * (config.iterations - it), histories))
    interrupts.check()
    return state, key

  def _real(self, metrics: dict) -> dict:
    """The stages' [R_padded, ...] metrics as NumPy arrays of the real runs, [R, ...]."""
    return {k: _host(v)[: self.num_runs] for k, v in metrics.items()}


def _runs(saved: dict) -> list:
  """The run configs that a checkpoint's metadata records."""
  return [MBRLConfig.from_dict(d) for d in saved["runs"]]


def _extends(saved: Sequence[MBRLConfig], runs: Sequence[MBRLConfig]) -> bool:
  """Whether `runs` are the `saved` runs with more iterations."""
  return len(saved) == len(runs) and all(
    s.iterations < r.iterations and configs.replace(s, iterations=r.iterations) == r for s, r in zip(saved, runs)
  )


def _check_returns(iteration: int, metrics: dict) -> None:
  """FloatingPointError on a non-finite MPC return (simulated or predicted)."""
  returns, predicted = metrics["return"], metrics["pred_return"]
  if not np.all(np.isfinite(returns)) or not np.all(np.isfinite(predicted)):
    raise FloatingPointError(
      f"iteration {iteration}, stage mpc: non-finite return in the MPC episode "
      f"(simulator {returns.tolist()}, predicted {predicted.tolist()})"
    )


def _check_training(iteration: int, metrics: dict, histories: list) -> None:
  """Stops on a non-finite training loss (before the MPC uses the model); warns on a diverging one."""
  train_loss, val_loss = np.asarray(metrics["train_loss"]), np.asarray(metrics["val_loss"])
  if not np.all(np.isfinite(train_loss)):
    raise FloatingPointError(f"iteration {iteration}, stage train: non-finite model loss {train_loss.tolist()}")
  previous = [h[-1].get("val_loss", float("nan")) for h in histories]
  for seed, (v, p) in enumerate(zip(np.atleast_1d(val_loss), previous)):
    if np.isfinite(v) and (v > 1e3 or (np.isfinite(p) and p > 0 and v > 10 * p)):
      logger.warning(
        f"warning: iteration {iteration}: validation loss {v:.4g} of run #{seed} is diverging "
        f"(previous {p:.4g}); the model may be unusable (a smaller dynamics.learning_rate helps)"
      )
