"""The command line's one table of options (flag -> config field), its parser, and the one line a
library ConfigError becomes: the option the user typed for the error's field."""

from __future__ import annotations

import argparse
from typing import Any, Callable, NamedTuple, Sequence

from mbrl_jax import configs

EXIT_USAGE = 2


class Option(NamedTuple):
  """A flag that sets one config field: its text becomes a value by `configs.parse_value` (JSON, a
  comma-separated list, a number, else the word), or by `choices` (words -> values); `const` makes
  it a flag without a value. The config checks the value."""

  flag: str
  field: str
  help: str
  choices: Any = None
  const: Any = None

  @property
  def dest(self) -> str:
    return self.flag.lstrip("-").replace("-", "_")


O = Option
# `run`'s options; --set FIELD=VALUE and the sweep's --vary take the same dotted fields.
RUN_OPTIONS = (
  O("--iterations", "iterations", "Algorithm-1 iterations"),
  O("--horizon", "planner.horizon", "H, planning horizon"),
  O("--candidates", "planner.num_candidates", "K, candidate action sequences"),
  O("--particles", "planner.num_particles", "P, trajectory-sampling particles per candidate"),
  O("--unroll", "planner.unroll", "planner horizon steps per loop iteration"),
  O("--planner", "planner", "rs (the paper), cem (PETS), icem or mppi", configs.PLANNER_NAMES),
  O("--episode-length", "env.episode_length", "control steps per episode"),
  O("--ls-iterations", "env.ls_iterations", "cap on MJX line-search iterations (default 8)"),
  O("--solver-iterations", "env.solver_iterations", "cap on MJX solver iterations (default: the model's)"),
  O("--solver-tolerance", "env.solver_tolerance", "MJX solver's early-exit tolerance (default 1e-8)"),
  O("--seed", "seed", "PRNG seed"),
  O("--random-episodes", "data.random_episodes", "episodes of random actions in D_RAND"),
  O("--mpc-episodes", "data.mpc_episodes", "MPC episodes (batched envs) per iteration"),
  O("--rl-fraction", "data.rl_fraction", "share of each minibatch from D_RL"),
  O("--no-aggregation", "data.aggregate", "train on D_RAND and the latest iteration's D_RL only", const=False),
  O("--model", "dynamics.kind", "det (the paper), pe (PETS) or oracle (the simulator)", configs.MODEL_KINDS),
  O("--propagation", "dynamics.propagation", "expectation, ts_inf or ts1 (PETS' TS)", configs.PROPAGATIONS),
  O("--epochs", "dynamics.epochs", "model training epochs per iteration"),
  O("--batch-size", "dynamics.batch_size", "model minibatch size"),
  O("--lr", "dynamics.learning_rate", "model learning rate"),
  O("--hidden", "dynamics.hidden_sizes", "hidden layer widths, e.g. 500,500"),
  O("--ensemble-size", "dynamics.ensemble_size", "ensemble members E"),
  O("--predict-dtype", "dynamics.predict_dtype", "matmul dtype of the planner's model", configs.PREDICT_DTYPES),
  O("--predict", "dynamics.predict_delta", "model target: s'-s or s'", {"delta": True, "next": False}),
)
MBMF_OPTIONS = (
  O("--timesteps", "ppo.num_timesteps", "PPO env steps per PPO stage"),
  O("--num-envs", "ppo.num_envs", "PPO parallel envs"),
  O("--num-evals", "ppo.num_evals", "PPO evaluations (the first before training)"),
  O("--dagger-rounds", "distill.dagger_rounds", "DAgger rounds after behaviour cloning"),
  O("--epochs", "distill.epochs", "behaviour-cloning epochs"),
  O("--eval-episodes", "eval_episodes", "episodes behind every stage's evaluation (the same starts)"),
  O("--seed", "seed", "PRNG seed of the MB-MF stages"),
)
MBPO_OPTIONS = (
  O("--steps", "steps", "real env steps of the run, the random ones included"),
  O("--init-steps", "init_steps", "real steps of random actions first"),
  O("--updates-per-step", "sac.updates_per_step", "G, SAC updates per real step"),
  O("--rollouts", "rollout.rollouts_per_step", "M, model rollouts branched per real step"),
  O("--real-ratio", "sac.real_ratio", "share of each SAC batch from real data"),
  O("--model-train-freq", "rollout.model_train_freq", "real steps between model refits"),
  O("--eval-episodes", "eval_episodes", "episodes behind each evaluation"),
  O("--seed", "seed", "PRNG seed (--seeds packs several)"),
)
# The arguments of the library's fields that are not config fields.
NAMES = {
  "env.name": "env",
  "env.module": "--env-module",
  "dirs": "MBMF_DIR",
  "run_dir": "run_dir",
  "plan": "--distributed",
}
_ARGS = "out preset seeds studies vary devices stages run_index steps iteration policy width height time_limit episodes"
NAMES.update({f: "--" + f.replace("_", "-") for f in (_ARGS + " coordinator num_processes process_id").split()})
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
    else:
      parser.add_argument(o.flag, dest=o.dest, choices=o.choices and list(o.choices), help=o.help)
  parser.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE", help=sets_help + " (after the options)")


def _env_args(parser, env_help: str, preset: str = "cpu", presets=configs.PRESETS, **env) -> None:
  parser.add_argument("env", help=env_help, **env)
  modules_help = "a module whose import registers envs (repeatable; also MBRL_JAX_ENV_MODULES=M1,M2)"
  parser.add_argument("--env-module", action="append", default=[], metavar="MODULE", help=modules_help)
  parser.add_argument("--preset", default=preset, help=f"one of {', '.join(presets)} (default {preset})")


def _run_dir(parser, help: str = "run directory (default runs/ENV-PRESET-sSEED-TIME)") -> None:
  parser.add_argument("--out", help=help)
  parser.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")


def build_parser() -> argparse.ArgumentParser:
  """Every command's arguments. Numbers are read here; their ranges are the library's to check."""
  from mbrl_jax import envs, sweep

  env_help, stages = f"environment: one of {', '.join(envs.names())}", ", ".join(configs.MBMF_STAGES)
  parser = _Parser(prog="python -m mbrl_jax", description="model-based RL on batched MJX bodies")
  sub = parser.add_subparsers(dest="command", parser_class=_Parser, required=True)
  run = sub.add_parser("run", help="run Algorithm 1 (model-based RL with MPC) on an environment")
  _env_args(run, env_help)
  _run_dir(run)
  _add(run, RUN_OPTIONS, "any config field, e.g. planner.iterations=3 dynamics.num_elites=5")
  run.add_argument("--no-render", action="store_true", help="skip the video of the last iteration")
  run.add_argument("--tensorboard", action="store_true", help="also write TensorBoard event files to OUT/tensorboard")
  sw = sub.add_parser("sweep", help="variants x seeds packed into programs over the devices; the same command resumes")
  _env_args(sw, env_help, nargs="?", default="halfcheetah")
  sw.add_argument("--studies", nargs="+", default=[], metavar="STUDY", help=f"{', '.join(sweep.STUDIES)} or all")
  sw.add_argument(
    "--vary", nargs="+", default=[], metavar="FIELD=V1,V2", help="a study of a field: planner.horizon=5,10"
  )
  sw.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds of every variant")
  sw.add_argument("--out", required=True, help="sweep directory (the same command continues it)")
  sw.add_argument("--time-limit", type=float, metavar="SECONDS", help="stop (committed) past this wall time")
  sw.add_argument("--devices", type=int, metavar="N", help="shard over the first N devices (default all)")
  _add(sw, RUN_OPTIONS[:1], "config fields for every run")  # --iterations
  sw.add_argument("--distributed", action="store_true", help="one process of several (jax.distributed; docs/SWEEPS.md)")
  sw.add_argument("--coordinator", metavar="HOST:PORT", help="with --distributed: process 0's address")
  sw.add_argument("--num-processes", type=int, metavar="N", help="with --distributed: processes in the job")
  sw.add_argument("--process-id", type=int, metavar="I", help="with --distributed: this process, 0..N-1")
  mbmf = sub.add_parser("mbmf", help="distil a run's MPC expert, fine-tune it with PPO (MB-MF), and PPO from scratch")
  mbmf.add_argument("run_dir", help="a run directory of `run` (config.json and checkpoints/)")
  mbmf.add_argument("--preset", default="cpu", help=f"one of {', '.join(configs.MBMF_PRESETS)} (default cpu)")
  mbmf.add_argument("--stages", nargs="+", default=list(configs.MBMF_STAGES), metavar="STAGE", help=f"of {stages}")
  mbmf.add_argument("--out", help="output directory (default RUN_DIR/mbmf)")
  mbmf.add_argument("--run-index", type=int, default=0, help="which run of a sweep program is the expert")
  _add(mbmf, MBMF_OPTIONS, "any MB-MF config field, e.g. critic.rounds=0")
  mbpo = sub.add_parser("mbpo", help="MBPO: SAC on short model rollouts branched from real states")
  _env_args(mbpo, env_help + " (with --resume: the run's)", "mbpo-cpu", configs.MBPO_PRESETS, nargs="?")
  mbpo.set_defaults(preset=None)  # None: not typed (a resume refuses one); the command takes mbpo-cpu
  _run_dir(mbpo)
  mbpo.add_argument("--seeds", type=int, nargs="+", help="seeds packed into one program (default: --seed)")
  mbpo.add_argument("--vary", nargs="+", default=[], metavar="FIELD=V1,V2", help="variants: sac.real_ratio=0.05,0.2 (packed with the seeds) or of fields that shape the program (a program each)")  # fmt: skip
  _add(mbpo, MBPO_OPTIONS, "any MBPO config field, e.g. rollout.schedule=[20,100,1,15]")
  ev = sub.add_parser("evaluate", help="a run's agent in Gymnasium's own MuJoCo task of its body")
  ev.add_argument("run_dir", help="a run directory (run, mbpo; with --policy STAGE its mbmf/)")
  ev.add_argument("--gymnasium", action="store_true", required=True, help="in Gymnasium's task (HalfCheetah-v5, ...)")
  ev.add_argument("--policy", default="auto", help=f"auto (MBPO's policy, else MPC), mpc, mbpo or {stages}")
  ev.add_argument("--episodes", type=int, default=10, help="episodes (Gymnasium reset seeds SEED, SEED + 1, ...)")
  ev.add_argument("--seed", type=int, default=0)
  ev.add_argument("--run-index", type=int, default=0, help="which packed run (seed) of the directory")
  cmp = sub.add_parser("mbmf-compare", help="(also `mbmf compare`) MF's real steps to each MB-MF return, over seeds")
  cmp.add_argument("dirs", nargs="+", metavar="MBMF_DIR", help="MB-MF directories (metrics.csv), one per seed")
  render = sub.add_parser("render", help="an MP4 and a GIF of a run's MPC episode or an MB-MF policy")
  render.add_argument("run_dir", help="a run directory (with config.json and checkpoints/)")
  render.add_argument("--iteration", type=int, help="which iteration's episode (default: the last)")
  render.add_argument("--policy", default="mpc", choices=("mpc",) + configs.MBMF_STAGES, help="mpc or an MB-MF stage")
  render.add_argument("--steps", type=int, help="render only the first STEPS control steps")
  render.add_argument("--width", type=int, default=320)
  render.add_argument("--height", type=int, default=240)
  return parser


def typed(args, options: Sequence[Option]) -> tuple:
  """({field: value} that the options and --set give, {field: the option that gave it})."""
  given = [(o, getattr(args, o.dest)) for o in options if getattr(args, o.dest, None) is not None]
  fields = {o.field: v if o.const is not None else _value(o, v) for o, v in given}
  try:
    sets = configs.parse_overrides(args.set)
  except configs.ConfigError as e:
    raise UsageError(f"argument --set: {e}")
  return {**fields, **sets}, {**{o.field: o.flag for o, _ in given}, **{f: "--set" for f in sets}}


def _value(o: Option, text: str) -> Any:
  return o.choices[text] if isinstance(o.choices, dict) else text if o.choices else configs.parse_value(text)


def usage(e: configs.ConfigError, typed: dict, base: str, names: dict = NAMES) -> UsageError:
  """The line a ConfigError becomes: the option of its field (`typed`: config field -> the option
  the user typed it with; `names`: other fields -> their argument), else the options that the rule
  involves, else the preset (`base`) that the rest came from."""
  from mbrl_jax import preflight

  if isinstance(e, preflight.Oversize):
    return UsageError(f"argument {next((typed[f] for f in e.fields if f in typed), base)}: {e.message}")
  if e.field in names:
    return UsageError(f"argument {names[e.field]}: {e.message}{e.got}")
  if e.field in typed and typed[e.field] not in _WHOLE:
    return UsageError(f"argument {typed[e.field]}: {e.message}{e.got}")
  near = {typed[f] for f in typed if f == e.field or e.field.startswith(f + ".") or f.startswith(e.field + ".")}
  flags = sorted(near or set(typed.values()))
  if len(flags) == 1:
    return UsageError(f"argument {flags[0]}: {e}")
  return UsageError(f"argument {base}{' with ' + ', '.join(flags) if flags else ''}: {e}")


def resolve(args, options: Sequence[Option], preset: Callable[[], Any], extra: Callable[[], dict] = dict):
  """preset() + options -> a validated config (one replace: the options, --set and extra() together)."""
  fields, given = typed(args, options)
  try:
    return configs.replace(preset(), **{**extra(), **fields})
  except configs.ConfigError as e:
    raise usage(e, given, f"--preset {args.preset}")


def resolve_config(args) -> configs.MBRLConfig:
  """A run's config: its env's preset, the options, and the module that registered the env."""
  from mbrl_jax import envs

  preset = lambda: configs.get_preset(args.preset, args.env)  # noqa: E731
  return resolve(args, RUN_OPTIONS, preset, lambda: envs.module_fields(args.env, args.env_module))
