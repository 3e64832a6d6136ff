"""The same packed sweep on 1, 2, 4, 8 devices of one host: wall time and scaling efficiency.

    python experiments/scaling.py --gpus 1 2 --out runs/scaling -- --preset paper --studies horizon \
        --seeds 0 1 2 3 4 5 6 7 --iterations 5

Everything after `--` is the sweep's arguments (without --out / --devices). For each N, the sweep runs
in its own process (`python -m mbrl_jax sweep ... --devices N --out OUT/gpusN`) through the same
`jax.sharding` path (a Mesh over the first N devices, the run axis sharded), timed whole. With
--weak the seeds are repeated N times (N x the runs on N devices). Writes OUT/scaling.md: per N the
wall time (whole, and per iteration summed over the programs), strong-scaling efficiency
T(1) / (N T(N)) or, with --weak, T(1) / T(N), and the largest difference of any run's per-iteration
return from the 1-device sweep's (GPU reductions are not bit-reproducible, so not always 0).
A finished N is not rerun (the same command continues).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from _script import ScriptParser

from mbrl_jax import reporting


def _histories(out: Path) -> dict:
  plan = json.loads((out / "sweep.json").read_text())
  got = {}
  for r in plan["runs"]:
    f = out / "runs" / r["variant"] / f"metrics_seed{r['seed']}.csv"
    if f.is_file():
      got[(r["variant"], r["seed"])] = reporting.read_metrics_csv(f)
  return got


def _iteration_s(h: dict, out: Path) -> float:
  """Sum over programs of the mean time per iteration (iterations 2..)."""
  plan = json.loads((out / "sweep.json").read_text())
  total = 0.0
  for program in plan["programs"]:
    r = plan["runs"][program["runs"][0]]
    rows = h.get((r["variant"], r["seed"]), [])[2:]
    total += sum(x["time_iteration_s"] for x in rows) / max(len(rows), 1)
  return total


def main() -> None:
  argv = sys.argv[1:]
  sweep_args = argv[argv.index("--") + 1 :] if "--" in argv else []
  p = ScriptParser(description=__doc__.split("\n")[0])
  p.add_argument("--gpus", type=int, nargs="+", default=[1, 2])
  p.add_argument("--out", type=Path, required=True)
  p.add_argument("--weak", action="store_true", help="N x the seeds on N devices (weak scaling)")
  args = p.parse_args(argv[: argv.index("--")] if "--" in argv else argv)
  if any(n < 1 for n in args.gpus) or 1 not in args.gpus:
    p.error(f"--gpus: must include 1 (the baseline) and be >= 1 (got {args.gpus})")
  if any(a in ("--out", "--devices") for a in sweep_args):
    p.error("the sweep arguments after -- must not set --out or --devices")
  args.out.mkdir(parents=True, exist_ok=True)
  results = {}
  for n in sorted(args.gpus):
    out = args.out / f"gpus{n}"
    extra = list(sweep_args)
    if args.weak and "--seeds" in extra:
      i = extra.index("--seeds") + 1
      j = next((k for k in range(i, len(extra)) if extra[k].startswith("--")), len(extra))
      seeds = [int(s) for s in extra[i:j]]
      extra[i:j] = [str(s + 1000 * rep) for rep in range(n) for s in seeds]
    timing = out / "wall_s.json"
    if not timing.is_file():
      start = time.perf_counter()
      code = subprocess.call(
        [sys.executable, "-m", "mbrl_jax", "sweep", *extra, "--devices", str(n), "--out", str(out)]
      )
      if code != 0 or not (out / "finished").is_file():
        raise SystemExit(f"scaling.py: the {n}-device sweep did not finish (exit {code}); run the same command again")
      timing.write_text(json.dumps({"wall_s": time.perf_counter() - start}))
    h = _histories(out)
    results[n] = {"wall_s": json.loads(timing.read_text())["wall_s"], "iteration_s": _iteration_s(h, out), "h": h}
  base = results[1]
  lines = [
    "# Sweep scaling over devices",
    "",
    f"- sweep: `python -m mbrl_jax sweep {' '.join(sweep_args)}`",
    f"- {'weak (N x the runs)' if args.weak else 'strong (the same runs)'} scaling",
    "",
    "| devices | runs | wall s (whole) | s per iteration (all programs) | efficiency | max return diff vs 1 device |",
    "| --- | --- | --- | --- | --- | --- |",
  ]
  for n, r in results.items():
    eff = base["iteration_s"] / r["iteration_s"] if args.weak else base["iteration_s"] / (n * r["iteration_s"])
    diffs = [
      abs(a["return_mean"] - b["return_mean"])
      for k, hb in base["h"].items()
      if k in r["h"]
      for a, b in zip(r["h"][k], hb)
    ]
    lines.append(
      f"| {n} | {len(r['h'])} | {r['wall_s']:.1f} | {r['iteration_s']:.2f} | {eff:.0%} | "
      f"{max(diffs) if diffs else float('nan'):.3g} |"
    )
  (args.out / "scaling.md").write_text("\n".join(lines) + "\n")
  print((args.out / "scaling.md").read_text())


if __name__ == "__main__":
  main()
