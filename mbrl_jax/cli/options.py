"""The parser, built from the library's table of options (`configs.options`), and the one line a
ConfigError becomes: the option the user typed for the error's field."""

from __future__ import annotations

import argparse
from typing import Sequence

from mbrl_jax import configs
from mbrl_jax.configs.options import ARGUMENTS, MBMF_OPTIONS, MBPO_OPTIONS, RUN_OPTIONS, SWEEP_OPTIONS, Option

EXIT_USAGE = 2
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


def _env(parser, env_help: str, preset: str = "cpu", presets=configs.PRESETS, **env) -> None:
  parser.add_argument("env", help=env_help, **env)
  modules = "a module whose import registers envs (repeatable; also MBRL_JAX_ENV_MODULES=M1,M2)"
  parser.add_argument("--env-module", action="append", default=[], metavar="MODULE", help=modules)
  parser.add_argument("--preset", default=preset, help=f"one of {', '.join(presets)} (default {preset})")


def _out(parser, help: str = "run directory (default runs/ENV-PRESET-sSEED-TIME)", resume: bool = True) -> None:
  parser.add_argument("--out", help=help, required=not resume)
  if resume:
    parser.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")


def build_parser() -> argparse.ArgumentParser:
  """Every command's arguments. Numbers are read here; their ranges are the library's to check."""
  from mbrl_jax import envs, sweep

  env_help, stages = f"environment: one of {', '.join(envs.names())}", ", ".join(configs.MBMF_STAGES)
  parser = _Parser(prog="python -m mbrl_jax", description="model-based RL on batched MJX bodies")
  sub = parser.add_subparsers(dest="command", parser_class=_Parser, required=True)
  run = sub.add_parser("run", help="run Algorithm 1 (model-based RL with MPC) on an environment")
  _env(run, env_help)
  _out(run)
  _add(run, RUN_OPTIONS, "any config field, e.g. planner.iterations=3")
  run.add_argument("--no-render", action="store_true", help="skip the video of the last iteration")
  run.add_argument("--tensorboard", action="store_true", help="also write TensorBoard event files to OUT/tensorboard")
  sw = sub.add_parser("sweep", help="variants x seeds packed into programs over the devices; the same command resumes")
  _env(sw, env_help, nargs="?", default="halfcheetah")
  _out(sw, "sweep directory (the same command continues it)", resume=False)
  sw.add_argument("--studies", nargs="+", default=[], metavar="STUDY", help=f"{', '.join(sweep.STUDIES)} or all")
  sw.add_argument(
    "--vary", nargs="+", default=[], metavar="FIELD=V1,V2", help="a study of a field: planner.horizon=5,10"
  )
  sw.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds of every variant")
  sw.add_argument("--time-limit", type=float, metavar="SECONDS", help="stop (committed) past this wall time")
  sw.add_argument("--devices", type=int, metavar="N", help="shard over the first N devices (default all)")
  _add(sw, SWEEP_OPTIONS, "config fields for every run")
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
  _env(mbpo, env_help + " (with --resume: the run's)", "mbpo-cpu", configs.MBPO_PRESETS, nargs="?")
  _out(mbpo)
  mbpo.set_defaults(preset=None)  # None: not typed (a resume refuses one); the command takes mbpo-cpu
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
  try:
    sets = configs.parse_overrides(args.set)
  except configs.ConfigError as e:
    raise UsageError(f"argument --set: {e}")
  return {**{o.field: o.value(v) for o, v in given}, **sets}, {**{o.field: o.flag for o, _ in given}, **{f: "--set" for f in sets}}  # fmt: skip


def usage(e: configs.ConfigError, typed: dict, base: str, names: dict = ARGUMENTS) -> UsageError:
  """The line a ConfigError becomes: the option the user typed for its field (`typed`: field ->
  option), else its argument (`names`), else the options that the rule involves, else the preset
  (`base`) that the rest came from."""
  from mbrl_jax import preflight

  if isinstance(e, preflight.Oversize):
    return UsageError(f"argument {next((typed[f] for f in e.fields if f in typed), base)}: {e.message}")
  if e.field in typed and typed[e.field] not in _WHOLE:
    return UsageError(f"argument {typed[e.field]}: {e.message}{e.got}")
  if e.field in names:
    return UsageError(f"argument {names[e.field]}: {e.message}{e.got}")
  near = {typed[f] for f in typed if f == e.field or e.field.startswith(f + ".") or f.startswith(e.field + ".")}
  flags = sorted(near or set(typed.values()))
  if len(flags) == 1:
    return UsageError(f"argument {flags[0]}: {e}")
  return UsageError(f"argument {base}{' with ' + ', '.join(flags) if flags else ''}: {e}")


def resolve_config(args, cmd=None) -> configs.MBRLConfig:
  """A run's config: its env's preset, the options and --set, and the module that registered the env."""
  from mbrl_jax import envs

  fields, given = typed(args, RUN_OPTIONS)
  base = f"--preset {args.preset}"
  if cmd is not None:
    cmd.given, cmd.base = given, base
  try:
    return configs.replace(configs.get_preset(args.preset, args.env), **{**envs.module_fields(args.env, args.env_module), **fields})  # fmt: skip
  except configs.ConfigError as e:
    raise usage(e, given, base) from None
