"""The Python API: a whole run, a sweep or MB-MF from a notebook; the CLI is a thin shell over it.

    import mbrl_jax

    config = mbrl_jax.replace(mbrl_jax.get_preset("cpu"), iterations=2)
    result = mbrl_jax.train(config, out="runs/nb", progress_fn=lambda it, m: print(it, m["return_mean"]))
    result.history[-1]["return_mean"]

`train`, `run_sweep` and `run_mbmf` (not `sweep` / `mbmf`: those are the modules underneath) each take a brax-style `progress_fn(step, metrics: dict)`, called once the step's work is
committed (a run's iteration after its checkpoint), and writes the same run directory as the CLI:
config.json, metrics.csv (rewritten atomically at every step), reward.png, checkpoints/, and with
`tensorboard=True` TensorBoard event files in OUT/tensorboard/ (tensorboardX).
A run directory is held by one process at a time (rundir.lock). Everything is checked before
anything is written, and a bad value raises `ConfigError` naming its field ('out', 'seeds', a
config field...). A call that fails before its first commit leaves nothing of its own behind, so
that the same call starts afresh.
"""

from __future__ import annotations

import contextlib
import datetime
import logging
import tempfile
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional, Sequence

from mbrl_jax import configs, preflight, reporting, rundir
from mbrl_jax.configs import MBMFConfig, MBRLConfig

logger = logging.getLogger(__name__)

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


def _config(config, presets: dict, kind: type):
  """A config, or the name of one of `presets`."""
  if isinstance(config, str):
    if config not in presets:
      raise configs.ConfigError("config", f"not a config nor a preset name (presets: {', '.join(presets)})", config)
    return presets[config]
  if not isinstance(config, kind):
    raise TypeError(f"config: must be a {kind.__name__} or a preset name (got {type(config).__name__})")
  return config


@contextlib.contextmanager
def _no_leftovers(out: Path):
  """On any exception before the first commit, removes what the block wrote in `out` (the
  directory too where the block created it), so that the same call is accepted again."""
  existed = out.exists()
  try:
    yield
  except BaseException:
    if out.is_dir() and not rundir.committed_steps(out / "checkpoints"):
      rundir.remove_uncommitted(out, remove_dir=not existed)
    raise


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
  config: "MBRLConfig | str | None",
  out: "Path | str | None" = None,
  *,
  resume: bool = False,
  progress_fn: Optional[ProgressFn] = None,
  tensorboard: bool = False,
) -> Result:
  """Runs Algorithm 1 (D_RAND, then train / MPC / aggregate per iteration) for `config`.

  Args:
    config: the run's config (presets: `get_preset`; changes: `replace`) or a preset's name. With
      `resume`, None takes the one saved in `out`.
    out: the run directory (default: a new temporary directory). It must not hold another run.
    resume: continue the run in `out` from its newest intact checkpoint; its metrics end equal to
      an uninterrupted run's. A config that differs from the saved one (`saved_config`) only in
      more iterations extends the run.
    progress_fn: progress_fn(iteration, metrics) after each iteration's checkpoint (0 = D_RAND):
      the iteration's metrics.csv row, plus `eta_s` (the estimated seconds left) and `iterations`
      (the run's total).
    tensorboard: also write TensorBoard event files to out/tensorboard.
  Returns:
    Result(out, config, history).
  """
  from mbrl_jax import precision, runner

  if resume:
    out, config = _resume_config(config, out)
  else:
    if config is None:
      raise configs.ConfigError("config", "needed for a new run")
    config = _config(config, configs.PRESETS, MBRLConfig)
    preflight.check_run(config)
    out = Path(tempfile.mkdtemp(prefix="mbrl_jax-run-")) if out is None else preflight.check_out(out)
    check_fresh(out, config)
  with _no_leftovers(out), rundir.lock(out):
    if not resume and check_fresh(out, config):
      logger.info(f"starting over in {out}: it holds nothing committed")
      rundir.remove_uncommitted(out)
    if config.dynamics.predict_dtype == "auto":
      config = precision.resolve(config)
    p = config.planner
    logger.info(
      f"mbrl-jax: {config.env.name}, {config.iterations} iterations, planner {configs.planner_name(p)} "
      f"K={p.num_candidates} H={p.horizon} P={p.num_particles}, model {config.dynamics.kind} "
      f"({config.dynamics.propagation}, {config.dynamics.predict_dtype}), seed {config.seed}; run directory {out}"
    )
    title = (
      f"{config.env.name}: {configs.planner_name(config.planner)} K={config.planner.num_candidates}, "
      f"H={config.planner.horizon}, model {config.dynamics.kind}, seed {config.seed}"
    )
    on_rows, close = _writers(out, title, tensorboard)

    def on_progress(p) -> None:
      on_rows(p.history)
      if progress_fn is not None:
        progress_fn(p.iteration, {**p.row, "eta_s": p.eta_s, "iterations": config.iterations})

    try:
      [history] = runner.run([config], out, resume=resume, progress_fn=on_progress)
    finally:
      close()
    on_rows(history, new_row=False)  # a resumed finished run has had no progress call
  return Result(out, config, history)


def saved_config(out: "Path | str") -> MBRLConfig:
  """The config saved in the run directory `out` (ConfigError('out') where it holds none)."""
  if out is None:
    raise configs.ConfigError("out", "needs the run's directory to continue (--out DIR)")
  out = preflight.check_out(out)
  if not (out / "config.json").is_file():
    hint = "; start it without resume" if rundir.run_files(out) else ""
    raise configs.ConfigError("out", f"{out} holds no run (no config.json){hint}")
  try:
    return MBRLConfig.from_json((out / "config.json").read_text())
  except (ValueError, TypeError, OSError) as e:  # ConfigError is a ValueError
    raise configs.ConfigError(
      "out", f"{out}/config.json is not a valid config of this release ({e}); start the run anew"
    ) from None


def _resume_config(config, out) -> tuple:
  """(out, config) of a run to continue: the config saved in `out`, or `config` where it differs
  from that only in more `iterations` (the run is extended)."""
  saved = saved_config(out)
  if config is not None:
    config = _config(config, configs.PRESETS, MBRLConfig)
    config = configs.replace(config, **{"dynamics.predict_dtype": saved.dynamics.predict_dtype})
    new, old = configs.flat(config), configs.flat(saved)
    changed = next((f for f in new if new[f] != old.get(f) and f != "iterations"), None)
    if changed is not None:
      raise configs.ConfigError(
        changed,
        f"differs from {out}/config.json ({old.get(changed)!r}): a resume may change iterations only",
        new[changed],
      )
    if config.iterations < saved.iterations:
      raise configs.ConfigError(
        "iterations", f"must be >= the run's {saved.iterations}: a resume extends a run", config.iterations
      )
    saved = config
  preflight.check_run(saved)
  return Path(out), saved


def run_sweep(
  base: "MBRLConfig | str",
  out: "Path | str",
  *,
  studies: Sequence[str] = (),
  seeds: Sequence[int] = (0,),
  vary: "dict | Sequence[str] | None" = None,
  time_limit: Optional[float] = None,
  devices: "int | Sequence[Any] | None" = None,
  progress_fn: Optional[ProgressFn] = None,
  command: str = "",
  distributed: "bool | dict" = False,
) -> dict:
  """Runs (or continues: the same call) variants x seeds packed into few programs, sharded over devices.

  Args:
    base: the config every variant starts from, or a preset's name.
    out: the sweep directory; results/ holds summary.md, a figure per study and runs.tgz.
    studies: names of `sweep.STUDIES` (the report's ablations), or "all".
    seeds: the seeds of every variant.
    vary: {dotted field: [values]} (or ["FIELD=V1,V2", ...]), more studies of any config field.
    time_limit: stop (sweep.TimeUp) after the first iteration ending past these seconds.
    devices: shard over these devices, or the first N (default all).
    progress_fn: progress_fn(iteration, row + {'program', 'variant', 'seed', 'eta_s',
      'program_index', 'num_programs', 'iterations', 'run_in_program'}) for each run of a program
      after each of its iterations ('eta_s': the running program's; 'program_index' 0-based).
    command: the command line that summary.md records.
    distributed: run as one process of several (the same call on each): True calls
      `jax.distributed.initialize()` (SLURM's, Open MPI's or JAX's environment variables), a dict
      gives its `coordinator`, `num_processes` and `process_id` (distributed.initialize). The run
      axis spans every process's devices; only process 0 writes the sweep's files.
  Returns:
    {run index: metrics history}, the runs in `sweep.plan_sweep`'s order.
  """
  import jax

  from mbrl_jax import distributed as distributed_lib
  from mbrl_jax import sweep as sweep_lib

  if distributed:  # first: JAX's backends must not have started yet
    distributed_lib.initialize(**(distributed if isinstance(distributed, dict) else {}))

  def checked():  # everything that can refuse the sweep, before any step
    nonlocal devices
    config = _config(base, configs.PRESETS, MBRLConfig)
    parsed = vary if vary is None or isinstance(vary, dict) else sweep_lib.parse_vary(vary)
    out_dir = preflight.check_out(out)
    plan = sweep_lib.plan_sweep(config, studies, seeds, parsed or {})
    sweep_lib.check_plan_dir(plan, out_dir)
    for _, idx in plan.programs:
      preflight.check_run(plan.runs[idx[0]].config, len(idx))
    if time_limit is not None and not (isinstance(time_limit, (int, float)) and 0 <= time_limit < float("inf")):
      raise configs.ConfigError("time_limit", "must be a number of seconds >= 0", time_limit)
    if isinstance(devices, int):
      if not 1 <= devices <= len(jax.devices()):
        raise configs.ConfigError("devices", f"{len(jax.devices())} present", devices)
      devices = jax.devices()[:devices]
    return plan, out_dir

  plan, out = distributed_lib.agreed(checked)
  distributed_lib.check_same(plan.to_json(), "sweep plan", "plan")
  n = reporting.count
  logger.info(  # after every check: a refused sweep prints its one error line only
    f"sweep {out}: {n(len(plan.runs), 'run')} ({n(len(plan.runs) // len(plan.seeds), 'variant')} x "
    f"{n(len(plan.seeds), 'seed')}) in {n(len(plan.programs), 'program')}, on "
    f"{n(len(devices or jax.devices()), jax.devices()[0].platform + ' device')}"
  )

  def progress(p):
    if progress_fn is None:
      return
    idx = plan.programs[p.program][1]
    where = {"program_index": p.program, "num_programs": p.num_programs, "iterations": p.inner.total}
    for k, (i, row) in enumerate(zip(idx, p.inner.rows)):
      run = {"program": p.name, "variant": plan.runs[i].variant, "seed": plan.runs[i].seed}
      progress_fn(p.inner.iteration, {**run, **row, "eta_s": p.inner.eta_s, **where, "run_in_program": k})

  lock = rundir.LOCK_NAME if distributed_lib.is_primary() else f"{rundir.LOCK_NAME}.{jax.process_index()}"
  with contextlib.ExitStack() as stack:  # one lock per process, taken on every one or on none
    distributed_lib.agreed(lambda: stack.enter_context(rundir.lock(out, lock)))
    return sweep_lib.run_plan(plan, out, time_limit=time_limit, devices=devices, progress_fn=progress, command=command)


def run_mbmf(
  run_dir: "Path | str",
  config: "MBMFConfig | str | None" = None,
  *,
  stages: Sequence[str] = ("distill", "ppo", "mf"),
  out: "Path | str | None" = None,
  run_index: Optional[int] = None,
  progress_fn: Optional[ProgressFn] = None,
) -> list:
  """MB-MF from a finished run: distil its MPC expert, fine-tune with PPO, and PPO from scratch (MF).

  Args:
    run_dir: a directory of `train` (or a sweep's program, `run_index` picking the run, default 0),
      or an MB-MF directory, which goes on in place from its recorded expert (`mbmf.run_stages`).
    config: MBMFConfig or a preset's name (default: `configs.MBMF_PRESETS['cpu']`).
    out: output directory (default run_dir/mbmf, or an MB-MF run_dir); finished stages are reused.
    progress_fn: progress_fn(real env steps, row) after each distillation round and PPO evaluation.
  Returns:
    Every metrics row (stage mb, distill, ppo, mf), as in out/metrics.csv.
  """
  from mbrl_jax import mbmf as mbmf_lib
  from mbrl_jax import mbmf_dir

  config = _config(config or "cpu", configs.MBMF_PRESETS, MBMFConfig)
  mbmf_lib.check_stages(stages)
  run_dir = Path(run_dir)
  out = preflight.check_out(mbmf_dir.output_of(run_dir, out))  # before a lock writes anything
  with contextlib.ExitStack() as held:
    for directory in mbmf_dir.owned(run_dir, out):
      held.enter_context(rundir.lock(directory))
    return mbmf_lib.run_stages(
      run_dir, config, stages=tuple(stages), out=out, run_index=run_index, progress_fn=progress_fn
    )


def _mbpo_vary(vary) -> "dict | None":
  """`vary` as {field: values}: a dict as given, "FIELD=V1,V2" or a list of them parsed."""
  if vary is None or isinstance(vary, dict):
    return vary
  from mbrl_jax import sweep as sweep_lib

  return sweep_lib.parse_vary([vary] if isinstance(vary, str) else vary)


def sweep_mbpo(
  config: "configs.MBPOConfig | str",
  out: "Path | str",
  *,
  seeds: Optional[Sequence[int]] = None,
  vary: "dict | Sequence[str] | None" = None,
  progress_fn: Optional[ProgressFn] = None,
) -> list:
  """Runs (or continues: the same call) MBPO for every variant of `vary` over `seeds`: variants of
  the fields a program takes as data pack with the seeds into one program (as `train_mbpo`); each
  combination of the other fields (`sac.updates_per_step`, `rollout.rollouts_per_step`, ...) is a
  program of its own, run in turn under out/programs/I/. Returns [mbpo.Result] per program;
  out/summary.md holds every run's last evaluation."""
  from mbrl_jax.mbpo import run, sweep

  return sweep.sweep(run._config(config), out, seeds=seeds, vary=_mbpo_vary(vary), progress_fn=progress_fn)


def train_mbpo(
  config: "configs.MBPOConfig | str",
  out: "Path | str",
  *,
  seeds: Optional[Sequence[int]] = None,
  vary: "dict | Sequence[str] | None" = None,
  resume: bool = False,
  progress_fn: Optional[ProgressFn] = None,
):
  """Runs MBPO (SAC on branched model rollouts, `mbrl_jax.mbpo`) for every variant of `vary` and
  every seed of `seeds` (default the config's), packed into one program.

  Args:
    config: an MBPOConfig (`configs.get_mbpo_preset(name, env)`; changes: `replace`) or a preset's name.
    out: the run directory: new, or with `resume` the run to continue (with its own seeds and
      variants where `seeds` and `vary` are None; a config that differs from its saved one is
      refused, naming the field).
    vary: {field: [values]} (or ["FIELD=V1,V2", ...]) of the fields a program takes as data
      (`configs.MBPOConfig.packed_fields()`: SAC's learning_rate, discounting, tau, reward_scaling,
      real_ratio; the model's learning_rate and predict_delta); another field is refused, naming it.
    progress_fn: progress_fn(epoch, row) after each epoch's checkpoint (0: the random steps): the
      first seed's metrics.csv row, plus `eta_s` (the estimated seconds left) and `epochs`.
  Returns:
    mbpo.Result(out, config, history): every seed's metrics rows.
  """
  from mbrl_jax.mbpo import run

  return run.train(config, out, seeds=seeds, vary=_mbpo_vary(vary), resume=resume, progress_fn=progress_fn)


def evaluate(run_dir: "Path | str", *, policy: str = "auto", episodes: int = 10, seed: int = 0, run_index: int = 0) -> dict:  # fmt: skip
  """A run's agent for `episodes` episodes in Gymnasium's own MuJoCo task of its body
  (`HalfCheetah-v5`, ...; reset seeds seed, seed + 1, ...), to set beside published tables.

  Args:
    run_dir: a directory of `train` or `train_mbpo`, or with `policy` an MB-MF stage, `run_dir/mbmf`'s.
    policy: 'auto' (MBPO's policy, else the MPC planner with its final model), 'mpc', 'mbpo' or an
      MB-MF stage ('distill', 'ppo', 'mf').
    run_index: which packed run (seed) of the directory.
  Returns:
    {'task', 'policy', 'returns' [episodes], 'lengths' [episodes], 'return_mean', 'return_std'}.
  """
  from mbrl_jax import gymnasium_eval

  return gymnasium_eval.evaluate(run_dir, policy=policy, episodes=episodes, seed=seed, run_index=run_index)


def render_video(run_dir: "Path | str", *, policy: str = "mpc", iteration: Optional[int] = None, steps: Optional[int] = None, width: int = 320, height: int = 240) -> tuple:  # fmt: skip
  """An MP4 and a GIF of a run's MPC episode (`policy` 'mpc', of `iteration`, default the last) or
  of an MB-MF stage's policy, written under run_dir/videos; returns their paths."""
  from mbrl_jax import render as render_lib

  return render_lib.render(run_dir, policy, iteration, steps, width, height)


def compare_mbmf(
  dirs: Sequence["Path | str"], *, mf_dirs: Optional[Sequence] = None, plot: Optional[Path] = None
) -> dict:
  """MF's real steps to reach each point of the seed-mean MB-MF curve, and their ratio, from MB-MF
  output directories (one per seed), MF's from theirs or `mf_dirs`; `plot`: a PNG of the curves."""
  from mbrl_jax import mbmf_compare

  return mbmf_compare.compare_dirs(dirs, mf_dirs, plot)
