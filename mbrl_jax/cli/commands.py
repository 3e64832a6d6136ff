"""The commands of `python -m mbrl_jax`: each resolves its config through the options table, calls
the API and prints what it wrote. ConfigErrors go up to `cli.main`, which names the option."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from mbrl_jax import configs, rundir
from mbrl_jax.cli.options import resolve_config, typed
from mbrl_jax.configs.options import ARGUMENTS, MBMF_OPTIONS, MBPO_OPTIONS, RUN_OPTIONS, blame
from mbrl_jax.process import setup_jax


@dataclasses.dataclass
class Command:
  """What the command in progress writes (`kind`, `out`), for the advice after an interrupt or a
  failure, and what its ConfigErrors become (`given`: field -> the option that gave it; `base`: what
  the other fields came from; `names`: the arguments of fields that are not config fields)."""

  kind: str = "run"
  out: "str | Path | None" = None
  given: dict = dataclasses.field(default_factory=dict)
  base: str = ""
  names: dict = dataclasses.field(default_factory=lambda: dict(ARGUMENTS))

  def hint(self, error: BaseException | None = None) -> str:
    return rundir.advice(self.out, self.kind, error)

  def usage(self, e: configs.ConfigError) -> str:
    return blame(e, self.given, self.base, self.names)


def _say(text: str) -> int:
  print(text, flush=True)
  return 0


def _outputs(summary: str, directory, names, more=()) -> int:
  paths = [p for p in (Path(directory) / n for n in names) if p.exists()] + list(more)
  return _say(f"\n{summary}\noutputs:\n" + "\n".join(f"  {p}" for p in paths))


def cmd_run(args, cmd: Command) -> int:
  from mbrl_jax import api, render, reporting

  if args.resume:  # options change the saved config: more --iterations extends the run
    fields, cmd.given = typed(args, RUN_OPTIONS)
    cmd.names.update(out="--resume", config="--resume")
    config = configs.replace(api.saved_config(args.out), **fields) if fields else None
  else:
    config = resolve_config(args, cmd)
  cmd.out = args.out if args.out is not None or args.resume else api.default_run_dir(config, args.preset)
  setup_jax()
  progress = lambda i, row: _say(reporting.progress_line(i, row["iterations"], row, row["eta_s"]))  # noqa: E731
  result = api.train(config, cmd.out, resume=args.resume, progress_fn=progress, tensorboard=args.tensorboard)
  videos = [] if args.no_render else render.render_last(cmd.out)
  summary = reporting.summary_table(result.history, result.config.eval_horizons) + "\n"
  return _outputs(summary, cmd.out, rundir.RUN_FILES + (("tensorboard",) if args.tensorboard else ()), videos)


def cmd_sweep(args, cmd: Command) -> int:
  from mbrl_jax import api, distributed, reporting, sweep

  cmd.kind, cmd.out, cmd.names["config"] = "sweep", args.out, "--out"
  base = resolve_config(args, cmd)  # the preset, --iterations and --set; the variants come later
  cmd.given.update({field: "--studies" for field in sweep.study_fields(args.studies)})
  cmd.given.update({f.split("=")[0]: "--vary" for f in args.vary})
  where = {k: getattr(args, k) for k in ("coordinator", "num_processes", "process_id") if getattr(args, k) is not None}
  setup_jax()
  first = lambda row: row["run_in_program"] == 0 and distributed.is_primary()  # noqa: E731  one line per iteration
  try:
    api.run_sweep(
      base, args.out, studies=args.studies, seeds=args.seeds, vary=args.vary, time_limit=args.time_limit,
      devices=args.devices, progress_fn=lambda i, row: first(row) and _say(reporting.sweep_progress_line(i, row)),
      command=" ".join(["python -m mbrl_jax", *sys.argv[1:]]), distributed=where or args.distributed,
    )  # fmt: skip
  except sweep.TimeUp as e:
    return _say(f"{e}; stopped at a committed checkpoint: the same command continues the sweep")
  if not distributed.is_primary():
    return _say(f"process {distributed.process_index()}: done (process 0 writes {args.out}/results)")
  results = Path(args.out) / "results"
  head, runs_table = (results / "summary.md").read_text().split("\n## ")[:2]  # the rest is in the file
  return _outputs(f"{head}\n## {runs_table}", results, sorted(p.name for p in results.iterdir()))


def cmd_mbmf(args, cmd: Command) -> int:
  from mbrl_jax import api, reporting

  fields, cmd.given = typed(args, MBMF_OPTIONS)
  cmd.kind, cmd.base = "mbmf", f"--preset {args.preset}"
  config = configs.replace(configs.get_mbmf_preset(args.preset), **fields)
  setup_jax()
  from mbrl_jax import mbmf, mbmf_dir  # after setup_jax: they import MJX

  mbmf.check_stages(args.stages)  # as run_mbmf orders its checks: the stages, then the directories
  cmd.out = str(mbmf_dir.output_of(Path(args.run_dir), args.out or None))
  _say(f"mbrl-jax mbmf: {args.run_dir}, preset {args.preset}, stages {' '.join(args.stages)}; output: {cmd.out}")
  rows = api.run_mbmf(args.run_dir, config, stages=args.stages, out=cmd.out, run_index=args.run_index)
  files = ("config.json", "metrics.csv", "mbmf.png", *configs.MBMF_STAGES)
  return _outputs(reporting.mbmf_summary(rows), cmd.out, files)


def cmd_mbpo(args, cmd: Command) -> int:
  from mbrl_jax import api, envs

  setup_jax()  # first: mbrl_jax.mbpo imports brax, which imports mujoco.mjx
  from mbrl_jax.mbpo import run, sweep

  fields, cmd.given = typed(args, MBPO_OPTIONS)
  cmd.kind, cmd.out, cmd.base = "mbpo", args.out, f"--preset {args.preset or 'mbpo-cpu'}"
  cmd.names["out"] = "--resume" if args.resume else "--out"
  modules = envs.module_fields(args.env, args.env_module) if args.env and not args.resume else {}
  config = run.config_for(args.env, args.preset, {**modules, **fields}, resume=args.resume, out=args.out)
  cmd.given.update({f.split("=")[0]: "--vary" for f in args.vary})
  if sweep.has_programs(args.vary):  # fields that shape the program: a program each
    results = api.sweep_mbpo(config, args.out, seeds=args.seeds, vary=args.vary)
    return _outputs("".join(map(run.summary, results)), args.out, ("summary.md", "programs"))
  cmd.out = args.out if args.out is not None else api.default_run_dir(config, args.preset or "mbpo-cpu")
  result = api.train_mbpo(config, cmd.out, seeds=args.seeds, vary=args.vary or None, resume=args.resume)
  return _outputs(run.summary(result), cmd.out, run.RUN_FILES)


def cmd_evaluate(args, cmd: Command) -> int:
  cmd.kind, cmd.out, cmd.base = "evaluate", args.run_dir, "evaluate"
  setup_jax()
  from mbrl_jax import api, gymnasium_eval

  r = api.evaluate(args.run_dir, policy=args.policy, episodes=args.episodes, seed=args.seed, run_index=args.run_index)  # fmt: skip
  return _say(gymnasium_eval.describe(r, args.run_dir))


def cmd_mbmf_compare(args, cmd: Command) -> int:
  from mbrl_jax import api, mbmf_compare

  cmd.base = "MBMF_DIR"
  return _say(mbmf_compare.format_comparison(api.compare_mbmf(args.dirs, mf_dirs=args.mf, plot=args.plot)))


def cmd_render(args, cmd: Command) -> int:
  from mbrl_jax import api

  cmd.kind, cmd.out, cmd.base = "render", args.run_dir, "render"
  setup_jax()
  paths = api.render_video(args.run_dir, policy=args.policy, iteration=args.iteration, steps=args.steps, width=args.width, height=args.height)  # fmt: skip
  return _say("\n".join(map(str, paths)))


# `cmd_mbmf_compare` is `mbmf-compare`.
COMMANDS = {name[4:].replace("_", "-"): f for name, f in dict(globals()).items() if name.startswith("cmd_")}
