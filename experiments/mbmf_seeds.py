"""MB-MF against MF over several seeds: each run of a finished MB directory (a `run`, or a sweep's
program such as SWEEP/programs/baseline) is distilled and fine-tuned with brax's PPO, PPO also runs
from scratch with the same settings, and the seeds are compared.

    python -m mbrl_jax sweep --preset paper --seeds 0 1 2 --out runs/mb
    python experiments/mbmf_seeds.py runs/mb/programs/baseline --runs 0 1 2 --preset paper \
        --timesteps 20000000 --out runs/mbmf

Writes OUT/run<I>/ (the `mbmf` command's directory per run), OUT/summary.md (per seed: the MPC
expert, MB-MF's return at its first PPO evaluation and at the end, MF's, the real steps MF needs to
reach MB-MF's start and their ratio; then `mbmf compare` of the seeds' mean curves) and OUT/mbmf_seeds.png (return against real env steps, log x,
mean with the min-max band over seeds). Finished stages are reused, so the same command continues.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from _script import ScriptParser

from mbrl_jax import cli, mbmf_compare, reporting


def summary(table: dict, command: str) -> str:
  lines = [
    "# MB-MF against MF",
    "",
    f"- command: `{command}`",
    "",
    "| seed | MB best | MB-MF at first PPO eval (real steps) | MB-MF final | MF final | MF steps to MB-MF's start | ratio |",
    "| --- | --- | --- | --- | --- | --- | --- |",
  ]
  for seed, e in table.items():
    reach = e["mf_steps_to_start"]
    ratio = f"{e['ratio']:.1f}" if "ratio" in e else f">= {e['ratio_at_least']:.1f} (MF never reached it)"
    lines.append(
      f"| {seed} | {e['mb_best']:.1f} | {e['mbmf_start']:.1f} ({e['mbmf_start_steps']}) | "
      f"{e['mbmf_final']:.1f} | {e['mf_final']:.1f} | {reach if reach is not None else '-'} | {ratio} |"
    )
  if table:
    mean = lambda k: np.mean([e[k] for e in table.values()])
    lines += [
      "",
      f"- mean over {len(table)} seeds: MB-MF final {mean('mbmf_final'):.1f}, MF final {mean('mf_final'):.1f}",
    ]
  return "\n".join(lines) + "\n"


def main() -> None:
  p = ScriptParser(description=__doc__.split("\n")[0])
  p.add_argument("mb_dir", type=Path, help="a finished MB directory (config.json and checkpoints/)")
  p.add_argument("--runs", type=int, nargs="+", default=[0], help="indices of its runs to use as experts")
  p.add_argument("--out", type=Path, required=True)
  p.add_argument("--preset", default="cpu")
  p.add_argument("--timesteps", type=int, default=None, help="PPO env steps per PPO stage")
  p.add_argument("--extra", nargs="*", default=[], help="more `mbmf` options, e.g. --extra --num-evals 10")
  args = p.parse_args()
  if len(set(args.runs)) != len(args.runs) or min(args.runs) < 0:
    p.error(f"--runs: must be distinct integers >= 0 (got {args.runs})")
  command = " ".join(["python"] + sys.argv)
  rows_by_seed = {}
  for index in args.runs:
    out = args.out / f"run{index}"
    argv = [
      "mbmf",
      str(args.mb_dir),
      "--run-index",
      str(index),
      "--seed",
      str(index),
      "--preset",
      args.preset,
      "--out",
      str(out),
      *args.extra,
    ]
    if args.timesteps is not None:
      argv += ["--timesteps", str(args.timesteps)]
    code = cli.main(argv)
    if code != 0:
      raise SystemExit(code)
    rows_by_seed[index] = reporting.read_metrics_csv(out / "metrics.csv")
    table = mbmf_compare.compare(rows_by_seed)
    curves = mbmf_compare.format_comparison(mbmf_compare.compare_curves(rows_by_seed))  # = `mbmf compare` of the seeds
    (args.out / "summary.md").write_text(summary(table, command) + "\n" + curves + "\n")
    reporting.plot_mbmf_seeds(args.out / "mbmf_seeds.png", rows_by_seed, "MB, MB-MF and MF")
  print((args.out / "summary.md").read_text())


if __name__ == "__main__":
  main()
