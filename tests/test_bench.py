"""The benchmark script runs end to end at a tiny size (timings are recorded, never asserted)."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_bench_runs_at_tiny_size():
  proc = subprocess.run([sys.executable, "experiments/bench.py", "--tiny"], cwd=ROOT, capture_output=True,
                        text=True, timeout=600)
  assert proc.returncode == 0, proc.stderr[-2000:]
  for what in ("plan() K=16 H=3", "MPC episode B=1", "MJX random steps", "model training"):
    assert what in proc.stdout
  assert "| what | result | notes |" in proc.stdout
