"""The command line: `python -m mbrl_jax run halfcheetah [--preset cpu|paper] [options]`.

Every value is checked before anything is written: a bad one gets a one-line error naming the
option and exit code 2.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import math
import os
import sys
import threading
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional, Sequence

from mbrl_jax import configs, interrupts, rundir

EXIT_USAGE = 2


class Option(NamedTuple):
  """A command-line option that sets one config field.

  `parse` turns the text into the field's type only (argparse reports text it cannot read);
  ranges and rules are the config's (`ConfigError.field` leads back to the option).
  `const` makes a flag: given, it sets the field to `const`.
  """

  flag: str
  field: str
  help: str
  parse: Optional[Callable[[str], Any]] = None
  choices: Optional[Sequence[str]] = None
  const: Any = None

  @property
  def dest(self) -> str:
    return self.flag.lstrip("-").replace("-", "_")


def _number(kind: type) -> Callable[[str], Any]:
  def parse(text: str):
    try:
      return kind(text)
    except ValueError:
      raise argparse.ArgumentTypeError(f"must be {'an integer' if kind is int else 'a number'} (got {text!r})")

  parse.__name__ = kind.__name__
  return parse


def _widths(text: str) -> tuple:
  try:
    return tuple(int(w) for w in text.split(","))
  except ValueError:
    raise argparse.ArgumentTypeError(f"must be comma-separated positive integers, e.g. 500,500 (got {text!r})")


_INT, _FLOAT = _number(int), _number(float)

# The one table of `run`'s config options; --set FIELD=VALUE and the sweep's --vary take the same
# dotted fields, so every option is a short name for one of them.
RUN_OPTIONS = (
  Option("--iterations", "iterations", "Algorithm-1 iterations", _INT),
  Option("--horizon", "planner.horizon", "H, planning horizon", _INT),
  Option("--candidates", "planner.num_candidates", "K, candidate action sequences", _INT),
  Option("--particles", "planner.num_particles", "P, trajectory-sampling particles per candidate", _INT),
  Option("--unroll", "planner.unroll", "planner horizon steps per loop iteration", _INT),
  Option(
    "--planner",
    "planner",
    "rs (random shooting, the paper), cem (PETS), icem or mppi; its fields via --set planner.F=V",
    choices=configs.PLANNER_NAMES,
  ),
  Option("--episode-length", "env.episode_length", "control steps per episode", _INT),
  Option(
    "--ls-iterations", "env.ls_iterations", "cap on MJX line-search iterations (default 8; the model's own is 50)", _INT
  ),
  Option(
    "--solver-iterations",
    "env.solver_iterations",
    "cap on MJX constraint-solver iterations (default: the model's 4)",
    _INT,
  ),
  Option(
    "--solver-tolerance", "env.solver_tolerance", "MJX solver's early-exit tolerance (default: MuJoCo's 1e-8)", _FLOAT
  ),
  Option(
    "--small-linalg",
    "env.small_linalg",
    "MJX's 9x9 Cholesky as unrolled element-wise ops instead of library calls",
    const=True,
  ),
  Option("--seed", "seed", "PRNG seed", _INT),
  Option("--random-episodes", "data.random_episodes", "episodes of random actions in D_RAND", _INT),
  Option("--mpc-episodes", "data.mpc_episodes", "MPC episodes (batched envs) per iteration", _INT),
  Option("--rl-fraction", "data.rl_fraction", "share of each minibatch from D_RL", _FLOAT),
  Option("--no-aggregation", "data.aggregate", "train on D_RAND and only the latest iteration's D_RL", const=False),
  Option(
    "--model",
    "dynamics.kind",
    "det (the paper's ensemble), pe (probabilistic ensemble, PETS) or oracle (the true simulator)",
    choices=configs.MODEL_KINDS,
  ),
  Option(
    "--propagation",
    "dynamics.propagation",
    "how particles use the members: expectation (mean), ts_inf or ts1 (PETS' TS)",
    choices=configs.PROPAGATIONS,
  ),
  Option("--epochs", "dynamics.epochs", "model training epochs per iteration", _INT),
  Option("--batch-size", "dynamics.batch_size", "model minibatch size", _INT),
  Option("--lr", "dynamics.learning_rate", "model learning rate", _FLOAT),
  Option("--hidden", "dynamics.hidden_sizes", "hidden layer widths, e.g. 500,500", _widths),
  Option("--ensemble-size", "dynamics.ensemble_size", "ensemble members E", _INT),
  Option(
    "--predict-dtype",
    "dynamics.predict_dtype",
    "matmul dtype of the planner's model predictions (training stays float32)",
    choices=configs.PREDICT_DTYPES,
  ),
  Option(
    "--predict",
    "dynamics.predict_delta",
    "model target: s'-s (paper) or s'",
    lambda t: t == "delta",
    choices=("delta", "next"),
  ),
)
MBMF_OPTIONS = (
  Option("--timesteps", "ppo.num_timesteps", "PPO env steps per PPO stage", _INT),
  Option("--num-envs", "ppo.num_envs", "PPO parallel envs", _INT),
  Option("--num-evals", "ppo.num_evals", "PPO evaluations (the first before training)", _INT),
  Option("--dagger-rounds", "distill.dagger_rounds", "DAgger rounds after behaviour cloning", _INT),
  Option("--epochs", "distill.epochs", "behaviour-cloning epochs", _INT),
  Option(
    "--eval-episodes", "eval_episodes", "episodes behind every stage's evaluation (the same starts for all)", _INT
  ),
  Option("--seed", "seed", "PRNG seed of the MB-MF stages", _INT),
)


def _add_options(parser: argparse.ArgumentParser, options: Sequence[Option]) -> None:
  for o in options:
    if o.const is not None:
      parser.add_argument(o.flag, dest=o.dest, action="store_const", const=o.const, default=None, help=o.help)
    elif o.choices is not None and o.parse is not None:  # choices checked on the text, then parsed
      parser.add_argument(o.flag, dest=o.dest, choices=o.choices, help=o.help)
    else:
      parser.add_argument(o.flag, dest=o.dest, type=o.parse, choices=o.choices, help=o.help)


def _given(args: argparse.Namespace, options: Sequence[Option]) -> dict:
  """{field: value} of the options given on the command line."""
  out = {}
  for o in options:
    value = getattr(args, o.dest, None)
    if value is not None:
      out[o.field] = o.parse(value) if o.choices is not None and o.parse is not None else value
  return out


def _config_usage(
  e: "configs.ConfigError", options: Sequence[Option], given: dict, sets: dict, base: str
) -> "UsageError":
  """The option a ConfigError is about: the option of its field if given, else the --set field,
  else what the user typed that the rule involves (`base`: the preset the rest came from)."""
  by_field = {o.field: o.flag for o in options}
  touches = lambda keys: [k for k in keys if k == e.field or e.field.startswith(k + ".") or k.startswith(e.field + ".")]
  if e.field in given and e.field in by_field:
    return UsageError(f"argument {by_field[e.field]}: {e.message}" + _got(e))
  if touches(sets):
    return UsageError(f"argument --set: {e}")
  flags = [by_field[f] for f in given if f in by_field]
  if sets:
    flags.append("--set")
  if len(flags) == 1:
    return UsageError(f"argument {flags[0]}: {e}")
  said = f" with {', '.join(flags)}" if flags else ""
  return UsageError(f"argument {base}{said}: {e}")


def _got(e: "configs.ConfigError") -> str:
  text = str(e)
  return text[text.rfind(" (got ") :] if " (got " in text else ""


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


def _at_least(low, kind: type = int) -> Callable[[str], Any]:
  """For options that set no config field (render sizes, run index, time limit)."""
  read = _number(kind)

  def parse(text: str):
    value = read(text)
    if not (value >= low and math.isfinite(value)):
      raise argparse.ArgumentTypeError(f"must be {'an integer' if kind is int else 'a number'} >= {low} (got {text!r})")
    return value

  return parse


_positive = _at_least(1)


def build_parser() -> argparse.ArgumentParser:
  from mbrl_jax import sweep

  parser = _Parser(prog="python -m mbrl_jax", description=__doc__.split("\n")[0])
  sub = parser.add_subparsers(dest="command", parser_class=_Parser, required=True)
  run = sub.add_parser("run", help="run Algorithm 1 (model-based RL with MPC) on an environment")
  run.add_argument("env", help=f"environment: one of {', '.join(configs.env_names())}")
  run.add_argument("--preset", default="cpu", help=f"one of {', '.join(configs.PRESETS)} (default cpu)")
  run.add_argument("--out", type=Path, default=None, help="run directory (default runs/ENV-PRESET-sSEED-TIME)")
  run.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
  _add_options(run, RUN_OPTIONS)
  run.add_argument(
    "--set",
    nargs="+",
    default=[],
    metavar="FIELD=VALUE",
    help="any config field, e.g. planner.iterations=3 dynamics.num_elites=5 (after the options)",
  )
  run.add_argument("--no-render", action="store_true", help="skip the video of the last iteration")
  run.add_argument("--tensorboard", action="store_true", help="also write TensorBoard event files to OUT/tensorboard")
  render = sub.add_parser("render", help="write an MP4 and a GIF of a run's MPC episode or an MB-MF policy")
  render.add_argument("run_dir", type=Path, help="a run directory (with config.json and checkpoints/)")
  render.add_argument("--iteration", type=_positive, help="which iteration's episode (default: the last)")
  render.add_argument(
    "--policy",
    default="mpc",
    choices=("mpc",) + configs.MBMF_STAGES,
    help="mpc (an iteration's MPC episode) or an MB-MF stage's policy: distill, ppo, mf",
  )
  render.add_argument("--steps", type=_positive, help="render only the first STEPS control steps")
  render.add_argument("--width", type=_at_least(16), default=320)
  render.add_argument("--height", type=_at_least(16), default=240)
  mbmf = sub.add_parser(
    "mbmf",
    help="distil a finished run's MPC expert into a policy, fine-tune it with "
    "PPO (MB-MF) and train PPO from scratch (MF)",
  )
  mbmf.add_argument("run_dir", type=Path, help="a run directory of `run` (config.json and checkpoints/)")
  mbmf.add_argument("--preset", default="cpu", help=f"one of {', '.join(configs.MBMF_PRESETS)} (default cpu)")
  mbmf.add_argument(
    "--stages",
    nargs="+",
    default=list(configs.MBMF_STAGES),
    metavar="STAGE",
    help=f"which of {', '.join(configs.MBMF_STAGES)} (default all); a finished stage is reused",
  )
  mbmf.add_argument("--out", type=Path, default=None, help="output directory (default RUN_DIR/mbmf)")
  _add_options(mbmf, MBMF_OPTIONS)
  mbmf.add_argument(
    "--set",
    nargs="+",
    default=[],
    metavar="FIELD=VALUE",
    help="any MB-MF config field, e.g. critic.rounds=0 ppo.learning_rate_schedule=adaptive_kl (after the options)",
  )
  mbmf.add_argument(
    "--run-index",
    type=_at_least(0),
    default=0,
    help="which of the directory's runs is the expert (a sweep program holds several; default 0)",
  )
  cmp = sub.add_parser(
    "mbmf-compare",
    help="(also `mbmf compare`) the real steps MF needs to reach MB-MF's return at each of its "
    "evaluations, over the seeds' MB-MF directories",
  )
  cmp.add_argument(
    "dirs", type=Path, nargs="+", metavar="MBMF_DIR", help="MB-MF directories (metrics.csv), one per seed"
  )
  sw = sub.add_parser(
    "sweep",
    help="run many variants x seeds, packed into few programs and sharded over "
    "the devices (the report's ablations); the same command resumes",
  )
  sw.add_argument("env", nargs="?", default="halfcheetah", help=f"environment: one of {', '.join(configs.env_names())}")
  sw.add_argument("--preset", default="cpu", help=f"one of {', '.join(configs.PRESETS)} (default cpu)")
  sw.add_argument(
    "--studies",
    nargs="+",
    default=[],
    metavar="STUDY",
    help=f"the report's ablations: {', '.join(sweep.STUDIES)} or all",
  )
  sw.add_argument(
    "--vary",
    nargs="+",
    default=[],
    metavar="FIELD=V1,V2",
    help="a study of any config field, e.g. planner.horizon=5,10 dynamics.learning_rate=1e-3,3e-4",
  )
  sw.add_argument("--seeds", type=_INT, nargs="+", default=[0], help="seeds of every variant")
  sw.add_argument("--out", type=Path, required=True, help="sweep directory (the same command continues it)")
  sw.add_argument("--iterations", type=_INT, help="Algorithm-1 iterations of every run")
  sw.add_argument(
    "--set", nargs="+", default=[], metavar="FIELD=VALUE", help="config fields for every run, e.g. env.ls_iterations=4"
  )
  sw.add_argument(
    "--time-limit",
    type=_at_least(0, float),
    metavar="SECONDS",
    help="stop after the first iteration that ends past this wall time (committed); the same command continues",
  )
  sw.add_argument("--devices", type=_positive, metavar="N", help="shard over the first N devices (default all)")
  return parser


def _check_env(name: str) -> None:
  if name not in configs.env_names():
    raise UsageError(f"argument env: unknown environment {name!r} (choose from {', '.join(configs.env_names())})")


def _preset(name: str, presets: dict) -> Any:
  if name not in presets:
    raise UsageError(f"argument --preset: unknown preset {name!r} (choose from {', '.join(presets)})")
  return presets[name]


def _sets(items: Sequence[str]) -> dict:
  try:
    return configs.parse_overrides(items)
  except configs.ConfigError as e:
    raise UsageError(f"argument --set: {e}")


def resolve_config(args: argparse.Namespace) -> configs.MBRLConfig:
  """Preset + explicit options -> a validated config; raises UsageError naming the option."""
  _check_env(args.env)
  _preset(args.preset, configs.PRESETS)
  base = configs.get_preset(args.preset, args.env)  # with the env's row of configs.ENV_OVERRIDES
  given, sets = _given(args, RUN_OPTIONS), _sets(args.set)
  try:  # one replace, so that options and --set fields are validated together
    return configs.replace(base, **{**given, **sets})
  except configs.ConfigError as e:
    raise _config_usage(e, RUN_OPTIONS, given, sets, f"--preset {args.preset}")


def _explicit_overrides(args: argparse.Namespace) -> list:
  given = [o.flag for o in RUN_OPTIONS if getattr(args, o.dest, None) is not None]
  return given + (["--set"] if args.set else [])


def _check_out(out: Path, option: str = "--out") -> None:
  """A directory to write into: not '', not a file, not under a file."""
  if str(out) in ("", "."):
    raise UsageError(f"argument {option}: must name a directory (got {str(out)!r})")
  for parent in [out, *out.parents]:
    if parent.exists() and not parent.is_dir():
      raise UsageError(f"argument {option}: {parent} is a file, not a directory")
    if parent.exists():
      if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"argument {option}: {parent} is not writable")
      break


def prepare_run(args: argparse.Namespace):
  """Validates everything and decides the run directory; writes nothing."""
  if args.resume:
    if args.out is None:
      raise UsageError("argument --resume: needs --out DIR, the run to continue")
    if not (args.out / "config.json").is_file():
      hint = "; run the command without --resume to start it" if rundir.run_files(args.out) else ""
      raise UsageError(f"argument --resume: {args.out} holds no run (no config.json){hint}")
    given = _explicit_overrides(args)
    if given:
      raise UsageError(f"argument --resume: continues {args.out} with its saved config; drop {', '.join(given)}")
    _check_out(args.out, "--resume")
    return read_run_config(args.out, "--resume"), args.out
  config = resolve_config(args)
  out = args.out
  if out is None:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = Path("runs") / f"{args.env}-{args.preset}-s{config.seed}-{stamp}"
  _check_out(out)
  _check_fresh(out, config)
  _check_impl(config)
  flags = {o.field: o.flag for o in RUN_OPTIONS}
  _check_memory(
    config, 1, {**{f: "--set" for f in _sets(args.set)}, **{f: flags[f] for f in _given(args, RUN_OPTIONS)}}
  )
  return config, out


def _check_fresh(out: Path, config: configs.MBRLConfig) -> None:
  """Refuses a directory that holds (part of) another run (api.check_fresh), naming what is there."""
  from mbrl_jax import api

  try:
    api.check_fresh(out, config)
  except api.NotFresh as e:
    raise UsageError(f"argument --out: {e.message}")


def read_run_config(run_dir: Path, option: str) -> configs.MBRLConfig:
  try:
    return configs.MBRLConfig.from_json((run_dir / "config.json").read_text())
  except (ValueError, TypeError, OSError) as e:  # ConfigError is a ValueError
    raise UsageError(
      f"argument {option}: {run_dir}/config.json is not a valid config of this release ({e}); start the run anew"
    )


def _check_impl(config: configs.MBRLConfig) -> None:
  """MuJoCo Warp only where its package imports (the env would refuse it later, after writing)."""
  if config.env.impl == "warp":
    from mbrl_jax.envs import core

    if not core.warp_available():
      raise UsageError(
        "argument --set: env.impl 'warp' needs MuJoCo Warp (pip install mujoco-warp warp-lang; an "
        "NVIDIA GPU), which is not importable here"
      )


def _device_memory() -> tuple:
  """(bytes, where) of the first device's memory: an accelerator's own, else this machine's."""
  import jax

  device = jax.devices()[0]
  stats = device.memory_stats() if device.platform != "cpu" else None
  if stats and stats.get("bytes_limit"):
    return int(stats["bytes_limit"]), f"{device.device_kind}'s memory"
  try:
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"), "this machine's memory"
  except (ValueError, OSError, AttributeError):
    return 1 << 62, "memory"


def _check_memory(config: configs.MBRLConfig, runs: int = 1, typed: Optional[dict] = None) -> None:
  """Refuses sizes whose buffers cannot fit in the device's memory, before anything is allocated
  or written, naming the option the user typed (`typed`: {field: option}) that sizes the largest
  (else --preset)."""
  available, where = _device_memory()
  over = configs.over_memory(config, available, runs)
  if over is None:
    return
  part, total = over
  typed = typed or {}
  option = next((typed[f] for f in part.fields if f in typed), "--preset")
  raise UsageError(
    f"argument {option}: {part.what} need ~{part.bytes / 2**30:.1f} GiB ({', '.join(part.fields)}; "
    f"~{total / 2**30:.1f} GiB in all{f' for {runs} runs' if runs > 1 else ''}), more than the "
    f"{available / 2**30:.1f} GiB of {where}"
  )


def resolve_mbmf_config(args: argparse.Namespace) -> configs.MBMFConfig:
  base = _preset(args.preset, configs.MBMF_PRESETS)
  bad = [s for s in args.stages if s not in configs.MBMF_STAGES]
  if bad:
    raise UsageError(f"argument --stages: unknown stage {bad[0]!r} (choose from {', '.join(configs.MBMF_STAGES)})")
  given, sets = _given(args, MBMF_OPTIONS), _sets(args.set)
  try:
    config = configs.replace(base, **{**given, **sets})
  except configs.ConfigError as e:
    raise _config_usage(e, MBMF_OPTIONS, given, sets, f"--preset {args.preset}")
  if not (args.run_dir / "config.json").is_file() or not (args.run_dir / "checkpoints").is_dir():
    raise UsageError(f"argument run_dir: {args.run_dir} is not a run directory (needs config.json and checkpoints/)")
  _check_out(args.out if args.out is not None else args.run_dir / "mbmf")
  return config


def _studies(args: argparse.Namespace) -> list:
  from mbrl_jax import sweep

  return list(sweep.STUDIES) if "all" in args.studies else list(args.studies)


def prepare_sweep(args: argparse.Namespace):
  """The sweep's plan from the arguments, checked against --out and memory; writes nothing."""
  from mbrl_jax import sweep

  _check_env(args.env)
  _preset(args.preset, configs.PRESETS)
  preset = configs.get_preset(args.preset, args.env)
  studies = _studies(args)
  bad = [s for s in studies if s not in sweep.STUDIES]
  if bad:
    raise UsageError(f"argument --studies: unknown study {bad[0]!r} (choose from {', '.join(sweep.STUDIES)}, all)")
  if len(set(args.seeds)) != len(args.seeds):
    raise UsageError(f"argument --seeds: must be distinct (got {args.seeds})")
  sets = _sets(args.set)
  given = {"iterations": args.iterations} if args.iterations is not None else {}
  options = (Option("--iterations", "iterations", ""),)
  try:
    base = configs.replace(preset, **{**given, **sets})
  except configs.ConfigError as e:
    raise _config_usage(e, options, given, sets, f"--preset {args.preset}")
  try:
    plan = sweep.plan_sweep(base, studies, args.seeds, sweep.parse_vary(args.vary))
  except ValueError as e:  # ConfigError too: an unknown field or a bad value of --vary
    raise UsageError(f"argument --vary: {e}" if args.vary else f"argument --seeds: {e}")
  plan_vary = sweep.parse_vary(args.vary)
  _check_out(args.out)
  try:
    sweep.check_plan_dir(plan, args.out)
  except configs.ConfigError as e:
    raise UsageError(f"argument --out: {e.message}")
  _check_impl(base)
  for _, idx in plan.programs:
    typed = {
      **{f: "--set" for f in sets},
      **{f: "--iterations" for f in given},
      **{s.field: "--vary" if s.field in plan_vary else "--studies" for s in plan.studies},
    }
    _check_memory(plan.runs[idx[0]].config, len(idx), typed)
  return plan


def cmd_sweep(args: argparse.Namespace) -> int:
  plan = prepare_sweep(args)
  _SESSION.kind, _SESSION.out, _SESSION.created = "sweep", args.out, not args.out.exists()
  setup_jax()
  import jax

  from mbrl_jax import api, reporting, sweep

  devices = None
  if args.devices is not None:
    if args.devices > len(jax.devices()):
      raise UsageError(f"argument --devices: {args.devices} asked, {len(jax.devices())} present")
    devices = jax.devices()[: args.devices]
  n_dev = len(devices or jax.devices())
  print(
    f"mbrl-jax sweep: {len(plan.runs)} runs ({len(plan.runs) // len(plan.seeds)} variants x "
    f"{len(plan.seeds)} seeds) in {len(plan.programs)} program(s), preset {args.preset}, on {n_dev} "
    f"{jax.devices()[0].platform} device(s)"
  )
  print(f"sweep directory: {args.out}")

  def on_progress(iteration: int, row: dict) -> None:
    if row["run_in_program"] == 0:  # one line per program iteration, from its first run's row
      print(reporting.sweep_progress_line(iteration, row), flush=True)

  try:
    api.run_sweep(
      plan.base,
      args.out,
      studies=_studies(args),
      seeds=plan.seeds,
      vary=sweep.parse_vary(args.vary),
      time_limit=args.time_limit,
      devices=devices,
      progress_fn=on_progress,
      log=lambda s: print(s, flush=True),
      command="python -m mbrl_jax " + " ".join(sys.argv[1:]) if sys.argv else "",
      watch=_SESSION.watch,
    )
  except sweep.TimeUp as e:
    print(f"{e}; stopped at a committed checkpoint: the same command continues the sweep", flush=True)
    return 0
  results = args.out / "results"
  head, runs_table = (results / "summary.md").read_text().split("\n## ")[:2]
  print()
  print(f"{head}\n## {runs_table}")  # the header and the per-variant table; the rest is in the file
  print("outputs:")
  for p in sorted(results.iterdir()):
    print(f"  {p}")
  return 0


def cmd_mbmf(args: argparse.Namespace) -> int:
  config = resolve_mbmf_config(args)
  setup_jax()
  import jax

  from mbrl_jax import mbmf

  out = args.out or args.run_dir / "mbmf"
  _SESSION.kind, _SESSION.out, _SESSION.created = "mbmf", out, not out.exists()
  print(
    f"mbrl-jax mbmf: {args.run_dir}, preset {args.preset}, stages {' '.join(args.stages)}, "
    f"PPO {config.ppo.num_timesteps} steps x {config.ppo.num_envs} envs, on {jax.devices()[0].platform}"
  )
  print(f"output directory: {out}")
  with contextlib.ExitStack() as held:  # the run directory, and the output directory if elsewhere
    held.enter_context(rundir.lock(args.run_dir))
    if not out.resolve().is_relative_to(args.run_dir.resolve()):
      held.enter_context(rundir.lock(out))
    try:
      rows = mbmf.run_mbmf(
        args.run_dir,
        config,
        stages=tuple(args.stages),
        out_dir=out,
        log=lambda s: print(s, flush=True),
        run_index=args.run_index,
        watch=_SESSION.watch,
      )
    except configs.ConfigError as e:  # the field is the argument: run_dir, --stages, --out, --run-index
      name = e.field if e.field == "run_dir" else "--" + e.field.replace("_", "-")
      raise UsageError(f"argument {name}: {e.message}")
  print()
  for stage in ("mb", "distill", "ppo", "mf"):
    part = [r for r in rows if r["stage"] == stage]
    if part:
      best = max(part, key=lambda r: r["return_mean"])
      print(
        f"  {stage:8s} last return {part[-1]['return_mean']:8.1f} at {part[-1]['env_steps']:>10d} env steps; "
        f"best {best['return_mean']:8.1f}"
      )
  print("outputs:")
  for name in ("config.json", "metrics.csv", "mbmf.png", *[s for s in ("distill", "ppo", "mf") if (out / s).exists()]):
    print(f"  {out / name}")
  return 0


def cmd_mbmf_compare(args: argparse.Namespace) -> int:
  from mbrl_jax import mbmf_compare, reporting

  rows_by_seed = {}
  for d in args.dirs:
    if not (d / "metrics.csv").is_file():
      raise UsageError(f"argument MBMF_DIR: {d} holds no metrics.csv (an output directory of `mbmf`)")
    rows = reporting.read_metrics_csv(d / "metrics.csv")
    for stage in ("ppo", "mf"):
      if not any(r["stage"] == stage for r in rows):
        raise UsageError(f"argument MBMF_DIR: {d} has no {stage} evaluations (run its stage {stage} first)")
    rows_by_seed[str(d)] = rows
  print(mbmf_compare.format_comparison(mbmf_compare.compare_curves(rows_by_seed)))
  return 0


def setup_jax() -> None:
  """The process-wide settings of a command: JAX's persistent compilation cache, Orbax's absl log
  lines kept off the terminal (their errors reach the user as this CLI's one-line messages), and
  mujoco.mjx imported without its notice for the optional Warp backend (brax's PPO and
  distillation modules import mujoco.mjx too, so it comes first here)."""
  import logging

  for name in ("absl", "asyncio"):  # asyncio: Orbax's failed writes, reported again at exit
    logging.getLogger(name).setLevel(logging.CRITICAL)
  from mbrl_jax.envs import core

  core.import_mjx()
  import jax

  cache = os.environ.get("MBRL_JAX_CACHE", str(Path.home() / ".cache" / "mbrl_jax" / "xla"))
  if cache:  # MBRL_JAX_CACHE= (empty) turns the persistent compilation cache off
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def cmd_run(args: argparse.Namespace) -> int:
  config, out = prepare_run(args)
  _SESSION.kind, _SESSION.out, _SESSION.created = "run", out, not out.exists()
  setup_jax()
  import jax

  from mbrl_jax import api, checkpoint, reporting

  print(
    f"mbrl-jax: {config.env.name}, {'resuming' if args.resume else 'preset ' + args.preset}, "
    f"{config.iterations} iterations, planner {configs.planner_name(config.planner)} "
    f"K={config.planner.num_candidates} H={config.planner.horizon} P={config.planner.num_particles}, "
    f"model {config.dynamics.kind} ({config.dynamics.propagation}, {config.dynamics.predict_dtype}), "
    f"episode {config.env.episode_length} steps, seed {config.seed}, on {jax.devices()[0].platform}"
  )
  print(f"run directory: {out}")

  def on_progress(iteration: int, row: dict) -> None:
    print(reporting.progress_line(iteration, config.iterations, row, row["eta_s"]), flush=True)

  try:
    result = api.train(
      None if args.resume else config,
      out,
      resume=args.resume,
      progress_fn=on_progress,
      tensorboard=args.tensorboard,
      watch=_SESSION.watch,
    )
  except api.NotFresh as e:  # another process started a run there meanwhile
    raise UsageError(f"argument --out: {e.message}")
  except checkpoint.ConfigMismatch as e:
    raise UsageError(f"argument --resume: {e}")
  outputs = [out / name for name in ("config.json", "metrics.csv", "reward.png", "checkpoints")]
  if args.tensorboard:
    outputs.append(out / "tensorboard")
  if not args.no_render:
    with rundir.lock(out):
      outputs += _render_or_notice(out)
  print()
  print(reporting.summary_table(result.history, result.config.eval_horizons))
  print()
  print("outputs:")
  for path in outputs:
    print(f"  {path}")
  return 0


def _render_or_notice(run_dir: Path) -> list:
  """Renders the last iteration's episode; without a GL backend, a one-line notice instead."""
  from mbrl_jax import render

  problem = render.check_gl()
  if problem:
    print(f"note: no video: {problem}")
    return []
  print("rendering the last iteration's MPC episode ...", flush=True)
  return list(render.render_run(run_dir))


def cmd_render(args: argparse.Namespace) -> int:
  if not (args.run_dir / "config.json").is_file() or not (args.run_dir / "checkpoints").is_dir():
    raise UsageError(f"argument run_dir: {args.run_dir} is not a run directory (needs config.json and checkpoints/)")
  from mbrl_jax import render

  problem = render.check_gl()
  if problem:
    print(f"mbrl_jax: error: {problem}", file=sys.stderr)
    return 1
  setup_jax()
  with rundir.lock(args.run_dir):
    return _render_locked(args)


def _render_locked(args: argparse.Namespace) -> int:
  from mbrl_jax import render

  try:
    if args.policy == "mpc":
      paths = render.render_run(args.run_dir, args.iteration, args.steps, args.width, args.height)
    else:
      if args.iteration is not None:
        raise UsageError("argument --iteration: only for --policy mpc")
      paths = render.render_policy(args.run_dir, args.policy, args.steps, args.width, args.height)
  except ValueError as e:
    raise UsageError(str(e))
  for p in paths:
    print(p)
  return 0


class _Session:
  """What the command in progress is doing, for the messages after an interrupt or a failure."""

  def __init__(self, watch: interrupts.Watch = interrupts.INACTIVE):
    self.watch = watch
    self.kind = ""  # run | sweep | mbmf
    self.out: Optional[Path] = None
    self.created = False  # this command created `out`

  def hint(self, clean: bool = True) -> str:
    """How to go on, and what was cleared (with `clean`); the advice works as printed."""
    out = self.out
    if out is None:
      return "nothing was written"
    if self.kind == "sweep":
      return "the same command continues the sweep"
    if self.kind == "mbmf":
      return "the same command continues (finished stages are reused)"
    if rundir.committed_steps(out / "checkpoints"):
      return f"continue with --resume --out {out}"
    if self.kind == "run" and self.created and clean:  # all of it ours and nothing committed: leave nothing
      rundir.remove_uncommitted(out, remove_dir=True)
      return f"nothing was committed and {out} was removed; run the command again to start over"
    return f"nothing was committed; run the command again to start over in {out}"


_SESSION = _Session()


def _interrupted() -> int:
  """What an interrupted command prints and returns (130); later signals are ignored from here."""
  _SESSION.watch.ignore_further()
  print(f"interrupted; {_SESSION.hint()}", file=sys.stderr)
  if any(t.name.startswith("compile-ahead") and t.is_alive() for t in threading.enumerate()):
    print("(exits once a background compilation finishes)", file=sys.stderr)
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


def main(argv: Optional[Sequence[str]] = None, exiting: bool = False) -> int:
  """The CLI. `exiting`: the process ends when this returns (`python -m mbrl_jax`): a second Ctrl-C
  quits at once, and after an interrupt further signals stay ignored through the interpreter's
  wind-down; in-process callers get their signal handlers back."""
  global _SESSION
  from mbrl_jax._gl import choose_gl_backend

  choose_gl_backend()  # MuJoCo reads MUJOCO_GL at its first import, which later commands cause
  parser = build_parser()
  watch = interrupts.Watch(exit_on_second=exiting)
  _SESSION = _Session(watch)
  watch.quit_hint = lambda: _SESSION.hint(clean=False)  # from the notice thread: removes nothing
  with contextlib.ExitStack() as stack:
    stack.enter_context(watch)
    return _dispatch(parser, argv, exiting, stack)


def _dispatch(parser, argv, exiting: bool, stack: contextlib.ExitStack) -> int:
  try:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:2] == ["mbmf", "compare"]:  # `mbmf compare DIR...` (a run directory named compare: ./compare)
      argv = ["mbmf-compare", *argv[2:]]
    args = parser.parse_args(argv)
    if args.command == "run":
      return cmd_run(args)
    if args.command == "render":
      return cmd_render(args)
    if args.command == "mbmf":
      return cmd_mbmf(args)
    if args.command == "sweep":
      return cmd_sweep(args)
    if args.command == "mbmf-compare":
      return cmd_mbmf_compare(args)
  except UsageError as e:
    print(f"mbrl_jax: error: {e}", file=sys.stderr)
    return EXIT_USAGE
  except rundir.Busy as e:
    print(f"mbrl_jax: error: {e}", file=sys.stderr)
    return EXIT_USAGE
  except (interrupts.Interrupted, KeyboardInterrupt):
    if exiting:  # signals stay ignored through the interpreter's wind-down
      stack.pop_all()
    return _interrupted()
  except FloatingPointError as e:  # a NaN / Inf where it happened; the last good checkpoint is kept
    # --resume would replay the same state and keys into the same NaN: say what helps instead.
    print(
      f"mbrl_jax: error: {e}; the run's last good checkpoint is kept (a resume repeats this: start a new "
      "run with a smaller --lr or fewer --epochs)",
      file=sys.stderr,
    )
    return 1
  except OSError as e:  # disk full, permissions, a vanished directory
    # The file where the error names one, else the directory the command was writing.
    where = f" {e.filename}" if getattr(e, "filename", None) else (f" under {_SESSION.out}" if _SESSION.out else "")
    print(f"mbrl_jax: error: cannot write or read{where}: {e.strerror or e}; {_SESSION.hint()}", file=sys.stderr)
    return 1
  except Exception as e:  # an internal error: one line, the traceback in a file
    if _caused_by_interrupt(e):  # Ctrl-C landed inside a library that re-raised it as its own error
      if exiting:
        stack.pop_all()
      return _interrupted()
    path = _save_traceback()
    first = str(e).strip().splitlines()[0][:300] if str(e).strip() else ""
    print(f"mbrl_jax: internal error: {type(e).__name__}: {first} (traceback: {path})", file=sys.stderr)
    return 1
  return 0
