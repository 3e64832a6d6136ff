"""The command line: `python -m mbrl_jax run|sweep|mbmf|render ...`, a shell over `mbrl_jax.api`.

It parses, turns options into config fields through one table (`RUN_OPTIONS`, `MBMF_OPTIONS`),
calls the API and turns exceptions into exit codes. Every check is the library's: a `ConfigError`
names its field, which becomes one line naming the option the user typed (exit 2); an interrupt
exits 130 with advice that works as printed; anything else exits 1 with its traceback in a file.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import threading
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional, Sequence

from mbrl_jax import configs, interrupts, rundir

EXIT_USAGE = 2


class Option(NamedTuple):
  """A command-line option that sets one config field. `parse` only reads the text (argparse
  reports what it cannot read); ranges and rules are the config's. `const` makes it a flag."""

  flag: str
  field: str
  help: str
  parse: Optional[Callable[[str], Any]] = None
  choices: Optional[Sequence[str]] = None
  const: Any = None

  @property
  def dest(self) -> str:
    return self.flag.lstrip("-").replace("-", "_")


def _number(kind: type, low=None) -> Callable[[str], Any]:
  def parse(text: str):
    what = "an integer" if kind is int else "a number"
    try:
      value = kind(text)
    except ValueError:
      raise argparse.ArgumentTypeError(f"must be {what} (got {text!r})")
    if low is not None and not (value >= low and math.isfinite(value)):
      raise argparse.ArgumentTypeError(f"must be {what} >= {low} (got {text!r})")
    return value

  parse.__name__ = kind.__name__
  return parse


def _widths(text: str) -> tuple:
  try:
    return tuple(int(w) for w in text.split(","))
  except ValueError:
    raise argparse.ArgumentTypeError(f"must be comma-separated positive integers, e.g. 500,500 (got {text!r})")


_INT, _FLOAT, _POSITIVE = _number(int), _number(float), _number(int, 1)
O = Option
# The one table of `run`'s options; --set FIELD=VALUE and the sweep's --vary take the same dotted
# fields, so every option is a short name for one of them.
RUN_OPTIONS = (
  O("--iterations", "iterations", "Algorithm-1 iterations", _INT),
  O("--horizon", "planner.horizon", "H, planning horizon", _INT),
  O("--candidates", "planner.num_candidates", "K, candidate action sequences", _INT),
  O("--particles", "planner.num_particles", "P, trajectory-sampling particles per candidate", _INT),
  O("--unroll", "planner.unroll", "planner horizon steps per loop iteration", _INT),
  O("--planner", "planner", "rs (the paper), cem (PETS), icem or mppi", choices=configs.PLANNER_NAMES),
  O("--episode-length", "env.episode_length", "control steps per episode", _INT),
  O("--ls-iterations", "env.ls_iterations", "cap on MJX line-search iterations (default 8)", _INT),
  O("--solver-iterations", "env.solver_iterations", "cap on MJX solver iterations (default: the model's)", _INT),
  O("--solver-tolerance", "env.solver_tolerance", "MJX solver's early-exit tolerance (default 1e-8)", _FLOAT),
  O("--small-linalg", "env.small_linalg", "MJX's 9x9 Cholesky as unrolled element-wise ops", const=True),
  O("--seed", "seed", "PRNG seed", _INT),
  O("--random-episodes", "data.random_episodes", "episodes of random actions in D_RAND", _INT),
  O("--mpc-episodes", "data.mpc_episodes", "MPC episodes (batched envs) per iteration", _INT),
  O("--rl-fraction", "data.rl_fraction", "share of each minibatch from D_RL", _FLOAT),
  O("--no-aggregation", "data.aggregate", "train on D_RAND and the latest iteration's D_RL only", const=False),
  O("--model", "dynamics.kind", "det (the paper), pe (PETS) or oracle (the simulator)", choices=configs.MODEL_KINDS),
  O("--propagation", "dynamics.propagation", "expectation, ts_inf or ts1 (PETS' TS)", choices=configs.PROPAGATIONS),
  O("--epochs", "dynamics.epochs", "model training epochs per iteration", _INT),
  O("--batch-size", "dynamics.batch_size", "model minibatch size", _INT),
  O("--lr", "dynamics.learning_rate", "model learning rate", _FLOAT),
  O("--hidden", "dynamics.hidden_sizes", "hidden layer widths, e.g. 500,500", _widths),
  O("--ensemble-size", "dynamics.ensemble_size", "ensemble members E", _INT),
  O("--predict-dtype", "dynamics.predict_dtype", "matmul dtype of the planner's model", choices=configs.PREDICT_DTYPES),
  O("--predict", "dynamics.predict_delta", "model target: s'-s or s'", lambda t: t == "delta", ("delta", "next")),
)
MBMF_OPTIONS = (
  O("--timesteps", "ppo.num_timesteps", "PPO env steps per PPO stage", _INT),
  O("--num-envs", "ppo.num_envs", "PPO parallel envs", _INT),
  O("--num-evals", "ppo.num_evals", "PPO evaluations (the first before training)", _INT),
  O("--dagger-rounds", "distill.dagger_rounds", "DAgger rounds after behaviour cloning", _INT),
  O("--epochs", "distill.epochs", "behaviour-cloning epochs", _INT),
  O("--eval-episodes", "eval_episodes", "episodes behind every stage's evaluation (the same starts)", _INT),
  O("--seed", "seed", "PRNG seed of the MB-MF stages", _INT),
)


class UsageError(Exception):
  pass


class _Parser(argparse.ArgumentParser):
  def error(self, message):  # one line, not argparse's usage block
    raise UsageError(message)


class ScriptParser(argparse.ArgumentParser):
  """argparse for experiments/ scripts: an error is one line ('prog: error: ...') and exit 2."""

  def error(self, message):
    print(f"{self.prog}: error: {message}", file=sys.stderr)
    raise SystemExit(EXIT_USAGE)


def _add(parser, options: Sequence[Option], sets_help: str) -> None:
  for o in options:
    if o.const is not None:
      parser.add_argument(o.flag, dest=o.dest, action="store_const", const=o.const, help=o.help)
    else:  # with choices, the text is checked first, then parsed
      parse = None if o.choices is not None else o.parse
      parser.add_argument(o.flag, dest=o.dest, type=parse, choices=o.choices, help=o.help)
  parser.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE", help=sets_help + " (after the options)")


MODULE_HELP = "a module whose import registers envs (repeatable; also MBRL_JAX_ENV_MODULES=M1,M2)"


def _env_fields(args) -> dict:
  """{'env.module': the module of --env-module / MBRL_JAX_ENV_MODULES that registered the env}, for
  the run to record (nothing for a built-in body)."""
  from mbrl_jax import envs

  modules = [m for m in os.environ.get("MBRL_JAX_ENV_MODULES", "").split(",") if m] + list(args.env_module)
  module = envs.module_of(args.env, modules)
  return {} if module is None else {"env.module": module}


def build_parser() -> argparse.ArgumentParser:
  from mbrl_jax import envs, sweep

  env_help = f"environment: one of {', '.join(envs.names())}"
  presets = f"one of {', '.join(configs.PRESETS)} (default cpu)"
  parser = _Parser(prog="python -m mbrl_jax", description=__doc__.split("\n")[0])
  sub = parser.add_subparsers(dest="command", parser_class=_Parser, required=True)
  run = sub.add_parser("run", help="run Algorithm 1 (model-based RL with MPC) on an environment")
  run.add_argument("env", help=env_help)
  run.add_argument("--env-module", action="append", default=[], metavar="MODULE", help=MODULE_HELP)
  run.add_argument("--preset", default="cpu", help=presets)
  run.add_argument("--out", help="run directory (default runs/ENV-PRESET-sSEED-TIME)")
  run.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
  _add(run, RUN_OPTIONS, "any config field, e.g. planner.iterations=3 dynamics.num_elites=5")
  run.add_argument("--no-render", action="store_true", help="skip the video of the last iteration")
  run.add_argument("--tensorboard", action="store_true", help="also write TensorBoard event files to OUT/tensorboard")
  sw = sub.add_parser(
    "sweep", help="variants x seeds packed into few programs over the devices; the same command resumes"
  )
  sw.add_argument("env", nargs="?", default="halfcheetah", help=env_help)
  sw.add_argument("--env-module", action="append", default=[], metavar="MODULE", help=MODULE_HELP)
  sw.add_argument("--preset", default="cpu", help=presets)
  sw.add_argument("--studies", nargs="+", default=[], metavar="STUDY", help=f"{', '.join(sweep.STUDIES)} or all")
  sw.add_argument(
    "--vary", nargs="+", default=[], metavar="FIELD=V1,V2", help="a study of any field, e.g. planner.horizon=5,10"
  )
  sw.add_argument("--seeds", type=_INT, nargs="+", default=[0], help="seeds of every variant")
  sw.add_argument("--out", required=True, help="sweep directory (the same command continues it)")
  sw.add_argument("--iterations", type=_INT, help="Algorithm-1 iterations of every run")
  sw.add_argument(
    "--time-limit", type=_number(float, 0), metavar="SECONDS", help="stop (committed) past this wall time"
  )
  sw.add_argument("--devices", type=_POSITIVE, metavar="N", help="shard over the first N devices (default all)")
  sw.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE", help="config fields for every run")
  mbmf = sub.add_parser(
    "mbmf", help="distil a run's MPC expert, fine-tune it with PPO (MB-MF), and PPO from scratch (MF)"
  )
  mbmf.add_argument("run_dir", help="a run directory of `run` (config.json and checkpoints/)")
  mbmf.add_argument("--preset", default="cpu", help=f"one of {', '.join(configs.MBMF_PRESETS)} (default cpu)")
  mbmf.add_argument("--stages", nargs="+", default=list(configs.MBMF_STAGES), metavar="STAGE", help="of distill ppo mf")
  mbmf.add_argument("--out", help="output directory (default RUN_DIR/mbmf)")
  mbmf.add_argument("--run-index", type=_number(int, 0), default=0, help="which run of a sweep program is the expert")
  _add(mbmf, MBMF_OPTIONS, "any MB-MF config field, e.g. critic.rounds=0")
  cmp = sub.add_parser("mbmf-compare", help="(also `mbmf compare`) MF's real steps to each MB-MF return, over seeds")
  cmp.add_argument("dirs", nargs="+", metavar="MBMF_DIR", help="MB-MF directories (metrics.csv), one per seed")
  render = sub.add_parser("render", help="an MP4 and a GIF of a run's MPC episode or an MB-MF policy")
  render.add_argument("run_dir", help="a run directory (with config.json and checkpoints/)")
  render.add_argument("--iteration", type=_POSITIVE, help="which iteration's episode (default: the last)")
  render.add_argument("--policy", default="mpc", choices=("mpc",) + configs.MBMF_STAGES, help="mpc or an MB-MF stage")
  render.add_argument("--steps", type=_POSITIVE, help="render only the first STEPS control steps")
  render.add_argument("--width", type=_number(int, 16), default=320)
  render.add_argument("--height", type=_number(int, 16), default=240)
  return parser


def _typed(args, options: Sequence[Option]) -> tuple:
  """({field: value} the options and --set give, {field: the option that gave it})."""
  given = {o.field: getattr(args, o.dest) for o in options if getattr(args, o.dest, None) is not None}
  for o in options:  # a choice is read after argparse checked its text
    if o.field in given and o.choices is not None and o.parse is not None:
      given[o.field] = o.parse(given[o.field])
  try:
    sets = configs.parse_overrides(args.set)
  except configs.ConfigError as e:
    raise UsageError(f"argument --set: {e}")
  flags = {o.field: o.flag for o in options}
  return {**given, **sets}, {**{f: flags[f] for f in given}, **{f: "--set" for f in sets}}


_WHOLE = ("--set", "--vary", "--studies")  # options of many fields: the message keeps the field
# The arguments of the library's fields that are not config fields.
NAMES = {"env.name": "env", "env.module": "--env-module", "dirs": "MBMF_DIR", "run_dir": "run_dir"}
NAMES.update({f: "--" + f.replace("_", "-") for f in ("out", "preset", "seeds", "studies", "vary", "devices")})
NAMES.update({f: "--" + f.replace("_", "-") for f in ("stages", "run_index", "steps", "iteration", "policy")})


def _usage(e: configs.ConfigError, typed: dict, base: str, names: dict = NAMES) -> UsageError:
  """The one line a ConfigError becomes: the option of its field (`typed`: config field -> the
  option the user typed it with; `names`: other fields -> their option), else the options that
  the rule involves, else the preset (`base`) that the rest came from."""
  from mbrl_jax import preflight

  if isinstance(e, preflight.Oversize):
    return UsageError(f"argument {next((typed[f] for f in e.fields if f in typed), base)}: {e.message}")
  got = "" if e.value is configs._validate._MISSING else f" (got {e.value!r})"
  if e.field in names:
    return UsageError(f"argument {names[e.field]}: {e.message}{got}")
  if e.field in typed and typed[e.field] not in _WHOLE:
    return UsageError(f"argument {typed[e.field]}: {e.message}{got}")
  near = {typed[f] for f in typed if f == e.field or e.field.startswith(f + ".") or f.startswith(e.field + ".")}
  flags = sorted(near or set(typed.values()))
  if len(flags) == 1:
    return UsageError(f"argument {flags[0]}: {e}")
  return UsageError(f"argument {base}{' with ' + ', '.join(flags) if flags else ''}: {e}")


def resolve_config(args) -> configs.MBRLConfig:
  """Preset + options -> a validated config (one replace: options and --set checked together)."""
  fields, typed = _typed(args, RUN_OPTIONS)
  try:
    fields.update(_env_fields(args))
    return configs.replace(configs.get_preset(args.preset, args.env), **fields)
  except configs.ConfigError as e:
    raise _usage(e, typed, f"--preset {args.preset}")


def resolve_mbmf_config(args) -> configs.MBMFConfig:
  fields, typed = _typed(args, MBMF_OPTIONS)
  if args.preset not in configs.MBMF_PRESETS:
    raise UsageError(
      f"argument --preset: unknown preset {args.preset!r} (choose from {', '.join(configs.MBMF_PRESETS)})"
    )
  try:
    return configs.replace(configs.MBMF_PRESETS[args.preset], **fields)
  except configs.ConfigError as e:
    raise _usage(e, typed, f"--preset {args.preset}")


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


def main(argv: Optional[Sequence[str]] = None, exiting: bool = False) -> int:
  """The CLI. `exiting`: the process ends when this returns (`python -m mbrl_jax`): a second Ctrl-C
  quits at once (exit 130), also while the interpreter winds down after an interrupt;
  in-process callers get their signal handlers back."""
  from mbrl_jax._gl import choose_gl_backend

  choose_gl_backend()  # MuJoCo reads MUJOCO_GL at its first import, which later commands cause
  cmd = _Command(interrupts.Watch(exit_on_second=exiting))
  cmd.watch.quit_hint = cmd.hint
  with contextlib.ExitStack() as stack:
    stack.enter_context(_messages())
    stack.enter_context(cmd.watch)
    return _dispatch(argv, exiting, stack, cmd)


def _error(text: str) -> None:
  print(f"mbrl_jax: {text}", file=sys.stderr)


def _dispatch(argv, exiting: bool, stack: contextlib.ExitStack, cmd: _Command) -> int:
  try:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:2] == ["mbmf", "compare"]:  # `mbmf compare DIR...` (a run directory named compare: ./compare)
      argv = ["mbmf-compare", *argv[2:]]
    args = build_parser().parse_args(argv)
    return COMMANDS[args.command](args, cmd)
  except (UsageError, rundir.Busy) as e:
    _error(f"error: {e}")
    return EXIT_USAGE
  except (interrupts.Interrupted, KeyboardInterrupt):
    return _interrupted(cmd, exiting, stack)
  except FloatingPointError as e:  # a NaN / Inf where it happened; the last good checkpoint is kept
    # --resume would replay the same state and keys into the same NaN: say what helps instead.
    _error(
      f"error: {e}; the run's last good checkpoint is kept (a resume repeats this: start a new run with a smaller --lr or fewer --epochs)"
    )
    return 1
  except OSError as e:  # disk full, permissions, a vanished directory
    where = f" {e.filename}" if getattr(e, "filename", None) else (f" under {cmd.out}" if cmd.out else "")
    _error(f"error: cannot write or read{where}: {e.strerror or e}; {cmd.hint()}")
    return 1
  except Exception as e:  # an internal error: one line, the traceback in a file
    if _caused_by_interrupt(e):  # Ctrl-C landed inside a library that re-raised it as its own error
      return _interrupted(cmd, exiting, stack)
    first = str(e).strip().splitlines()[0][:300] if str(e).strip() else ""
    _error(f"internal error: {type(e).__name__}: {first} (traceback: {_save_traceback()})")
    return 1


def _interrupted(cmd: _Command, exiting: bool, stack: contextlib.ExitStack) -> int:
  """What an interrupted command prints and returns (130). In a process that ends here the watch
  stays installed, so a signal during the wind-down (which waits for a background compilation)
  ends it at once with 130, as the first notice promised."""
  if exiting:  # the watch stays: a second signal quits at once (exit 130), as its notice says
    stack.pop_all()
  print(f"interrupted; {cmd.hint()}", file=sys.stderr)
  if exiting and any(t.name.startswith("compile-ahead") and t.is_alive() for t in threading.enumerate()):
    print("(exits once a background compilation finishes; Ctrl-C again quits at once)", file=sys.stderr)
  return interrupts.EXIT_CODE


def _caused_by_interrupt(e: BaseException) -> bool:
  """Whether `e` comes from Ctrl-C in a caller without a watch: a KeyboardInterrupt in its chain."""
  seen = set()
  while e is not None and id(e) not in seen:
    if isinstance(e, (KeyboardInterrupt, interrupts.Interrupted)):
      return True
    seen.add(id(e))
    e = e.__cause__ or e.__context__
  return False


def _save_traceback() -> Path:
  import tempfile
  import traceback

  fd, path = tempfile.mkstemp(prefix="mbrl_jax-error-", suffix=".txt")
  with os.fdopen(fd, "w") as f:
    traceback.print_exc(file=f)
  return Path(path)
