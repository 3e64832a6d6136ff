"""The commands of `python -m mbrl_jax`: each resolves its config through the options table, calls
the API and prints what the run wrote."""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path

from mbrl_jax import configs, interrupts, rundir
from mbrl_jax.cli.options import (
  MBMF_OPTIONS,
  NAMES,
  RUN_OPTIONS,
  UsageError,
  _env_fields,
  _typed,
  _usage,
  resolve_config,
  resolve_mbmf_config,
)


def setup_jax() -> None:
  """A command's process-wide settings: JAX's persistent compilation cache (MBRL_JAX_CACHE, empty
  for none), Orbax's absl lines off the terminal (their errors reach the user as one-line
  messages), and mujoco.mjx imported first without its notice for the optional Warp backend."""
  import logging

  for name in ("absl", "asyncio"):  # asyncio: Orbax's failed writes, reported again at exit
    logging.getLogger(name).setLevel(logging.CRITICAL)
  from mbrl_jax.envs import core

  core.import_mjx()
  import jax

  cache = os.environ.get("MBRL_JAX_CACHE", str(Path.home() / ".cache" / "mbrl_jax" / "xla"))
  if cache:
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def _say(text: str) -> None:
  print(text, flush=True)


@contextlib.contextmanager
def _messages():
  """The library's log records (logging.getLogger('mbrl_jax.*'), INFO and up) printed as they are
  on stdout while a command runs; the logger is as it was afterwards."""
  import logging

  handler = logging.StreamHandler(sys.stdout)
  handler.setFormatter(logging.Formatter("%(message)s"))
  logger = logging.getLogger("mbrl_jax")
  saved = logger.level, logger.propagate
  logger.addHandler(handler)
  logger.setLevel(logging.INFO)
  logger.propagate = False  # printed once, here
  try:
    yield
  finally:
    logger.removeHandler(handler)
    logger.setLevel(saved[0])
    logger.propagate = saved[1]


class _Command:
  """What the command in progress writes, for the advice after an interrupt or a failure."""

  def __init__(self, watch: interrupts.Watch):
    self.watch, self.kind, self.out = watch, "", None

  def hint(self) -> str:
    if self.out is None:
      return "nothing was written"
    if self.kind == "sweep":
      return "the same command continues the sweep"
    if self.kind == "mbmf":
      return "the same command continues (finished stages are reused)"
    committed = rundir.committed_steps(Path(self.out) / "checkpoints")
    if committed and committed[-1] >= _iterations(Path(self.out)):
      return f"the run is complete (all {committed[-1]} iterations committed in {self.out})"
    if committed:
      return f"continue with --resume --out {self.out}"
    if not Path(self.out).exists():  # the API removed what the start wrote
      return f"nothing was committed and {self.out} was removed; run the command again to start over"
    return f"nothing was committed; run the command again to start over in {self.out}"


def _iterations(out: Path) -> float:
  """The run's iteration count from its config.json (inf where it cannot be read)."""
  try:
    return configs.MBRLConfig.from_json((out / "config.json").read_text()).iterations
  except (OSError, ValueError, TypeError):
    return float("inf")


def cmd_run(args, cmd: _Command) -> int:
  from mbrl_jax import api, checkpoint, reporting
  from mbrl_jax import render as render_lib

  if args.resume:
    if args.out is None:
      raise UsageError("argument --resume: needs --out DIR, the run to continue")
    given = [o.flag for o in RUN_OPTIONS if getattr(args, o.dest, None) is not None] + (["--set"] if args.set else [])
    if given:
      raise UsageError(f"argument --resume: continues {args.out} with its saved config; drop {', '.join(given)}")
    config, typed = None, {}
  else:
    config, typed = resolve_config(args), _typed(args, RUN_OPTIONS)[1]
  out = args.out if args.out is not None or args.resume else api.default_run_dir(config, args.preset)
  cmd.kind, cmd.out = "run", out
  setup_jax()
  progress = lambda i, row: _say(reporting.progress_line(i, row["iterations"], row, row["eta_s"]))
  try:
    result = api.train(config, out, resume=args.resume, progress_fn=progress, tensorboard=args.tensorboard)
  except configs.ConfigError as e:
    names = {**NAMES, "out": "--resume", "config": "--resume"} if args.resume else NAMES
    raise _usage(e, typed, f"--preset {args.preset}", names)
  except checkpoint.ConfigMismatch as e:
    raise UsageError(f"argument --resume: {e}")
  names = ("config.json", "metrics.csv", "reward.png", "checkpoints") + (("tensorboard",) if args.tensorboard else ())
  outputs = [Path(out) / n for n in names] + ([] if args.no_render else render_lib.render_last(out))
  return _outputs(reporting.summary_table(result.history, result.config.eval_horizons) + "\n", outputs)


def _outputs(summary: str, paths) -> int:
  _say(f"\n{summary}\noutputs:\n" + "\n".join(f"  {p}" for p in paths))
  return 0


def cmd_sweep(args, cmd: _Command) -> int:
  from mbrl_jax import api, reporting, sweep

  fields, typed = _typed(args, ())
  fields.update({} if args.iterations is None else {"iterations": args.iterations})
  typed.update({} if args.iterations is None else {"iterations": "--iterations"})
  cmd.kind, cmd.out = "sweep", args.out
  try:
    fields.update(_env_fields(args))
    base = configs.replace(configs.get_preset(args.preset, args.env), **fields)
    vary = sweep.parse_vary(args.vary)
    typed.update({f: "--vary" for f in vary})
    typed.update(
      {
        sweep.STUDIES[s][0]: "--studies"
        for s in (sweep.STUDIES if "all" in args.studies else args.studies)
        if s in sweep.STUDIES
      }
    )
    setup_jax()
    _say(f"sweep directory: {args.out} (preset {args.preset})")
    api.run_sweep(
      base, args.out, studies=args.studies, seeds=args.seeds, vary=vary, time_limit=args.time_limit, devices=args.devices,
      progress_fn=lambda i, row: row["run_in_program"] == 0 and _say(reporting.sweep_progress_line(i, row)),
      command="python -m mbrl_jax " + " ".join(sys.argv[1:]),
    )  # fmt: skip
  except configs.ConfigError as e:
    raise _usage(e, typed, f"--preset {args.preset}")
  except sweep.TimeUp as e:
    _say(f"{e}; stopped at a committed checkpoint: the same command continues the sweep")
    return 0
  results = Path(args.out) / "results"
  head, runs_table = (results / "summary.md").read_text().split("\n## ")[:2]  # the rest is in the file
  return _outputs(f"{head}\n## {runs_table}", sorted(results.iterdir()))


def cmd_mbmf(args, cmd: _Command) -> int:
  from mbrl_jax import api, reporting

  config = resolve_mbmf_config(args)
  cmd.kind, cmd.out = "mbmf", args.out or str(Path(args.run_dir) / "mbmf")
  setup_jax()
  _say(
    f"mbrl-jax mbmf: {args.run_dir}, preset {args.preset}, stages {' '.join(args.stages)}; output directory: {cmd.out}"
  )
  try:
    rows = api.run_mbmf(args.run_dir, config, stages=args.stages, out=cmd.out, run_index=args.run_index)
  except configs.ConfigError as e:
    raise _usage(e, _typed(args, MBMF_OPTIONS)[1], f"--preset {args.preset}")
  names = ("config.json", "metrics.csv", "mbmf.png", *configs.MBMF_STAGES)
  return _outputs(reporting.mbmf_summary(rows), [Path(cmd.out) / n for n in names if (Path(cmd.out) / n).exists()])


def cmd_mbmf_compare(args, cmd: _Command) -> int:
  from mbrl_jax import mbmf_compare

  try:
    _say(mbmf_compare.format_comparison(mbmf_compare.compare_dirs(args.dirs)))
  except configs.ConfigError as e:
    raise _usage(e, {}, "MBMF_DIR")
  return 0


def cmd_render(args, cmd: _Command) -> int:
  from mbrl_jax import render

  problem = render.check_gl()
  if problem:
    print(f"mbrl_jax: error: {problem}", file=sys.stderr)
    return 1
  setup_jax()
  if args.policy != "mpc" and args.iteration is not None:
    raise UsageError("argument --iteration: only for --policy mpc")
  try:
    paths = render.render(args.run_dir, args.policy, args.iteration, args.steps, args.width, args.height)
  except configs.ConfigError as e:
    raise _usage(e, {}, "render")
  _say("\n".join(map(str, paths)))
  return 0


COMMANDS = {
  "run": cmd_run,
  "sweep": cmd_sweep,
  "mbmf": cmd_mbmf,
  "mbmf-compare": cmd_mbmf_compare,
  "render": cmd_render,
}
