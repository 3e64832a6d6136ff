"""What compiling the iteration's programs during D_RAND saves: a preset's first iteration, with and without.

    python experiments/compile_ahead.py --preset cpu --repeats 2

Each run is the preset cut to one iteration in a fresh process-level state (no persistent
compilation cache), alternating with (`on`) and without (`off`) `runner.run(compile_ahead=...)`; prints the
whole time, the D_RAND stage and the first iteration, and the first iteration's return (equal in
both modes: compiling ahead changes no result).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def one(mode: str, preset: str) -> None:
  from mbrl_jax import configs, runner

  cfg = configs.replace(configs.get_preset(preset), iterations=1)
  start = time.perf_counter()
  with tempfile.TemporaryDirectory() as d:
    [h] = runner.run([cfg], Path(d) / "run", compile_ahead=mode == "on")
  print(
    f"{mode:3s} whole {time.perf_counter() - start:6.1f} s  D_RAND {h[0]['time_random_s']:5.1f} s  "
    f"iteration 1 {h[1]['time_iteration_s']:5.1f} s  return {h[1]['return_mean']:.2f}",
    flush=True,
  )


def main():
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("--preset", default="cpu")
  p.add_argument("--repeats", type=int, default=2)
  p.add_argument("--mode", choices=("on", "off"), help=argparse.SUPPRESS)  # one measurement per process
  args = p.parse_args()
  if args.mode:
    return one(args.mode, args.preset)
  for _ in range(args.repeats):
    for mode in ("on", "off"):
      subprocess.run([sys.executable, __file__, "--preset", args.preset, "--mode", mode], check=True)


if __name__ == "__main__":
  main()
