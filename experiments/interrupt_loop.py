"""Sends SIGINT to `python -m mbrl_jax run` while D_RAND runs and the iteration's programs compile
(cold compilation cache), N times, and counts the exits: every one must be 130 with the resume
advice (docs/RELIABILITY.md). Usage: python experiments/interrupt_loop.py [N] [--delay S]."""

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ARGS = [
  "--iterations",
  "2",
  "--episode-length",
  "40",
  "--candidates",
  "16",
  "--predict-dtype",
  "float32",
  "--horizon",
  "3",
  "--hidden",
  "16,16",
  "--no-render",
]


def once(out: Path, delay: float) -> tuple:
  env = dict(os.environ, MBRL_JAX_CACHE="", PYTHONUNBUFFERED="1")
  proc = subprocess.Popen(
    [sys.executable, "-m", "mbrl_jax", "run", "halfcheetah", *ARGS, "--out", str(out)],
    cwd=ROOT,
    env=env,
    text=True,
    stdout=subprocess.PIPE,
    stderr=subprocess.PIPE,
    start_new_session=True,
  )  # SIGINT not ignored as in a shell's background job
  for line in proc.stdout:
    if line.startswith("collecting D_RAND"):
      time.sleep(delay)
      proc.send_signal(signal.SIGINT)
      break
  _, err = proc.communicate(timeout=600)
  return proc.returncode, err


def main() -> int:
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("n", type=int, nargs="?", default=20)
  parser.add_argument("--delay", type=float, default=0.0, help="seconds after the D_RAND line")
  args = parser.parse_args()
  good = 0
  with tempfile.TemporaryDirectory() as tmp:
    for i in range(args.n):
      code, err = once(Path(tmp) / str(i), args.delay)
      ok = code == 130 and "interrupted; " in err
      good += ok
      print(f"{i + 1:3d}: exit {code} {'ok' if ok else 'LOST: ' + err[-400:]}", flush=True)
  print(f"{good}/{args.n} interrupts ended with exit 130 and the advice")
  return 0 if good == args.n else 1


if __name__ == "__main__":
  sys.exit(main())
