"""Runs one preset for several seeds batched in one program (`run_seeds`: jit(vmap) over seeds) and
writes a results table.

    python experiments/run_seeds.py --preset paper --seeds 0 1 2 --out runs/paper-seeds
    python experiments/run_seeds.py --preset paper --set env.ls_iterations=8 planner.unroll=15 --out ...

Writes OUT/checkpoints/ (all seeds), OUT/metrics_seed<S>.csv and OUT/summary.md: per-iteration return
(mean, min, max over seeds of each seed's mean episode return), wall time per stage, the card and
the command. This is what docs/RESULTS.md quotes.
"""
from __future__ import annotations

import datetime
import platform
import sys
import time
from pathlib import Path

import numpy as np


from mbrl_jax import configs, reporting, runner
from mbrl_jax.cli import ScriptParser, check_memory, setup_jax


def summarize(histories: dict, config: configs.MBRLConfig, device: str, command: str, total_s: dict) -> str:
  seeds = sorted(histories)
  n_it = min(len(h) for h in histories.values())
  lines = [f"# {config.env.name}: {len(seeds)} seeds", "",
           f"- device: {device}", f"- date: {datetime.date.today().isoformat()}",
           f"- command: `{command}`",
           f"- config: planner {configs.planner_name(config.planner)} K={config.planner.num_candidates}, "
           f"H={config.planner.horizon}, P={config.planner.num_particles}, model {config.dynamics.kind} "
           f"({config.dynamics.propagation}, {config.dynamics.activation}, {config.dynamics.predict_dtype}), episode "
           f"{config.env.episode_length}, {config.iterations} iterations, D_RAND {config.data.random_episodes} "
           f"episodes, {config.data.mpc_episodes} MPC episodes/iteration, model {config.dynamics.hidden_sizes} "
           f"x{config.dynamics.ensemble_size}, {config.dynamics.epochs} epochs; MJX solver caps: iterations "
           f"{config.env.solver_iterations or 'model'}, line search {config.env.ls_iterations or 'model'}", "",
           "| iteration | return mean | min over seeds | max over seeds | train s | MPC s | iteration s |",
           "| --- | --- | --- | --- | --- | --- | --- |"]
  for i in range(n_it):
    rets = np.array([histories[s][i]["return_mean"] for s in seeds])
    t = lambda k: np.mean([histories[s][i].get(k, 0.0) for s in seeds])
    label = "0 (random)" if i == 0 else str(i)
    t_it = t("time_random_s") if i == 0 else t("time_iteration_s")
    lines.append(f"| {label} | {rets.mean():.1f} | {rets.min():.1f} | {rets.max():.1f} | {t('time_train_s'):.2f} | "
                 f"{t('time_mpc_s'):.2f} | {t_it:.2f} |")
  if n_it < 2:
    return "\n".join(lines) + "\n"
  best = [max(r["return_mean"] for r in histories[s][1:]) for s in seeds]
  last = [histories[s][-1]["return_mean"] for s in seeds]
  lines += ["", f"- best-iteration return per seed: {', '.join(f'{b:.1f}' for b in best)}; mean {np.mean(best):.1f}",
            f"- last-iteration return per seed: {', '.join(f'{b:.1f}' for b in last)}; mean {np.mean(last):.1f}",
            f"- whole run, all seeds batched in one program (vmap), wall time: {total_s:.1f} s "
            "(includes compilation and checkpoint writes)"]
  return "\n".join(lines) + "\n"


def main() -> None:
  p = ScriptParser(description=__doc__.split("\n")[0])
  p.add_argument("--preset", default="cpu", choices=sorted(configs.PRESETS))
  p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
  p.add_argument("--out", type=Path, required=True)
  p.add_argument("--iterations", type=int, default=None)
  p.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                 help="dotted config overrides, values as JSON, e.g. env.ls_iterations=8 planner.unroll=15")
  p.add_argument("--resume", action="store_true",
                 help="continue the run in --out from its last checkpoint (the same preset, seeds and --set)")
  p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                 help="stop after the first iteration that ends past this wall time (its checkpoint "
                      "written); run again with --resume to continue")
  args = p.parse_args()
  if args.resume:
    if not (args.out / "checkpoints").is_dir():
      p.error(f"--resume: {args.out} holds no checkpoints/")
  elif args.out.exists() and (not args.out.is_dir() or any(args.out.iterdir())):
    p.error(f"--out: {args.out} exists and is not an empty directory; pick another (nothing is overwritten)")
  if len(set(args.seeds)) != len(args.seeds) or min(args.seeds) < 0:
    p.error(f"--seeds: must be distinct integers >= 0 (got {args.seeds})")
  if args.iterations is not None and args.iterations < 1:
    p.error(f"--iterations: must be >= 1 (got {args.iterations})")
  base = configs.get_preset(args.preset)
  try:
    sets = configs.parse_overrides(args.set)
    base = configs.replace(base, **sets)
    if args.iterations is not None:
      base = configs.replace(base, iterations=args.iterations)
  except (ValueError, TypeError) as e:
    p.error(f"--set: {e}")
  if args.resume:  # the saved config, with its resolved 'auto' fields, is the run's
    saved = configs.MBRLConfig.from_json((args.out / "config.json").read_text())
    if configs.replace(base, **{"dynamics.predict_dtype": saved.dynamics.predict_dtype}) != saved:
      p.error(f"--resume: {args.out}/config.json differs from this preset and --set; resume with the same ones")
    base = saved
  problem = check_memory(base, len(args.seeds))
  if problem:
    p.error(problem.replace("argument --iterations: ", "--iterations: "))
  setup_jax()
  import jax
  dev = jax.devices()[0]
  device = f"{dev.platform} {getattr(dev, 'device_kind', '')} ({platform.node()}), jax {jax.__version__}"
  print(f"device: {device}", flush=True)
  start = time.perf_counter()
  command = " ".join(["python"] + sys.argv)

  def write(histories_list):
    histories = dict(zip(args.seeds, histories_list))
    for seed, hist in histories.items():
      reporting.write_metrics_csv(args.out / f"metrics_seed{seed}.csv", hist)
    text = summarize(histories, base, device, command, time.perf_counter() - start)
    (args.out / "summary.md").write_text(text)
    return text

  def progress(pr):
    print(" | ".join(f"seed {s}: {r['return_mean']:.1f}" for s, r in zip(args.seeds, pr.rows))
          + "  <- " + reporting.progress_line(pr), flush=True)
    write(pr.histories)  # a run cut short still leaves its table

  class TimeUp(Exception):
    pass

  def progress_or_stop(pr):
    progress(pr)
    if args.time_limit is not None and time.perf_counter() - start > args.time_limit and pr.iteration < pr.total:
      raise TimeUp(pr.histories)

  try:
    batch = runner.run_seeds(base, args.seeds, args.out, resume=args.resume, log=lambda s: print(s, flush=True),
                           progress_fn=progress_or_stop)
  except TimeUp as stop:
    write(stop.args[0])
    print(f"time limit: stopped after a committed checkpoint; continue with the same command and --resume "
          f"--out {args.out}", flush=True)
    return
  reporting.plot_rewards(args.out / "reward_seed0.png", batch[0], f"seed {args.seeds[0]}")
  text = write(batch)
  (args.out / "finished").write_text(f"{base.iterations} iterations\n")  # what device scripts look for
  print(text)


if __name__ == "__main__":
  main()
