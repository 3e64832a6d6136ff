"""The command line's one table of options (flag -> config field), its parser, and the one line a
library ConfigError becomes: the option the user typed for the error's field."""

from __future__ import annotations

import argparse
import math
import os
from typing import Any, Callable, NamedTuple, Optional, Sequence

from mbrl_jax import configs

EXIT_USAGE = 2


class Option(NamedTuple):
  """An option that sets one config field. `parse` only reads the text (argparse reports what it
  cannot read); ranges and rules are the config's. `const` makes it a flag."""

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
# `run`'s options; --set FIELD=VALUE and the sweep's --vary take the same dotted fields.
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
# The arguments of the library's fields that are not config fields.
NAMES = {"env.name": "env", "env.module": "--env-module", "dirs": "MBMF_DIR", "run_dir": "run_dir"}
NAMES.update({f: "--" + f.replace("_", "-") for f in "out preset seeds studies vary devices".split()})
NAMES.update({f: "--" + f.replace("_", "-") for f in "stages run_index steps iteration policy".split()})
NAMES.update({f: "--" + f.replace("_", "-") for f in "coordinator num_processes process_id".split()})
NAMES["plan"] = "--distributed"
_WHOLE = ("--set", "--vary", "--studies")  # options of many fields: the message keeps the field


class UsageError(Exception):
  pass


class _Parser(argparse.ArgumentParser):
  def error(self, message):  # one line, not argparse's usage block
    raise UsageError(message)


def _add(parser, options: Sequence[Option], sets_help: str) -> None:
  for o in options:
    if o.const is not None:
      parser.add_argument(o.flag, dest=o.dest, action="store_const", const=o.const, help=o.help)
    else:  # with choices, the text is checked first, then parsed
      parse = None if o.choices is not None else o.parse
      parser.add_argument(o.flag, dest=o.dest, type=parse, choices=o.choices, help=o.help)
  parser.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE", help=sets_help + " (after the options)")


def _env_args(parser, env_help: str, **env) -> None:
  parser.add_argument("env", help=env_help, **env)
  parser.add_argument(
    "--env-module", action="append", default=[], metavar="MODULE",
    help="a module whose import registers envs (repeatable; also MBRL_JAX_ENV_MODULES=M1,M2)",
  )  # fmt: skip
  parser.add_argument("--preset", default="cpu", help=f"one of {', '.join(configs.PRESETS)} (default cpu)")


def build_parser() -> argparse.ArgumentParser:
  from mbrl_jax import envs, sweep

  env_help = f"environment: one of {', '.join(envs.names())}"
  parser = _Parser(prog="python -m mbrl_jax", description="model-based RL on batched MJX bodies")
  sub = parser.add_subparsers(dest="command", parser_class=_Parser, required=True)
  run = sub.add_parser("run", help="run Algorithm 1 (model-based RL with MPC) on an environment")
  _env_args(run, env_help)
  run.add_argument("--out", help="run directory (default runs/ENV-PRESET-sSEED-TIME)")
  run.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
  _add(run, RUN_OPTIONS, "any config field, e.g. planner.iterations=3 dynamics.num_elites=5")
  run.add_argument("--no-render", action="store_true", help="skip the video of the last iteration")
  run.add_argument("--tensorboard", action="store_true", help="also write TensorBoard event files to OUT/tensorboard")
  sw = sub.add_parser("sweep", help="variants x seeds packed into programs over the devices; the same command resumes")
  _env_args(sw, env_help, nargs="?", default="halfcheetah")
  sw.add_argument("--studies", nargs="+", default=[], metavar="STUDY", help=f"{', '.join(sweep.STUDIES)} or all")
  sw.add_argument(
    "--vary", nargs="+", default=[], metavar="FIELD=V1,V2", help="a study of a field: planner.horizon=5,10"
  )
  sw.add_argument("--seeds", type=_INT, nargs="+", default=[0], help="seeds of every variant")
  sw.add_argument("--out", required=True, help="sweep directory (the same command continues it)")
  sw.add_argument("--iterations", type=_INT, help="Algorithm-1 iterations of every run")
  sw.add_argument(
    "--time-limit", type=_number(float, 0), metavar="SECONDS", help="stop (committed) past this wall time"
  )
  sw.add_argument("--devices", type=_POSITIVE, metavar="N", help="shard over the first N devices (default all)")
  sw.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE", help="config fields for every run")
  sw.add_argument("--distributed", action="store_true", help="one process of several (jax.distributed; docs/SWEEPS.md)")
  sw.add_argument("--coordinator", metavar="HOST:PORT", help="with --distributed: process 0's address")
  sw.add_argument("--num-processes", type=_INT, metavar="N", help="with --distributed: processes in the job")
  sw.add_argument("--process-id", type=_INT, metavar="I", help="with --distributed: this process, 0..N-1")
  mbmf = sub.add_parser("mbmf", help="distil a run's MPC expert, fine-tune it with PPO (MB-MF), and PPO from scratch")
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


def typed(args, options: Sequence[Option]) -> tuple:
  """({field: value} that the options and --set give, {field: the option that gave it})."""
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


def env_fields(args) -> dict:
  """{'env.module': the module (of --env-module, MBRL_JAX_ENV_MODULES) that registered the env}
  for the run to record; nothing for a built-in body."""
  from mbrl_jax import envs

  modules = [m for m in os.environ.get("MBRL_JAX_ENV_MODULES", "").split(",") if m] + list(args.env_module)
  module = envs.module_of(args.env, modules)
  return {} if module is None else {"env.module": module}


def usage(e: configs.ConfigError, typed: dict, base: str, names: dict = NAMES) -> UsageError:
  """The line a ConfigError becomes: the option of its field (`typed`: config field -> the option
  the user typed it with; `names`: other fields -> their argument), else the options that the rule
  involves, else the preset (`base`) that the rest came from."""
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
  fields, given = typed(args, RUN_OPTIONS)
  try:
    return configs.replace(configs.get_preset(args.preset, args.env), **{**fields, **env_fields(args)})
  except configs.ConfigError as e:
    raise usage(e, given, f"--preset {args.preset}")


def resolve_mbmf_config(args) -> configs.MBMFConfig:
  fields, given = typed(args, MBMF_OPTIONS)
  try:
    return configs.replace(configs.get_mbmf_preset(args.preset), **fields)
  except configs.ConfigError as e:
    raise usage(e, given, f"--preset {args.preset}")
