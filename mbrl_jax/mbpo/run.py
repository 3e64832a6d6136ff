"""An MBPO run directory: the random steps, then per epoch the jitted epoch over every packed seed,
the evaluation, one committed Orbax checkpoint and metrics.csv; `resume` continues from the newest
checkpoint and ends equal to an uninterrupted run.

Layout: config.json (the MBPOConfig), seeds.json, metrics.csv (a row per seed and epoch; epoch 0
is after the random steps) and checkpoints/ (the state of every seed, the rows so far).
"""

from __future__ import annotations

import functools
import json
import logging
import time
from pathlib import Path
from typing import Callable, NamedTuple, Optional, Sequence

import jax
import numpy as np

from mbrl_jax import checkpoint, configs, interrupts, preflight, reporting, rundir
from mbrl_jax.configs import ConfigError, MBPOConfig
from mbrl_jax.mbpo.stages import make_mbpo

logger = logging.getLogger(__name__)
RUN_FILES = ("config.json", "seeds.json", "metrics.csv", "checkpoints")


class Result(NamedTuple):
  out: Path
  config: MBPOConfig
  history: list  # metrics rows (metrics.csv's), every seed's


def _config(config) -> MBPOConfig:
  if isinstance(config, str):
    return configs.get_mbpo_preset(config)
  if not isinstance(config, MBPOConfig):
    raise ConfigError("config", "must be an MBPOConfig or an MBPO preset's name", type(config).__name__)
  return config


def _start(out: Path, config: MBPOConfig, seeds: list, resume: bool) -> None:
  """Refuses what would mix two runs; writes config.json and seeds.json of a new run."""
  saved = out / "config.json"
  if resume:
    if not saved.is_file():
      raise ConfigError("out", f"{out} holds no MBPO run to resume (no config.json)")
    try:
      old = MBPOConfig.from_json(saved.read_text())
    except (ValueError, ConfigError) as e:
      raise ConfigError("out", f"{saved} is not an MBPO config ({e})")
    if old != config or json.loads((out / "seeds.json").read_text()) != seeds:
      changed = [k for k, v in configs.flat(config).items() if configs.flat(old).get(k) != v] or ["seeds"]
      raise ConfigError(changed[0], f"differs from the run in {out} (resume takes its config as saved)")
    return
  rundir.write_text(saved, config.to_json())
  rundir.write_text(out / "seeds.json", json.dumps(seeds))


def _rows(config: MBPOConfig, epoch: int, seeds: list, metrics: dict, evaluation: dict, seconds: float) -> list:
  """One metrics row per seed: [R] values, [R, V] episodes reduced to mean / std / min / max."""
  rows = []
  for i, seed in enumerate(seeds):
    ret = np.asarray(evaluation["return"][i], np.float64)
    row = {"epoch": epoch, "seed": seed, "real_steps": config.init_steps + epoch * config.epoch_length}
    row.update(return_mean=float(ret.mean()), return_std=float(ret.std()), return_min=float(ret.min()), return_max=float(ret.max()))  # fmt: skip
    row["episode_length"] = float(np.mean(evaluation["episode_length"][i]))
    row.update({k: float(np.asarray(v[i])) for k, v in sorted(metrics.items())})
    rows.append({**row, "time_s": seconds})
  return rows


def train(
  config: "MBPOConfig | str",
  out: "Path | str",
  *,
  seeds: Optional[Sequence[int]] = None,
  resume: bool = False,
  progress_fn: Optional[Callable[[int, dict], None]] = None,
) -> Result:
  """Runs MBPO (`configs.MBPOConfig`) for every seed of `seeds` (default the config's), packed on
  one run axis: one program, the seeds on its leading axis.

  Args:
    seeds: the seeds; with `resume`, None takes the run's own.
    out: the run directory (new, or with `resume` the one to continue).
    progress_fn: progress_fn(epoch, row) after each epoch's checkpoint (0: the random steps): the
      first seed's metrics row, plus `eta_s` and `epochs`.
  """
  config = _config(config)
  saved_seeds = Path(out) / "seeds.json"
  if seeds is None:
    seeds = json.loads(saved_seeds.read_text()) if resume and saved_seeds.is_file() else [config.seed]
  seeds = [int(s) for s in seeds]
  if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
    raise ConfigError("seeds", "must be distinct integers >= 0", seeds)
  out = preflight.check_out(out)
  from mbrl_jax import envs

  envs.get_spec(config.env.name, config.env.module)
  if not resume and out.exists() and any(out.iterdir()):
    raise ConfigError("out", f"{out} is not empty; pick a new directory, or resume the run in it")
  out.mkdir(parents=True, exist_ok=True)
  with rundir.lock(out):
    _start(out, config, seeds, resume)
    return _loop(config, out, seeds, resume, progress_fn)


@functools.lru_cache(maxsize=4)
def programs(config: MBPOConfig) -> tuple:
  """jit(vmap(init)), jit(vmap(epoch)), jit(vmap(evaluate)) of `config`: built once per config,
  so that runs of one config in a process (a resume, another seed list) reuse the compilations."""
  mbpo = make_mbpo(config)
  return tuple(jax.jit(jax.vmap(f)) for f in (mbpo.init, mbpo.epoch, mbpo.evaluate))


def _loop(config: MBPOConfig, out: Path, seeds: list, resume: bool, progress_fn) -> Result:
  init, epoch, evaluate = programs(config)
  keys = _keys(seeds)
  eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 7))(keys)  # the same start states every epoch
  ckpt = checkpoint.Checkpointer(out / "checkpoints", max_to_keep=2)
  try:
    step = ckpt.latest_step() if resume else None
    if step is not None:
      like = jax.eval_shape(init, keys)[0]
      saved, history = ckpt.restore(step, _saved(like))
      state = _unsaved(saved, like)
      logger.info(f"resuming {out} after epoch {step} of {config.epochs}")
    else:
      logger.info(f"mbpo: {config.env.name}, {config.steps} real steps, seeds {seeds}; run directory {out}")
      start = time.perf_counter()
      state, metrics = init(keys)
      history = _rows(config, 0, seeds, metrics, evaluate(state, eval_keys), time.perf_counter() - start)
      step = _commit(ckpt, 0, state, config, history, out, progress_fn, 0.0)
    times = []
    for e in range(step + 1, config.epochs + 1):
      interrupts.check()
      start = time.perf_counter()
      state, metrics = epoch(state)
      rows = _rows(config, e, seeds, metrics, evaluate(state, eval_keys), 0.0)
      times.append(time.perf_counter() - start)
      history = history + [{**r, "time_s": times[-1]} for r in rows]
      eta = float(np.median(times[-5:])) * (config.epochs - e)
      _commit(ckpt, e, state, config, history, out, progress_fn, eta)
  finally:
    ckpt.close()
  reporting.write_metrics_csv(out / "metrics.csv", history)  # also where the last commit's write was cut
  return Result(out, config, history)


def _keys(seeds: list) -> jax.Array:
  return jax.vmap(jax.random.PRNGKey)(np.asarray(seeds, np.uint32))


def restore_latest(out: "Path | str", config: MBPOConfig, seeds: list):
  """The state of every seed ([R] leading) in the newest checkpoint of the MBPO run `out`."""
  like = jax.eval_shape(programs(config)[0], _keys(seeds))[0]
  ckpt = checkpoint.Checkpointer(Path(out) / "checkpoints")
  try:
    step = ckpt.latest_step()
    if step is None:
      raise ConfigError("run_dir", f"{out} holds no committed epoch")
    saved_state, _ = ckpt.restore(step, _saved(like))
  finally:
    ckpt.close()
  return _unsaved(saved_state, like)


def _saved(state) -> dict:
  """The state's leaves by index, less the empty ones (MJX's Data has zero-size fields that Orbax
  cannot save): what a checkpoint holds."""
  return {str(i): x for i, x in enumerate(jax.tree.leaves(state)) if x.size}


def _unsaved(saved: dict, like):
  """The state from `_saved`'s leaves; the empty ones rebuilt from `like` (its jax.eval_shape)."""
  leaves, tree = jax.tree.flatten(like)
  full = [saved[str(i)] if str(i) in saved else jax.numpy.zeros(x.shape, x.dtype) for i, x in enumerate(leaves)]
  return jax.tree.unflatten(tree, full)


def _commit(ckpt, step: int, state, config: MBPOConfig, history: list, out: Path, progress_fn, eta: float) -> int:
  ckpt.commit(step, _saved(state), config, history)
  reporting.write_metrics_csv(out / "metrics.csv", history)
  row = next(r for r in history if r["epoch"] == step)
  logger.info(progress_line(step, config.epochs, row, eta))
  if progress_fn is not None:
    progress_fn(step, {**row, "eta_s": eta, "epochs": config.epochs})
  return step


def progress_line(epoch: int, total: int, r: dict, eta_s: float) -> str:
  if epoch == 0:
    return f"[epoch 0/{total}] random steps: {r['real_steps']}, policy return {r['return_mean']:.1f} ({r['time_s']:.0f} s, includes compilation)"  # fmt: skip
  return (
    f"[epoch {epoch}/{total}] real steps {r['real_steps']}  return {r['return_mean']:8.1f} +- {r['return_std']:.1f}  "
    f"model val {r['model_val_loss']:.3f}  critic {r['critic_loss']:.3f}  alpha {r['alpha']:.3f}  k {r['rollout_length']:.0f}  "
    f"{r['time_s']:.0f} s/epoch  ETA {eta_s / 60:.1f} min"
  )  # fmt: skip


def saved(out: "Path | str") -> tuple:
  """(MBPOConfig, seeds) of the MBPO run directory `out` (ConfigError 'out' where it holds none)."""
  out = Path(out)
  try:
    return MBPOConfig.from_json((out / "config.json").read_text()), json.loads((out / "seeds.json").read_text())
  except OSError:
    raise ConfigError("out", f"{out} holds no MBPO run (no config.json and seeds.json)")
  except (ValueError, ConfigError) as e:
    raise ConfigError("out", f"{out}/config.json is not an MBPO config ({e})")


def summary(result: Result) -> str:
  """The last evaluation of every seed, and their mean."""
  last = [r for r in result.history if r["epoch"] == result.history[-1]["epoch"]]
  lines = [f"MBPO {result.config.env.name}, {last[0]['real_steps']} real steps:"]
  lines += [f"  seed {r['seed']}: return {r['return_mean']:.1f} +- {r['return_std']:.1f} (episode length {r['episode_length']:.0f})" for r in last]  # fmt: skip
  if len(last) > 1:
    lines.append(f"  mean over seeds: {np.mean([r['return_mean'] for r in last]):.1f}")
  return "\n".join(lines) + "\n"
