"""The Python API: a whole run, a sweep or MB-MF from a notebook; the CLI is a thin shell over it.

    import mbrl_jax

    config = mbrl_jax.replace(mbrl_jax.get_preset("cpu"), iterations=2)
    result = mbrl_jax.train(config, out="runs/nb", progress_fn=lambda it, m: print(it, m["return_mean"]))
    result.history[-1]["return_mean"]

`train`, `run_sweep` and `run_mbmf` (not `sweep` / `mbmf`: those are the modules underneath) each take a brax-style `progress_fn(step, metrics: dict)`, called once the step's work is
committed (a run's iteration after its checkpoint), and writes the same run directory as the CLI:
config.json, metrics.csv (rewritten atomically at every step), reward.png, checkpoints/, and with
`tensorboard=True` TensorBoard event files in OUT/tensorboard/ (tensorboardX).
A run directory is held by one process at a time (rundir.lock); a bad value raises ValueError
naming the config field.
"""

from __future__ import annotations

import datetime
import tempfile
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional, Sequence

from mbrl_jax import configs, rundir
from mbrl_jax.configs import MBMFConfig, MBRLConfig

ProgressFn = Callable[[int, dict], None]


class Result(NamedTuple):
  """What `train` returns."""

  out: Path  # the run directory
  config: MBRLConfig  # the config run (its predict dtype decided)
  history: list  # metrics rows, one per iteration (0 = D_RAND), as in metrics.csv


class NotFresh(configs.ConfigError):
  """`out` holds (part of) another run; the message names what is there (field 'out')."""

  def __init__(self, message: str):
    super().__init__("out", message)


def default_run_dir(config: MBRLConfig, preset: str = "custom") -> Path:
  """runs/ENV-PRESET-sSEED-TIMESTAMP, the CLI's default."""
  stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
  return Path("runs") / f"{config.env.name}-{preset}-s{config.seed}-{stamp}"


def check_fresh(out: Path, config: MBRLConfig) -> bool:
  """Whether a new run of `config` may start in `out`; NotFresh if not.

  True when `out` holds leftovers of a start that committed nothing (a Ctrl-C or kill before the
  first checkpoint) with no config or this one: the run starts over there (`clear_leftovers`).
  """
  out = Path(out)
  present = rundir.run_files(out)
  if not present:
    return False
  if rundir.committed_steps(out / "checkpoints"):
    if "config.json" in present:
      raise NotFresh(f"{out} already holds a run; resume it or pick another directory")
    raise NotFresh(
      f"{out} holds part of a run ({', '.join(present)}) but no config.json, so it cannot be "
      "resumed; remove it or pick another directory"
    )
  if "config.json" in present:
    try:
      saved = MBRLConfig.from_json((out / "config.json").read_text())
      if config.dynamics.predict_dtype == "auto":  # config.json holds the dtype 'auto' decided
        saved = configs.replace(saved, **{"dynamics.predict_dtype": "auto"})
      same = saved == config
    except (ValueError, TypeError, OSError):
      same = False
    if not same:
      raise NotFresh(f"{out} holds another run's config.json (nothing committed); remove it or pick another directory")
  return True


def _writers(out: Path, title: str, tensorboard: bool):
  """(on_rows(history), close()): metrics.csv, reward.png and TensorBoard scalars after each step."""
  from mbrl_jax import reporting

  writer = None
  if tensorboard:
    from tensorboardX import SummaryWriter

    writer = SummaryWriter(str(out / "tensorboard"))

  def on_rows(history: list, new_row: bool = True) -> None:
    # Rewritten atomically every time, so a killed run keeps exactly its committed iterations.
    reporting.write_metrics_csv(out / "metrics.csv", history)
    reporting.plot_rewards(out / "reward.png", history, title)
    if writer is not None and new_row:
      row = history[-1]
      for k, v in row.items():
        if k != "iteration" and isinstance(v, (int, float)) and v == v:
          writer.add_scalar(k, v, row["iteration"])
      writer.flush()

  def close() -> None:
    if writer is not None:
      writer.close()

  return on_rows, close


def train(
  config: Optional[MBRLConfig],
  out: Optional[Path] = None,
  *,
  resume: bool = False,
  progress_fn: Optional[ProgressFn] = None,
  tensorboard: bool = False,
  log: Callable[[str], None] = print,
  watch: Any = None,
) -> Result:
  """Runs Algorithm 1 (D_RAND, then train / MPC / aggregate per iteration) for `config`.

  Args:
    config: the run's config (presets: `get_preset`; changes: `replace`). With `resume`, None
      takes the one saved in `out`.
    out: the run directory (default: a new temporary directory). It must not hold another run.
    resume: continue the run in `out` from its newest intact checkpoint; its metrics end equal to
      an uninterrupted run's.
    progress_fn: progress_fn(iteration, metrics) after each iteration's checkpoint (0 = D_RAND):
      the iteration's metrics.csv row, plus `eta_s`, the estimated seconds left.
    tensorboard: also write TensorBoard event files to out/tensorboard.
    log: where stage messages go.
    watch: an entered `interrupts.Watch` (the CLI's): a signal stops the run at its next safe point.
  Returns:
    Result(out, config, history).
  """
  from mbrl_jax import interrupts, precision, runner

  if out is None:
    if resume:
      raise ValueError("out: resume needs the run directory")
    out = Path(tempfile.mkdtemp(prefix="mbrl_jax-run-"))
  out = Path(out)
  if resume:
    if not (out / "config.json").is_file():
      raise ValueError(f"out: {out} holds no run to resume (no config.json)")
    saved = MBRLConfig.from_json((out / "config.json").read_text())
    if (
      config is not None
      and configs.replace(config, **{"dynamics.predict_dtype": saved.dynamics.predict_dtype}) != saved
    ):
      raise ValueError(f"config: differs from the one saved in {out}/config.json; resume with that one (config=None)")
    config = saved
  elif config is None:
    raise ValueError("config: needed for a new run")
  with rundir.lock(out):
    if not resume and check_fresh(out, config):
      log(f"starting over in {out}: it holds nothing committed")
      rundir.remove_uncommitted(out)
    if config.dynamics.predict_dtype == "auto":
      config = precision.resolve(config, log)
    title = (
      f"{config.env.name}: {configs.planner_name(config.planner)} K={config.planner.num_candidates}, "
      f"H={config.planner.horizon}, model {config.dynamics.kind}, seed {config.seed}"
    )
    on_rows, close = _writers(out, title, tensorboard)

    def on_progress(p) -> None:
      on_rows(p.history)
      if progress_fn is not None:
        progress_fn(p.iteration, {**p.row, "eta_s": p.eta_s})

    try:
      history = runner.run(
        config, out, resume=resume, progress_fn=on_progress, log=log, watch=watch or interrupts.INACTIVE
      )
    finally:
      close()
    on_rows(history, new_row=False)  # a resumed finished run has had no progress call
  return Result(out, config, history)


def run_sweep(
  base: MBRLConfig,
  out: "Path | str",
  *,
  studies: Sequence[str] = (),
  seeds: Sequence[int] = (0,),
  vary: Optional[dict] = None,
  time_limit: Optional[float] = None,
  devices: Optional[Sequence[Any]] = None,
  progress_fn: Optional[ProgressFn] = None,
  log: Callable[[str], None] = print,
  command: str = "",
  watch: Any = None,
) -> dict:
  """Runs (or continues: the same call) variants x seeds packed into few programs, sharded over devices.

  Args:
    base: the config every variant starts from.
    out: the sweep directory; results/ holds summary.md, a figure per study and runs.tgz.
    studies: names of `sweep.STUDIES` (the report's ablations).
    seeds: the seeds of every variant.
    vary: {dotted field: [values]}, more studies of any config field.
    time_limit: stop (sweep.TimeUp) after the first iteration ending past these seconds.
    progress_fn: progress_fn(iteration, row + {'program', 'variant', 'seed', 'eta_s',
      'program_index', 'num_programs', 'iterations', 'run_in_program'}) for each run of a program
      after each of its iterations ('eta_s': the running program's; 'program_index' 0-based).
  Returns:
    {run index: metrics history}, the runs in `sweep.plan_sweep`'s order.
  """
  from mbrl_jax import sweep as sweep_lib

  out = Path(out)  # the README's example passes a str
  plan = sweep_lib.plan_sweep(base, studies, seeds, vary or {})

  def progress(p):
    if progress_fn is None:
      return
    idx = plan.programs[p.program][1]
    where = {"program_index": p.program, "num_programs": p.num_programs, "iterations": p.inner.total}
    for k, (i, row) in enumerate(zip(idx, p.inner.rows)):
      run = {"program": p.name, "variant": plan.runs[i].variant, "seed": plan.runs[i].seed}
      progress_fn(p.inner.iteration, {**run, **row, "eta_s": p.inner.eta_s, **where, "run_in_program": k})

  with rundir.lock(out):
    histories = sweep_lib.run_sweep(plan, out, time_limit, devices, log=log, progress_fn=progress, watch=watch)
    sweep_lib.write_results(plan, out, histories, command)
  return histories


def run_mbmf(
  run_dir: Path,
  config: Optional[MBMFConfig] = None,
  *,
  stages: Sequence[str] = ("distill", "ppo", "mf"),
  out: Optional[Path] = None,
  run_index: int = 0,
  progress_fn: Optional[ProgressFn] = None,
  log: Callable[[str], None] = print,
  watch: Any = None,
) -> list:
  """MB-MF from a finished run: distil its MPC expert, fine-tune with PPO, and PPO from scratch (MF).

  Args:
    run_dir: a directory of `train` (or one program of a sweep, `run_index` picking the run).
    config: MBMFConfig (default: `configs.MBMF_PRESETS['cpu']`).
    out: output directory (default run_dir/mbmf); finished stages there are reused.
    progress_fn: progress_fn(real env steps, row) after each distillation round and PPO evaluation.
  Returns:
    Every metrics row (stage mb, distill, ppo, mf), as in out/metrics.csv.
  """
  from mbrl_jax import mbmf as mbmf_lib

  config = config or configs.MBMF_PRESETS["cpu"]
  return mbmf_lib.run_mbmf(
    Path(run_dir),
    config,
    stages=tuple(stages),
    out_dir=out,
    log=log,
    run_index=run_index,
    watch=watch,
    progress_fn=progress_fn,
  )
