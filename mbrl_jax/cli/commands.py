"""The commands of `python -m mbrl_jax`: each resolves its config through the options table, calls
the API and prints what it wrote."""

from __future__ import annotations

import contextlib
import logging
import os
import sys
from pathlib import Path

from mbrl_jax import configs, distributed, rundir
from mbrl_jax.cli import options
from mbrl_jax.cli.options import UsageError, typed, usage


def setup_jax() -> None:
  """A command's process-wide settings: JAX's persistent compilation cache (MBRL_JAX_CACHE, empty
  for none), Orbax's absl lines off the terminal (their errors reach the user as one line), and
  mujoco.mjx imported first without its notice about the optional Warp backend."""
  for name in ("absl", "asyncio"):  # asyncio: Orbax's failed writes, reported again at exit
    logging.getLogger(name).setLevel(logging.CRITICAL)
  from mbrl_jax.envs import core

  core.import_mjx()
  import jax

  cache = os.environ.get("MBRL_JAX_CACHE", str(Path.home() / ".cache" / "mbrl_jax" / "xla"))
  if cache:
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


@contextlib.contextmanager
def messages():
  """The library's log records (INFO and up) printed on stdout while a command runs; the logger is
  as it was afterwards (printed once, here: it does not propagate meanwhile)."""
  handler, logger = logging.StreamHandler(sys.stdout), logging.getLogger("mbrl_jax")
  handler.setFormatter(logging.Formatter("%(message)s"))
  saved = logger.level, logger.propagate
  logger.addHandler(handler)
  logger.setLevel(logging.INFO)
  logger.propagate = False
  try:
    yield
  finally:
    logger.removeHandler(handler)
    logger.setLevel(saved[0])
    logger.propagate = saved[1]


class Command:
  """What the command in progress writes (`kind`, `out`), for the advice after an interrupt or a
  failure, and what its ConfigErrors become (`given`: field -> the option that gave it; `base`: what
  the other fields came from; `names`: the arguments of fields that are not config fields)."""

  kind, out, given, base, names = "run", None, {}, "", options.NAMES

  def hint(self, error: BaseException | None = None) -> str:
    return rundir.advice(self.out, self.kind, error)

  def usage(self, e: configs.ConfigError) -> UsageError:
    return usage(e, self.given, self.base, self.names)


def _say(text: str) -> int:
  print(text, flush=True)
  return 0


def _outputs(summary: str, paths) -> int:
  return _say(f"\n{summary}\noutputs:\n" + "\n".join(f"  {p}" for p in paths))


def cmd_run(args, cmd: Command) -> int:
  from mbrl_jax import api, checkpoint, render, reporting

  fields, cmd.given = typed(args, options.RUN_OPTIONS)
  cmd.base = f"--preset {args.preset}"
  if args.resume:  # options change the saved config: more --iterations extends the run
    cmd.names = {**options.NAMES, "out": "--resume", "config": "--resume"}
    if args.out is None:
      raise configs.ConfigError("out", "needs --out DIR, the run to continue")
    config = configs.replace(api.saved_config(args.out), **fields) if fields else None
  else:
    config = options.resolve_config(args)
  cmd.out = args.out if args.out is not None else api.default_run_dir(config, args.preset)
  setup_jax()
  progress = lambda i, row: _say(reporting.progress_line(i, row["iterations"], row, row["eta_s"]))  # noqa: E731
  try:
    result = api.train(config, cmd.out, resume=args.resume, progress_fn=progress, tensorboard=args.tensorboard)
  except checkpoint.ConfigMismatch as e:
    raise UsageError(f"argument --resume: {e}")
  names = (*rundir.RUN_FILES, *(("tensorboard",) if args.tensorboard else ()))
  outputs = [Path(cmd.out) / n for n in names] + ([] if args.no_render else render.render_last(cmd.out))
  return _outputs(reporting.summary_table(result.history, result.config.eval_horizons) + "\n", outputs)


def cmd_sweep(args, cmd: Command) -> int:
  from mbrl_jax import api, envs, reporting, sweep

  fields, cmd.given = typed(args, options.RUN_OPTIONS[:1])  # --iterations and --set
  studies = sweep.STUDIES if "all" in args.studies else [s for s in args.studies if s in sweep.STUDIES]
  cmd.given.update({sweep.STUDIES[s][0]: "--studies" for s in studies})
  cmd.kind, cmd.out, cmd.base = "sweep", args.out, f"--preset {args.preset}"
  modules = envs.module_fields(args.env, args.env_module)
  base = configs.replace(configs.get_preset(args.preset, args.env), **{**modules, **fields})
  vary = sweep.parse_vary(args.vary)
  cmd.given.update({f: "--vary" for f in vary})
  where = {"coordinator": args.coordinator, "num_processes": args.num_processes, "process_id": args.process_id}
  if args.distributed or any(v is not None for v in where.values()):
    distributed.initialize(**where)  # before anything starts JAX's backends
  setup_jax()
  _say(f"sweep directory: {args.out} (preset {args.preset})")
  first = lambda i, row: row["run_in_program"] == 0 and distributed.is_primary()  # noqa: E731
  try:
    api.run_sweep(
      base, args.out, studies=args.studies, seeds=args.seeds, vary=vary, time_limit=args.time_limit, devices=args.devices,
      progress_fn=lambda i, row: first(i, row) and _say(reporting.sweep_progress_line(i, row)),
      command=" ".join(["python -m mbrl_jax", *sys.argv[1:]]),
    )  # fmt: skip
  except sweep.TimeUp as e:
    return _say(f"{e}; stopped at a committed checkpoint: the same command continues the sweep")
  if not distributed.is_primary():
    return _say(f"process {distributed.process_index()}: done (process 0 writes {args.out}/results)")
  results = Path(args.out) / "results"
  head, runs_table = (results / "summary.md").read_text().split("\n## ")[:2]  # the rest is in the file
  return _outputs(f"{head}\n## {runs_table}", sorted(results.iterdir()))


def cmd_mbmf(args, cmd: Command) -> int:
  from mbrl_jax import api, reporting

  config = options.resolve(args, options.MBMF_OPTIONS, lambda: configs.get_mbmf_preset(args.preset))
  cmd.kind, cmd.out = "mbmf", args.out or str(Path(args.run_dir) / "mbmf")
  cmd.given, cmd.base = typed(args, options.MBMF_OPTIONS)[1], f"--preset {args.preset}"
  setup_jax()
  _say(f"mbrl-jax mbmf: {args.run_dir}, preset {args.preset}, stages {' '.join(args.stages)}; output: {cmd.out}")
  rows = api.run_mbmf(args.run_dir, config, stages=args.stages, out=cmd.out, run_index=args.run_index)
  names = ("config.json", "metrics.csv", "mbmf.png", *configs.MBMF_STAGES)
  return _outputs(reporting.mbmf_summary(rows), [Path(cmd.out) / n for n in names if (Path(cmd.out) / n).exists()])


def cmd_mbpo(args, cmd: Command) -> int:
  from mbrl_jax import api, envs, sweep

  setup_jax()  # first: mbrl_jax.mbpo imports brax, which imports mujoco.mjx
  from mbrl_jax.mbpo import run, stages

  fields, cmd.given = typed(args, options.MBPO_OPTIONS)
  name = args.preset or "mbpo-cpu"
  cmd.kind, cmd.base = "mbpo", f"--preset {name}"
  cmd.names = {k: v for k, v in options.NAMES.items() if k != "steps"}  # MBPO's steps is a config field
  if args.resume:
    cmd.names = {**cmd.names, "out": "--resume"}
  modules = envs.module_fields(args.env, args.env_module) if args.env and not args.resume else {}
  config = run.config_for(args.env, args.preset, {**modules, **fields}, resume=args.resume, out=args.out)
  vary = sweep.parse_vary(args.vary)
  cmd.given.update({f: "--vary" for f in vary})
  cmd.out = args.out
  if any(f not in stages.PACKED for f in vary):  # programs of their own: a sweep (the same command continues it)
    if args.out is None:
      raise configs.ConfigError(
        "out", "needs --out DIR for a sweep of several programs (the same command continues it)"
      )
    results = api.sweep_mbpo(config, cmd.out, seeds=args.seeds, vary=vary)
    return _outputs("".join(map(run.summary, results)), [Path(cmd.out) / n for n in ("summary.md", "programs")])
  cmd.out = args.out if args.out is not None else api.default_run_dir(config, name)
  result = api.train_mbpo(config, cmd.out, seeds=args.seeds, vary=vary or None, resume=args.resume)
  return _outputs(run.summary(result), [Path(cmd.out) / n for n in run.RUN_FILES])


def cmd_evaluate(args, cmd: Command) -> int:
  cmd.kind, cmd.out, cmd.base = "evaluate", args.run_dir, "evaluate"
  setup_jax()
  from mbrl_jax import gymnasium_eval

  r = gymnasium_eval.evaluate(args.run_dir, policy=args.policy, episodes=args.episodes, seed=args.seed, run_index=args.run_index)  # fmt: skip
  lengths = f"episode lengths {min(r['lengths'])}-{max(r['lengths'])}"
  return _say(f"{r['task']}, {r['policy']} of {args.run_dir}: return {r['return_mean']:.1f} +- {r['return_std']:.1f} over {len(r['returns'])} episodes ({lengths})")  # fmt: skip


def cmd_mbmf_compare(args, cmd: Command) -> int:
  from mbrl_jax import mbmf_compare

  cmd.base = "MBMF_DIR"
  return _say(mbmf_compare.format_comparison(mbmf_compare.compare_dirs(args.dirs)))


def cmd_render(args, cmd: Command) -> int:
  from mbrl_jax import render

  cmd.kind, cmd.out, cmd.base = "render", args.run_dir, "render"
  problem = render.check_gl()
  if problem:
    print(f"mbrl_jax: error: {problem}", file=sys.stderr)
    return 1
  setup_jax()
  paths = render.render(args.run_dir, args.policy, args.iteration, args.steps, args.width, args.height)
  return _say("\n".join(map(str, paths)))


# `cmd_mbmf_compare` is `mbmf-compare`.
COMMANDS = {name[4:].replace("_", "-"): f for name, f in dict(globals()).items() if name.startswith("cmd_")}
