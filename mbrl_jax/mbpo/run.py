"""An MBPO run directory: the random steps, then per epoch the jitted epoch over every packed run,
the evaluation, one committed Orbax checkpoint and metrics.csv; `resume` continues from the newest
checkpoint and ends equal to an uninterrupted run.

Runs pack on one run axis (one program): seeds, and variants of the fields a program takes as data
(`MBPOConfig.packed_fields()`: SAC's step size, discount, Polyak rate, reward scale and real ratio,
the model's step size and target, s' - s or s'). Layout: config.json (the base MBPOConfig), runs.json (each run's seed and
varied fields), metrics.csv (a row per run and epoch; epoch 0 is after the random steps) and
checkpoints/ (the state of every run, the rows so far).
"""

from __future__ import annotations

import functools
import itertools
import json
import logging
import time
from pathlib import Path
from typing import Callable, NamedTuple, Optional, Sequence

import jax
import numpy as np

from mbrl_jax import checkpoint, configs, interrupts, preflight, reporting, rundir
from mbrl_jax.configs import ConfigError, MBPOConfig
from mbrl_jax.mbpo.stages import PACKED, make_mbpo, mbpo_params

logger = logging.getLogger(__name__)
RUN_FILES = ("config.json", "runs.json", "metrics.csv", "checkpoints")


class Result(NamedTuple):
  out: Path
  config: MBPOConfig  # the base config (each run's: `run_configs(config, runs)`)
  history: list  # metrics rows (metrics.csv's), every run's
  runs: list  # [{'seed': s, field: value, ...}] per packed run


def _config(config) -> MBPOConfig:
  if isinstance(config, str):
    return configs.get_mbpo_preset(config)
  if not isinstance(config, MBPOConfig):
    raise ConfigError("config", "must be an MBPOConfig or an MBPO preset's name", type(config).__name__)
  return config


def config_for(env: Optional[str], preset: Optional[str], overrides: dict, *, resume: bool = False, out=None) -> MBPOConfig:  # fmt: skip
  """The config that a run starts with (`preset`, default 'mbpo-cpu', for `env`) or that the run in
  `out` continues with (its saved one: `resume`), `overrides` ({field: value}) on top. A resume
  refuses a preset and another env; ConfigError names the field."""
  if resume:
    if out is None:
      raise ConfigError("out", "needs the run's directory to continue (--out DIR)")
    if preset is not None:
      raise ConfigError("preset", "is not for --resume: the run continues with its saved config", preset)
    config = configs.replace(saved(out)[0], **overrides)
    if env not in (None, config.env.name):
      raise ConfigError("env.name", f"differs from the run's {config.env.name!r}", env)
    return config
  if env is None:
    raise ConfigError("env.name", "needs the env to run (or --resume --out DIR)")
  return configs.replace(configs.get_mbpo_preset(preset or "mbpo-cpu", env), **overrides)


def plan_runs(config: MBPOConfig, seeds: Optional[Sequence[int]] = None, vary: Optional[dict] = None) -> list:
  """[{'seed': s, field: value, ...}]: every variant of `vary` ({packed field: [values]}) for every
  seed (default the config's), the variants outermost. ConfigError names a field that is not
  packed, a value its field refuses, or a bad seed list ('seeds')."""
  seeds = list(configs.check_seeds([config.seed] if seeds is None else seeds))
  vary = dict(vary or {})
  for field, values in vary.items():
    if field == "seed":
      raise ConfigError("vary", "does not take seed: give the seeds as seeds (--seeds)", field)
    getattr_dotted(config, field)  # an unknown field is named as such
    if field not in PACKED:
      raise ConfigError(field, f"shapes the program, so it cannot vary among packed runs (these can: {', '.join(PACKED)})")  # fmt: skip
    if not isinstance(values, (list, tuple)) or not values:
      raise ConfigError(field, "must list one or more values to vary over", values)
  variants = [dict(zip(vary, values)) for values in itertools.product(*vary.values())]
  runs = [{"seed": seed, **variant} for variant in variants for seed in seeds]
  run_configs(config, runs)  # each value checked by its field
  return runs


def getattr_dotted(config, field: str):
  """config's value of the dotted `field` (ConfigError where it has none)."""
  flat = configs.flat(config)
  if field not in flat:
    raise ConfigError(field, "is not a config field")
  return flat[field]


def run_configs(config: MBPOConfig, runs: list) -> list:
  """Each run's MBPOConfig: the base with the run's seed and varied fields."""
  return [configs.replace(config, **run) for run in runs]


def _start(out: Path, config: MBPOConfig, runs: list, resume: bool) -> None:
  """Refuses what would mix two runs; writes config.json and runs.json of a new run."""
  if resume:
    old, old_runs = saved(out)
    if old != config or old_runs != runs:
      seeds = [r["seed"] for r in runs] != [r["seed"] for r in old_runs]
      changed = [k for k, v in configs.flat(config).items() if configs.flat(old).get(k) != v] or ["seeds" if seeds else "vary"]  # fmt: skip
      raise ConfigError(changed[0], f"differs from the run in {out} (resume takes its config as saved)")
    return
  rundir.write_text(out / "config.json", config.to_json())
  rundir.write_text(out / "runs.json", json.dumps(runs))


def _rows(config: MBPOConfig, epoch: int, runs: list, metrics: dict, evaluation: dict, seconds: float) -> list:
  """One metrics row per run: [R] values, [R, V] episodes reduced to mean / std / min / max."""
  rows = []
  for i, run in enumerate(runs):
    ret = np.asarray(evaluation["return"][i], np.float64)
    row = {"epoch": epoch, "run": i, **run, "real_steps": config.init_steps + epoch * config.epoch_length}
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
  vary: Optional[dict] = None,
  resume: bool = False,
  progress_fn: Optional[Callable[[int, dict], None]] = None,
) -> Result:
  """Runs MBPO (`configs.MBPOConfig`) for every variant of `vary` and every seed of `seeds`, packed
  on one run axis: one program, the runs on its leading axis.

  Args:
    seeds: the seeds (default the config's); with `resume`, None takes the run's own.
    vary: {packed field: [values]} (`MBPOConfig.packed_fields()`); with `resume`, None takes the run's own.
    out: the run directory (new, or with `resume` the one to continue).
    progress_fn: progress_fn(epoch, row) after each epoch's checkpoint (0: the random steps): the
      first run's metrics row, plus `eta_s` and `epochs`.
  """
  config = _config(config)
  out = preflight.check_out(out)
  if resume and (seeds is None or vary is None) and (out / "runs.json").is_file():  # the run's own
    old = saved(out)[1]
    if seeds is None:
      seeds = list(dict.fromkeys(r["seed"] for r in old))
    if vary is None:
      vary = {k: list(dict.fromkeys(r[k] for r in old)) for k in old[0] if k != "seed"}
  runs = plan_runs(config, seeds, vary)
  from mbrl_jax import envs

  envs.get_spec(config.env.name, config.env.module)
  if not resume and out.exists() and any(out.iterdir()):
    raise ConfigError("out", f"{out} is not empty; pick a new directory, or resume the run in it")
  out.mkdir(parents=True, exist_ok=True)
  with rundir.lock(out):
    _start(out, config, runs, resume)
    return _loop(config, out, runs, resume, progress_fn)


def programs(config: MBPOConfig) -> tuple:
  """jit(vmap(init)), jit(vmap(epoch)), jit(vmap(evaluate)) of `config`'s program config: built
  once per program, so that runs of it in a process (a resume, other seeds or variants) reuse the
  compilations."""
  return _programs(config.program_config())


@functools.lru_cache(maxsize=4)
def _programs(program_config: MBPOConfig) -> tuple:
  mbpo = make_mbpo(program_config)
  return tuple(jax.jit(jax.vmap(f)) for f in (mbpo.init, mbpo.epoch, mbpo.evaluate))


def _inputs(config: MBPOConfig, runs: list) -> tuple:
  """(keys [R], MBPOParams [R]) of the runs: each from its own config."""
  keys = jax.vmap(jax.random.PRNGKey)(np.asarray([r["seed"] for r in runs], np.uint32))
  params = [mbpo_params(c) for c in run_configs(config, runs)]
  return keys, jax.tree.map(lambda *v: np.stack(v), *params)


def _loop(config: MBPOConfig, out: Path, runs: list, resume: bool, progress_fn) -> Result:
  init, epoch, evaluate = programs(config)
  keys, hparams = _inputs(config, runs)
  eval_keys = jax.vmap(lambda k: jax.random.fold_in(k, 7))(keys)  # the same start states every epoch
  ckpt = checkpoint.Checkpointer(out / "checkpoints", max_to_keep=2)
  try:
    step = ckpt.latest_step() if resume else None
    if step is not None:
      like = jax.eval_shape(init, keys, hparams)[0]
      saved_state, history = ckpt.restore(step, _saved(like))
      state = _unsaved(saved_state, like)
      logger.info(f"resuming {out} after epoch {step} of {config.epochs}")
    else:
      logger.info(f"mbpo: {config.env.name}, {config.steps} real steps, {_describe(runs)}; run directory {out}")
      interrupts.at("the random steps")
      start = time.perf_counter()
      state, metrics = init(keys, hparams)
      history = _rows(config, 0, runs, metrics, evaluate(state, eval_keys), time.perf_counter() - start)
      step = _commit(ckpt, 0, state, config, history, out, progress_fn, 0.0)
    times = []
    for e in range(step + 1, config.epochs + 1):
      interrupts.at(f"epoch {e}")  # what a signal's notice says is being finished
      start = time.perf_counter()
      state, metrics = epoch(state)
      rows = _rows(config, e, runs, metrics, evaluate(state, eval_keys), 0.0)
      times.append(time.perf_counter() - start)
      history = history + [{**r, "time_s": times[-1]} for r in rows]
      eta = float(np.median(times[-5:])) * (config.epochs - e)
      _commit(ckpt, e, state, config, history, out, progress_fn, eta)
  finally:
    ckpt.close()
  reporting.write_metrics_csv(out / "metrics.csv", history)  # also where the last commit's write was cut
  return Result(out, config, history, runs)


def _describe(runs: list) -> str:
  seeds = sorted({r["seed"] for r in runs})
  variants = len(runs) // len(seeds)
  return f"seeds {seeds}" + (f" x {variants} variants ({len(runs)} packed runs)" if variants > 1 else "")


def restore_latest(out: "Path | str", config: MBPOConfig, runs: list):
  """The state of every run ([R] leading) in the newest checkpoint of the MBPO run `out`."""
  like = jax.eval_shape(programs(config)[0], *_inputs(config, runs))[0]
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
  """(MBPOConfig, runs) of the MBPO run directory `out` (ConfigError 'out' where it holds none)."""
  out = Path(out)
  try:
    return MBPOConfig.from_json((out / "config.json").read_text()), json.loads((out / "runs.json").read_text())
  except OSError:
    raise ConfigError("out", f"{out} holds no MBPO run (no config.json and runs.json)")
  except (ValueError, ConfigError) as e:
    raise ConfigError("out", f"{out}/config.json is not an MBPO config ({e})")


def summary(result: Result) -> str:
  """The last evaluation of every run; over seeds, each variant's mean."""
  last = [r for r in result.history if r["epoch"] == result.history[-1]["epoch"]]
  lines = [f"MBPO {result.config.env.name}, {last[0]['real_steps']} real steps:"]
  for r in last:
    varied = "".join(f", {k} {v}" for k, v in result.runs[r["run"]].items() if k != "seed")
    lines.append(f"  seed {r['seed']}{varied}: return {r['return_mean']:.1f} +- {r['return_std']:.1f} (episode length {r['episode_length']:.0f})")  # fmt: skip
  groups = itertools.groupby(last, key=lambda r: json.dumps({k: v for k, v in result.runs[r["run"]].items() if k != "seed"}))  # fmt: skip
  for variant, rows in groups:
    rows = list(rows)
    if len(rows) > 1:
      name = ", ".join(f"{k} {v}" for k, v in json.loads(variant).items())
      lines.append(
        f"  mean over seeds{' (' + name + ')' if name else ''}: {np.mean([r['return_mean'] for r in rows]):.1f}"
      )
  return "\n".join(lines) + "\n"
