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
from typing import Optional, Sequence

from mbrl_jax import configs, interrupts, rundir

EXIT_USAGE = 2

# CLI option -> dotted MBRLConfig field.
OVERRIDES = {
    "iterations": "iterations",
    "horizon": "planner.horizon",
    "candidates": "planner.num_candidates",
    "episode_length": "env.episode_length",
    "seed": "seed",
    "random_episodes": "data.random_episodes",
    "mpc_episodes": "data.mpc_episodes",
    "rl_fraction": "data.rl_fraction",
    "epochs": "dynamics.epochs",
    "batch_size": "dynamics.batch_size",
    "lr": "dynamics.learning_rate",
    "hidden": "dynamics.hidden_sizes",
    "ensemble_size": "dynamics.ensemble_size",
    "unroll": "planner.unroll",
    "predict_dtype": "dynamics.predict_dtype",
    "ls_iterations": "env.ls_iterations",
    "solver_iterations": "env.solver_iterations",
    "solver_tolerance": "env.solver_tolerance",
    "small_linalg": "env.small_linalg",
    "planner": "planner",  # a planner name: configs.replace switches the planner type first
    "model": "dynamics.kind",
    "particles": "planner.num_particles",
    "propagation": "dynamics.propagation",
}
FIELD_TO_OPTION = {v.split(".")[-1]: "--" + k.replace("_", "-") for k, v in OVERRIDES.items()}
FIELD_TO_OPTION.update({"predict_delta": "--predict", "aggregate": "--no-aggregation", "kind": "--model",
                        "num_particles": "--particles"})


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


def _int_at_least(low: int):
  def parse(text: str) -> int:
    try:
      value = int(text)
    except ValueError:
      raise argparse.ArgumentTypeError(f"must be an integer >= {low} (got {text!r})")
    if value < low:
      raise argparse.ArgumentTypeError(f"must be an integer >= {low} (got {text!r})")
    return value
  return parse


def _float_in(low: float, high: float, low_open: bool = False):
  def parse(text: str) -> float:
    try:
      value = float(text)
    except ValueError:
      raise argparse.ArgumentTypeError(f"must be a number (got {text!r})")
    ok = math.isfinite(value) and (value > low if low_open else value >= low) and value <= high
    if not ok:
      raise argparse.ArgumentTypeError(f"must be in {'(' if low_open else '['}{low}, {high}] (got {text!r})")
    return value
  return parse


def _widths(text: str) -> tuple:
  try:
    widths = tuple(int(w) for w in text.split(","))
  except ValueError:
    raise argparse.ArgumentTypeError(f"must be comma-separated positive integers, e.g. 500,500 (got {text!r})")
  if not widths or min(widths) < 1:
    raise argparse.ArgumentTypeError(f"must be comma-separated positive integers, e.g. 500,500 (got {text!r})")
  return widths


def build_parser() -> argparse.ArgumentParser:
  parser = _Parser(prog="python -m mbrl_jax", description=__doc__.split("\n")[0])
  sub = parser.add_subparsers(dest="command", parser_class=_Parser, required=True)
  run = sub.add_parser("run", help="run Algorithm 1 (model-based RL with MPC) on an environment")
  run.add_argument("env", help=f"environment: one of {', '.join(configs.ENV_NAMES)}")
  run.add_argument("--preset", default="cpu", help=f"one of {', '.join(configs.PRESETS)} (default cpu)")
  run.add_argument("--out", type=Path, default=None, help="run directory (default runs/ENV-PRESET-sSEED-TIME)")
  run.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
  run.add_argument("--iterations", type=_int_at_least(1), help="Algorithm-1 iterations")
  run.add_argument("--horizon", type=_int_at_least(1), help="H, planning horizon")
  run.add_argument("--candidates", type=_int_at_least(1), help="K, candidate action sequences")
  run.add_argument("--episode-length", type=_int_at_least(16), help="control steps per episode")
  run.add_argument("--seed", type=_int_at_least(0), help="PRNG seed")
  run.add_argument("--random-episodes", type=_int_at_least(1), help="episodes of random actions in D_RAND")
  run.add_argument("--mpc-episodes", type=_int_at_least(1), help="MPC episodes (batched envs) per iteration")
  run.add_argument("--rl-fraction", type=_float_in(0.0, 1.0), help="share of each minibatch from D_RL")
  run.add_argument("--epochs", type=_int_at_least(1), help="model training epochs per iteration")
  run.add_argument("--batch-size", type=_int_at_least(1), help="model minibatch size")
  run.add_argument("--lr", type=_float_in(0.0, 1.0, low_open=True), help="model learning rate")
  run.add_argument("--hidden", type=_widths, help="hidden layer widths, e.g. 500,500")
  run.add_argument("--ensemble-size", type=_int_at_least(1), help="ensemble members E")
  run.add_argument("--predict-dtype", choices=configs.PREDICT_DTYPES,
                   help="matmul dtype of the planner's model predictions (training stays float32)")
  run.add_argument("--unroll", type=_int_at_least(1), help="planner horizon steps per loop iteration")
  run.add_argument("--ls-iterations", type=_int_at_least(1),
                   help="cap on MJX line-search iterations (default 8; the model's own is 50)")
  run.add_argument("--solver-iterations", type=_int_at_least(1),
                   help="cap on MJX constraint-solver iterations (default: the model's 4)")
  run.add_argument("--solver-tolerance", type=_float_in(0.0, 1.0, low_open=True),
                   help="MJX solver's early-exit tolerance (default: MuJoCo's 1e-8)")
  run.add_argument("--small-linalg", action="store_true", default=None,
                   help="MJX's 9x9 Cholesky as unrolled element-wise ops instead of library calls")
  run.add_argument("--planner", choices=configs.PLANNER_NAMES,
                   help="rs (random shooting, the paper), cem (PETS), icem or mppi; its fields via --set planner.F=V")
  run.add_argument("--model", choices=configs.MODEL_KINDS,
                   help="det (the paper's ensemble), pe (probabilistic ensemble, PETS) or oracle (the true simulator)")
  run.add_argument("--particles", type=_int_at_least(1), help="P, trajectory-sampling particles per candidate")
  run.add_argument("--propagation", choices=configs.PROPAGATIONS,
                   help="how particles use the members: expectation (mean), ts_inf or ts1 (PETS' TS)")
  run.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE",
                   help="any config field, e.g. planner.iterations=3 dynamics.num_elites=5 (after the options)")
  run.add_argument("--predict", choices=("delta", "next"), help="model target: s'-s (paper) or s'")
  run.add_argument("--no-aggregation", action="store_true",
                   help="train on D_RAND and only the latest iteration's D_RL")
  run.add_argument("--no-render", action="store_true", help="skip the video of the last iteration")
  render = sub.add_parser("render", help="write an MP4 and a GIF of a run's MPC episode or an MB-MF policy")
  render.add_argument("run_dir", type=Path, help="a run directory (with config.json and checkpoints/)")
  render.add_argument("--iteration", type=_int_at_least(1), help="which iteration's episode (default: the last)")
  render.add_argument("--policy", default="mpc", choices=("mpc",) + mbmf_stages(),
                      help="mpc (an iteration's MPC episode) or an MB-MF stage's policy: distill, ppo, mf")
  render.add_argument("--steps", type=_int_at_least(1), help="render only the first STEPS control steps")
  render.add_argument("--width", type=_int_at_least(16), default=320)
  render.add_argument("--height", type=_int_at_least(16), default=240)
  mbmf = sub.add_parser("mbmf", help="distil a finished run's MPC expert into a policy, fine-tune it with "
                                      "PPO (MB-MF) and train PPO from scratch (MF)")
  mbmf.add_argument("run_dir", type=Path, help="a run directory of `run` (config.json and checkpoints/)")
  mbmf.add_argument("--preset", default="cpu", help=f"one of {', '.join(configs.MBMF_PRESETS)} (default cpu)")
  mbmf.add_argument("--stages", nargs="+", default=list(mbmf_stages()), metavar="STAGE",
                    help=f"which of {', '.join(mbmf_stages())} (default all); a finished stage is reused")
  mbmf.add_argument("--out", type=Path, default=None, help="output directory (default RUN_DIR/mbmf)")
  mbmf.add_argument("--timesteps", type=_int_at_least(1), help="PPO env steps per PPO stage")
  mbmf.add_argument("--num-envs", type=_int_at_least(1), help="PPO parallel envs")
  mbmf.add_argument("--num-evals", type=_int_at_least(1), help="PPO evaluations (the first before training)")
  mbmf.add_argument("--dagger-rounds", type=_int_at_least(0), help="DAgger rounds after behaviour cloning")
  mbmf.add_argument("--epochs", type=_int_at_least(1), help="behaviour-cloning epochs")
  mbmf.add_argument("--seed", type=_int_at_least(0), help="PRNG seed of the MB-MF stages")
  mbmf.add_argument("--run-index", type=_int_at_least(0), default=0,
                    help="which of the directory's runs is the expert (a sweep program holds several; default 0)")
  sw = sub.add_parser("sweep", help="run many variants x seeds, packed into few programs and sharded over "
                                     "the devices (the report's ablations); the same command resumes")
  sw.add_argument("env", nargs="?", default="halfcheetah", help=f"environment: one of {', '.join(configs.ENV_NAMES)}")
  sw.add_argument("--preset", default="cpu", help=f"one of {', '.join(configs.PRESETS)} (default cpu)")
  sw.add_argument("--studies", nargs="+", default=[], metavar="STUDY",
                  help=f"the report's ablations: {', '.join(STUDY_NAMES)} or all")
  sw.add_argument("--vary", nargs="+", default=[], metavar="FIELD=V1,V2",
                  help="a study of any config field, e.g. planner.horizon=5,10 dynamics.learning_rate=1e-3,3e-4")
  sw.add_argument("--seeds", type=_int_at_least(0), nargs="+", default=[0], help="seeds of every variant")
  sw.add_argument("--out", type=Path, required=True, help="sweep directory (the same command continues it)")
  sw.add_argument("--iterations", type=_int_at_least(1), help="Algorithm-1 iterations of every run")
  sw.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE",
                  help="config fields for every run, e.g. env.ls_iterations=4")
  sw.add_argument("--time-limit", type=_float_in(0.0, 1e9), metavar="SECONDS",
                  help="stop after the first iteration that ends past this wall time (committed); "
                       "the same command continues")
  sw.add_argument("--devices", type=_int_at_least(1), metavar="N", help="shard over the first N devices (default all)")
  return parser


STUDY_NAMES = ("target", "aggregation", "episode_length", "horizon", "candidates")  # sweep.STUDIES


def _option_for(message: str) -> str:
  field = message.split(":", 1)[0].split(".")[-1]
  return FIELD_TO_OPTION.get(field, field)


def resolve_config(args: argparse.Namespace) -> configs.MBRLConfig:
  """Preset + explicit options -> a validated config; raises UsageError naming the option."""
  if args.env not in configs.ENV_NAMES:
    raise UsageError(f"argument env: unknown environment {args.env!r} (choose from {', '.join(configs.ENV_NAMES)})")
  if args.preset not in configs.PRESETS:
    raise UsageError(f"argument --preset: unknown preset {args.preset!r} (choose from {', '.join(configs.PRESETS)})")
  overrides = {field: getattr(args, opt) for opt, field in OVERRIDES.items() if getattr(args, opt) is not None}
  if args.predict is not None:
    overrides["dynamics.predict_delta"] = args.predict == "delta"
  if args.no_aggregation:
    overrides["data.aggregate"] = False
  try:
    sets = configs.parse_overrides(args.set)
  except ValueError as e:
    raise UsageError(f"argument --set: {e}")
  try:  # one replace, so that options and --set fields are validated together
    return configs.replace(configs.get_preset(args.preset), **{**overrides, **sets})
  except ValueError as e:
    field = str(e).split(":", 1)[0]
    from_set = any(k == field or k.endswith("." + field.split(".")[-1]) or field.startswith(k + ".")
                   for k in sets)
    option = "--set" if from_set else _option_for(str(e))
    if option not in FIELD_TO_OPTION.values() and not option.startswith("--"):
      option = "--set"
    raise UsageError(f"argument {option}: {str(e) if option == '--set' else str(e).split(': ', 1)[-1]}")


def _explicit_overrides(args: argparse.Namespace) -> list:
  given = ["--" + o.replace("_", "-") for o in OVERRIDES if getattr(args, o) is not None]
  if args.predict is not None:
    given.append("--predict")
  if args.no_aggregation:
    given.append("--no-aggregation")
  if args.set:
    given.append("--set")
  return given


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
  _check_memory(config)
  return config, out


def _check_fresh(out: Path, config: configs.MBRLConfig) -> None:
  """Refuses a directory that holds (part of) a run, naming what is there. One that holds nothing
  committed (a start interrupted or killed before its first checkpoint) is accepted when it holds
  no config or this one: the run starts over there (cmd_run clears it under the lock)."""
  present = rundir.run_files(out)
  if not present:
    return
  if rundir.committed_steps(out / "checkpoints"):
    if "config.json" in present:
      raise UsageError(f"argument --out: {out} already holds a run; pass --resume to continue it or pick another --out")
    raise UsageError(f"argument --out: {out} holds part of a run ({', '.join(present)}) but no config.json, so it "
                     "cannot be resumed; remove it or pick another --out")
  if "config.json" in present:
    try:
      same = configs.MBRLConfig.from_json((out / "config.json").read_text()) == config
    except (ValueError, TypeError, OSError):
      same = False
    if not same:
      raise UsageError(f"argument --out: {out} holds another run's config.json (nothing committed); remove it or "
                       "pick another --out")


def check_memory(config: configs.MBRLConfig, seeds: int = 1) -> Optional[str]:
  """For experiments/ scripts: the one-line reason `config` x `seeds` cannot fit here, or None."""
  try:
    _check_memory(config, seeds)
  except UsageError as e:
    return str(e)
  return None


def read_run_config(run_dir: Path, option: str) -> configs.MBRLConfig:
  try:
    return configs.MBRLConfig.from_json((run_dir / "config.json").read_text())
  except (ValueError, TypeError, OSError) as e:
    raise UsageError(f"argument {option}: {run_dir}/config.json is not a valid config ({e})")


def _check_memory(config: configs.MBRLConfig, seeds: int = 1) -> None:
  """Refuses datasets that cannot fit in this machine's memory, before anything is allocated."""
  need = configs.dataset_bytes(config, seeds)
  try:
    have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
  except (ValueError, OSError, AttributeError):
    return
  if need > have:
    raise UsageError(f"argument --iterations: D_RAND + D_RL need {need / 2**30:.1f} GiB, more than this machine's "
                     f"{have / 2**30:.1f} GiB (fewer iterations, episodes or a shorter episode)")


def mbmf_stages() -> tuple:
  return ("distill", "ppo", "mf")  # mbrl_jax.mbmf.STAGES, without importing brax for --help


MBMF_OVERRIDES = {"timesteps": "ppo.num_timesteps", "num_envs": "ppo.num_envs", "num_evals": "ppo.num_evals",
                  "dagger_rounds": "distill.dagger_rounds", "epochs": "distill.epochs", "seed": "seed"}


def resolve_mbmf_config(args: argparse.Namespace) -> configs.MBMFConfig:
  if args.preset not in configs.MBMF_PRESETS:
    raise UsageError(f"argument --preset: unknown preset {args.preset!r} (choose from {', '.join(configs.MBMF_PRESETS)})")
  bad = [s for s in args.stages if s not in mbmf_stages()]
  if bad:
    raise UsageError(f"argument --stages: unknown stage {bad[0]!r} (choose from {', '.join(mbmf_stages())})")
  if not (args.run_dir / "config.json").is_file() or not (args.run_dir / "checkpoints").is_dir():
    raise UsageError(f"argument run_dir: {args.run_dir} is not a run directory (needs config.json and checkpoints/)")
  _check_out(args.out if args.out is not None else args.run_dir / "mbmf")
  overrides = {field: getattr(args, opt) for opt, field in MBMF_OVERRIDES.items() if getattr(args, opt) is not None}
  try:
    return configs.replace(configs.MBMF_PRESETS[args.preset], **overrides)
  except ValueError as e:
    field = str(e).split(":", 1)[0].split(".")[-1]
    option = {v.split(".")[-1]: "--" + k.replace("_", "-") for k, v in MBMF_OVERRIDES.items()}.get(field, field)
    raise UsageError(f"argument {option}: {str(e).split(': ', 1)[-1]}")


def prepare_sweep(args: argparse.Namespace):
  """The sweep's plan from the arguments, checked against --out and memory; writes nothing."""
  from mbrl_jax import sweep
  if args.env not in configs.ENV_NAMES:
    raise UsageError(f"argument env: unknown environment {args.env!r} (choose from {', '.join(configs.ENV_NAMES)})")
  if args.preset not in configs.PRESETS:
    raise UsageError(f"argument --preset: unknown preset {args.preset!r} (choose from {', '.join(configs.PRESETS)})")
  studies = list(sweep.STUDIES) if "all" in args.studies else list(args.studies)
  bad = [s for s in studies if s not in sweep.STUDIES]
  if bad:
    raise UsageError(f"argument --studies: unknown study {bad[0]!r} (choose from {', '.join(sweep.STUDIES)}, all)")
  if len(set(args.seeds)) != len(args.seeds):
    raise UsageError(f"argument --seeds: must be distinct (got {args.seeds})")
  try:
    sets = configs.parse_overrides(args.set)
    if args.iterations is not None:
      sets["iterations"] = args.iterations
    base = configs.replace(configs.get_preset(args.preset), **sets)
  except ValueError as e:
    raise UsageError(f"argument --set: {e}")
  try:
    plan = sweep.plan_sweep(base, studies, args.seeds, sweep.parse_vary(args.vary))
  except ValueError as e:
    raise UsageError(f"argument --vary: {e}")
  _check_out(args.out)
  try:
    sweep.check_plan_dir(plan, args.out)
  except ValueError as e:
    raise UsageError(f"argument --out: {str(e).split(': ', 1)[-1]}")
  for _, idx in plan.programs:
    _check_memory(plan.runs[idx[0]].config, len(idx))
  return plan


def cmd_sweep(args: argparse.Namespace) -> int:
  plan = prepare_sweep(args)
  _SESSION.kind, _SESSION.out, _SESSION.created = "sweep", args.out, not args.out.exists()
  with rundir.lock(args.out):
    setup_jax()
    import jax
    from mbrl_jax import sweep
    devices = None
    if args.devices is not None:
      if args.devices > len(jax.devices()):
        raise UsageError(f"argument --devices: {args.devices} asked, {len(jax.devices())} present")
      devices = jax.devices()[:args.devices]
    n_dev = len(devices or jax.devices())
    print(f"mbrl-jax sweep: {len(plan.runs)} runs ({len(plan.runs) // len(plan.seeds)} variants x "
          f"{len(plan.seeds)} seeds) in {len(plan.programs)} program(s), preset {args.preset}, on {n_dev} "
          f"{jax.devices()[0].platform} device(s)")
    print(f"sweep directory: {args.out}")
    command = "python -m mbrl_jax " + " ".join(sys.argv[1:]) if sys.argv else ""
    try:
      histories = sweep.run_sweep(plan, args.out, args.time_limit, devices, log=lambda s: print(s, flush=True),
                                  progress_fn=lambda p: print(sweep.eta_line(p), flush=True),
                                  watch=_SESSION.watch)
    except sweep.TimeUp as e:
      print(f"{e}; stopped at a committed checkpoint: the same command continues the sweep", flush=True)
      return 0
    paths = sweep.write_results(plan, args.out, histories, command)
  head, runs_table = (args.out / "results" / "summary.md").read_text().split("\n## ")[:2]
  print()
  print(f"{head}\n## {runs_table}")  # the header and the per-variant table; the rest is in the file
  print("outputs:")
  for p in paths:
    print(f"  {p}")
  return 0


def cmd_mbmf(args: argparse.Namespace) -> int:
  config = resolve_mbmf_config(args)
  setup_jax()
  import jax
  from mbrl_jax import mbmf

  out = args.out or args.run_dir / "mbmf"
  _SESSION.kind, _SESSION.out, _SESSION.created = "mbmf", out, not out.exists()
  print(f"mbrl-jax mbmf: {args.run_dir}, preset {args.preset}, stages {' '.join(args.stages)}, "
        f"PPO {config.ppo.num_timesteps} steps x {config.ppo.num_envs} envs, on {jax.devices()[0].platform}")
  print(f"output directory: {out}")
  with contextlib.ExitStack() as held:  # the run directory, and the output directory if elsewhere
    held.enter_context(rundir.lock(args.run_dir))
    if not out.resolve().is_relative_to(args.run_dir.resolve()):
      held.enter_context(rundir.lock(out))
    try:
      rows = mbmf.run_mbmf(args.run_dir, config, stages=tuple(args.stages), out_dir=out,
                           log=lambda s: print(s, flush=True), run_index=args.run_index,
                           watch=_SESSION.watch)
    except ValueError as e:
      raise UsageError(str(e))
  print()
  for stage in ("mb", "distill", "ppo", "mf"):
    part = [r for r in rows if r["stage"] == stage]
    if part:
      best = max(part, key=lambda r: r["return_mean"])
      print(f"  {stage:8s} last return {part[-1]['return_mean']:8.1f} at {part[-1]['env_steps']:>10d} env steps; "
            f"best {best['return_mean']:8.1f}")
  print("outputs:")
  for name in ("config.json", "metrics.csv", "mbmf.png", *[s for s in ("distill", "ppo", "mf") if (out / s).exists()]):
    print(f"  {out / name}")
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
  with rundir.lock(out):
    if not args.resume:
      _check_fresh(out, config)  # again, under the lock: another process may have started here meanwhile
      if rundir.run_files(out):  # leftovers of a start that committed nothing, with this config
        print(f"starting over in {out}: it holds nothing committed")
        rundir.remove_uncommitted(out)
    return _run_locked(args, config, out)


def _run_locked(args: argparse.Namespace, config: configs.MBRLConfig, out: Path) -> int:
  setup_jax()
  import jax
  from mbrl_jax import precision, reporting, runner

  if config.dynamics.predict_dtype == "auto":
    config = precision.resolve(config)
  print(f"mbrl-jax: {args.env}, {'resuming' if args.resume else 'preset ' + args.preset}, "
        f"{config.iterations} iterations, planner {configs.planner_name(config.planner)} "
        f"K={config.planner.num_candidates} H={config.planner.horizon} P={config.planner.num_particles}, "
        f"model {config.dynamics.kind} ({config.dynamics.propagation}, {config.dynamics.predict_dtype}), "
        f"episode {config.env.episode_length} steps, seed {config.seed}, on {jax.devices()[0].platform}")
  print(f"run directory: {out}")
  title = (f"{args.env}: {configs.planner_name(config.planner)} K={config.planner.num_candidates}, "
           f"H={config.planner.horizon}, model {config.dynamics.kind}, seed {config.seed}")

  def on_progress(p: "runner.Progress"):
    # Called once the iteration's checkpoint has committed; rewritten atomically every time, so a
    # killed run keeps the metrics and plot of exactly its committed iterations.
    print(reporting.progress_line(p), flush=True)
    reporting.write_metrics_csv(out / "metrics.csv", p.history)
    reporting.plot_rewards(out / "reward.png", p.history, title)

  try:
    history = runner.run(config, out, resume=args.resume, progress_fn=on_progress, watch=_SESSION.watch)
  except runner.ConfigMismatch as e:
    raise UsageError(f"argument --resume: {e}")
  reporting.write_metrics_csv(out / "metrics.csv", history)
  reporting.plot_rewards(out / "reward.png", history, title)
  outputs = [out / name for name in ("config.json", "metrics.csv", "reward.png", "checkpoints")]
  if not args.no_render:
    outputs += _render_or_notice(out)
  print()
  print(reporting.summary_table(history, config.eval_horizons))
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
  return 0


def _dispatch(parser, argv, exiting: bool, stack: contextlib.ExitStack) -> int:
  try:
    args = parser.parse_args(argv)
    if args.command == "run":
      return cmd_run(args)
    if args.command == "render":
      return cmd_render(args)
    if args.command == "mbmf":
      return cmd_mbmf(args)
    if args.command == "sweep":
      return cmd_sweep(args)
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
    print(f"mbrl_jax: error: {e}; the run's last good checkpoint is kept (a resume repeats this: start a new "
          "run with a smaller --lr or fewer --epochs)", file=sys.stderr)
    return 1
  except OSError as e:  # disk full, permissions, a vanished directory
    where = f" {e.filename}" if getattr(e, "filename", None) else ""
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
