"""What tests/test_faults.py and tests/test_signals.py share: the tiny run's options and helpers."""

import csv
import shutil
from pathlib import Path

from mbrl_jax import cli, rundir

ROOT = Path(__file__).resolve().parents[1]
T = [
  "--iterations",
  "2",
  "--horizon",
  "3",
  "--candidates",
  "32",
  "--episode-length",
  "50",
  "--random-episodes",
  "2",
  "--mpc-episodes",
  "1",
  "--epochs",
  "2",
  "--hidden",
  "16,16",
  "--predict-dtype",
  "float32",
  "--no-render",
]


def _run(out, *extra):
  return cli.main(["run", "halfcheetah", "--out", str(out), *T, *extra])


def _metrics(out):
  with open(out / "metrics.csv") as f:
    return [{k: v for k, v in r.items() if not k.startswith("time") and k != "wall_s"} for r in csv.DictReader(f)]


def finished_run(small_trained):
  """The session's finished tiny run (2 iterations, the config T gives): its directory and metrics."""
  out, _, _ = small_trained
  return out, _metrics(out)


def _copy(src, dst):
  shutil.copytree(src, dst)
  (dst / rundir.LOCK_NAME).unlink(missing_ok=True)
  return dst
