"""MB-MF against MF over several seeds: each run of a finished MB directory (a `run`, or a sweep's
program such as SWEEP/programs/baseline) is distilled and fine-tuned with brax's PPO, PPO also runs
from scratch with the same settings, and the seeds are compared.

    python -m mbrl_jax sweep --preset paper --seeds 0 1 2 --out runs/mb
    python experiments/mbmf_seeds.py runs/mb/programs/baseline --runs 0 1 2 --preset paper \
        --timesteps 20000000 --out runs/mbmf

Writes OUT/run<I>/ (the `mbmf` command's directory per run), OUT/summary.md (per seed: the MPC
expert, MB-MF's return at its first PPO evaluation and at the end, MF's, the real steps MF needs to
reach MB-MF's start and their ratio; then `mbmf compare` of the seeds' mean curves) and
OUT/mbmf_seeds.png (return against real env steps, log x, mean with the min-max band over seeds).
Finished stages are reused, so the same command continues.

With `--time-limit S` (from the script's start), every run distils first (distillation alone reads
MB_DIR), then each run's other stages (ppo, mf) run one at a time. A stage not yet committed starts
only if its expected time fits in what is left: the longest that stage took so far in this call, at
least its `--stage-s` (e.g. `--stage-s distill=60 ppo=300 mf=300`). A stage that does not fit is
left with a "not finished" line and the others are still tried; the script then exits 0 without
OUT/finished, for the next call to go on. A run whose `mbmf` fails (its message says why) does not
stop the others, and one whose distillation failed in that first pass still runs its MF; the
script then exits with the first failure's code.
OUT/finished marks a study whose every stage finished.

Without MB_DIR, each run goes on from the expert that OUT/run<I> recorded (the `mbmf` command given
an MB-MF directory): only once every run's distillation has committed, so that a fresh machine with
the study's state (gpu.sh's mbmf task) need not run the MB sweep again.
"""

from __future__ import annotations

import shlex
import sys
import time
from pathlib import Path

import numpy as np
from _script import ScriptParser

from mbrl_jax import cli, interrupts, mbmf, mbmf_compare, mbmf_dir, reporting


class Budget:
  """What is left of a time limit, and how long each stage is expected to take."""

  def __init__(self, limit_s, floors: dict):
    self.limit_s, self.start, self.expected = limit_s, time.monotonic(), dict(floors)

  def fits(self, stage: str) -> bool:
    return self.expected.get(stage, 0.0) <= self.left()

  def left(self) -> float:
    return self.limit_s - (time.monotonic() - self.start)

  def ran(self, stage: str, seconds: float) -> None:
    self.expected[stage] = max(self.expected.get(stage, 0.0), seconds)


def run_seed(base: list, out: Path, budget: Budget, index: int, failed: int = 0) -> int:
  """Runs one seed's stages (cli `mbmf` argv `base`) within `budget`: 0 when all are done, -1 where
  some are left, else the exit code of the `mbmf` that failed (`failed`: its distillation's, in
  distill_first this call, which is not tried again).

  A stage that does not fit is left for the next call and the later ones are still tried (MF
  does not need MB-MF's stages), so one device call fills its time."""
  assert not failed or budget.limit_s is not None, "a failed distillation comes from distill_first's pass"
  if budget.limit_s is not None:  # one stage at a time, each only where it fits
    for stage in mbmf.STAGES:
      done = mbmf_dir.committed_stages(out)
      if stage in done or (failed and stage == "distill"):
        continue
      if stage == "ppo" and "distill" not in done:
        why = f", which failed (exit {failed})" if failed else ""
        print(f"not finished: run {index}'s ppo stage waits for its distill stage{why}")
        continue
      if not budget.fits(stage):
        expected, left = budget.expected.get(stage, 0.0), budget.left()
        print(f"not finished: run {index}'s {stage} stage may take {expected:.0f} s, {left:.0f} s are left")
        continue
      began = time.monotonic()
      code = cli.main(base + ["--stages", stage])
      if code != 0:
        return code
      budget.ran(stage, time.monotonic() - began)
    if failed:
      return failed
    if len(mbmf_dir.committed_stages(out)) < len(mbmf.STAGES):
      return -1
  # Every stage, reused where they ran before: `mbmf` checks once more that OUT holds this config's
  # stages of this expert, and writes the run's metrics.csv.
  return cli.main(base)


def mbmf_argv(args, index: int) -> list:
  """The `mbmf` command line of run `index` (its expert: the MB directory's run, else the one that
  OUT/run<I> recorded)."""
  out = args.out / f"run{index}"
  expert = str(args.mb_dir) if args.mb_dir is not None else str(out)
  base = ["mbmf", expert, "--run-index", str(index), "--seed", str(index), "--preset", args.preset]
  base += ["--out", str(out), *shlex.split(args.extra)]
  return base + (["--timesteps", str(args.timesteps)] if args.timesteps is not None else [])


def distill_first(args, budget: Budget) -> dict:
  """Distils every run that has not, where it fits, before any run's later stages: distillation
  alone reads the MB directory, so once every run has distilled a fresh machine goes on without
  running the MB sweep again (gpu.sh's mbmf task). Returns {run: exit code} of those that failed
  (run_seed's pass reports a distillation left for want of time)."""
  failed = {}
  for index in args.runs:
    if "distill" in mbmf_dir.committed_stages(args.out / f"run{index}") or not budget.fits("distill"):
      continue
    began = time.monotonic()
    code = cli.main(mbmf_argv(args, index) + ["--stages", "distill"])
    if code == interrupts.EXIT_CODE:
      raise SystemExit(code)
    if code:
      failed[index] = code
    else:
      budget.ran("distill", time.monotonic() - began)
  return failed


def stage_floors(items: list) -> dict:
  """{stage: seconds} of `--stage-s STAGE=S ...` (ValueError naming the bad item)."""
  floors = {}
  for item in items:
    name, _, value = item.partition("=")
    if name not in mbmf.STAGES or not value:
      raise ValueError(f"{item!r} is not STAGE=SECONDS with STAGE one of {', '.join(mbmf.STAGES)}")
    floors[name] = float(value)
    if floors[name] < 0:
      raise ValueError(f"{item!r}: seconds must be >= 0")
  return floors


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
  mb_help = "a finished MB directory (config.json and checkpoints/); optional once every run has distilled"
  p.add_argument("mb_dir", type=Path, nargs="?", help=mb_help)
  p.add_argument("--runs", type=int, nargs="+", default=[0], help="indices of its runs to use as experts")
  p.add_argument("--out", type=Path, required=True)
  p.add_argument("--preset", default="cpu")
  p.add_argument("--timesteps", type=int, default=None, help="PPO env steps per PPO stage")
  # One string: argparse would read `--extra --num-evals 10` as options of this script.
  p.add_argument("--extra", default="", help='more `mbmf` options in one string, e.g. --extra="--num-evals 10"')
  p.add_argument(
    "--time-limit", type=float, default=None, metavar="S", help="leave a stage that would not fit for the next call"
  )
  p.add_argument("--stage-s", nargs="+", default=[], metavar="STAGE=S", help="with --time-limit: a stage's least time")
  undistilled = "print the runs not yet distilled and exit 1 if any, 0 if none (gpu.sh: is the MB sweep needed?)"
  p.add_argument("--undistilled", action="store_true", help=undistilled)
  args = p.parse_args()
  if len(set(args.runs)) != len(args.runs) or min(args.runs) < 0:
    p.error(f"--runs: must be distinct integers >= 0 (got {args.runs})")
  if args.time_limit is not None and args.time_limit <= 0:
    p.error(f"--time-limit: must be > 0 (got {args.time_limit})")
  try:
    budget = Budget(args.time_limit, stage_floors(args.stage_s))
  except ValueError as e:
    p.error(f"--stage-s: {e}")
  waiting = [i for i in args.runs if "distill" not in mbmf_dir.committed_stages(args.out / f"run{i}")]
  if args.undistilled:
    print(" ".join(map(str, waiting)))
    raise SystemExit(1 if waiting else 0)
  if args.mb_dir is None and waiting:
    p.error(f"mb_dir: needed until every run has distilled (runs {waiting} have not, in {args.out})")
  command = " ".join(["python"] + sys.argv)
  args.out.mkdir(parents=True, exist_ok=True)
  (args.out / "finished").unlink(missing_ok=True)
  rows_by_seed, complete, failed = {}, True, 0
  distilled = distill_first(args, budget) if args.mb_dir is not None and budget.limit_s is not None else {}
  for index in args.runs:
    out = args.out / f"run{index}"
    code = run_seed(mbmf_argv(args, index), out, budget, index, distilled.get(index, 0))
    if code == interrupts.EXIT_CODE:  # a signal (Ctrl-C, the device's time limit) stops the study
      raise SystemExit(code)
    if code > 0:  # mbmf said why; the other runs still go on, so that one call fills its time
      print(f"not finished: run {index}'s mbmf exited {code}")
      failed = failed or code
    if code != 0:
      complete = False
      continue
    rows_by_seed[index] = reporting.read_metrics_csv(out / "metrics.csv")
    table = mbmf_compare.compare(rows_by_seed)
    curves = mbmf_compare.format_comparison(mbmf_compare.compare_curves(rows_by_seed))  # = `mbmf compare` of the seeds
    (args.out / "summary.md").write_text(summary(table, command) + "\n" + curves + "\n")
    reporting.plot_mbmf_seeds(args.out / "mbmf_seeds.png", rows_by_seed, "MB, MB-MF and MF")
  if complete:
    (args.out / "finished").touch()
    print((args.out / "summary.md").read_text())
  if failed:
    raise SystemExit(failed)


if __name__ == "__main__":
  main()
