"""The benchmark script runs end to end at a tiny size (timings are recorded, never asserted)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


# Every test here is slow: each section compiles programs of its own (benchmarks are tools; the
# library code they time is tested in the default suite).


@pytest.mark.slow
def test_bench_runs_at_tiny_size():
  proc = subprocess.run(
    [sys.executable, "experiments/bench.py", "--tiny"], cwd=ROOT, capture_output=True, text=True, timeout=600
  )
  assert proc.returncode == 0, proc.stderr[-2000:]
  for what in (
    "plan() K=16 H=3",
    "MPC episode B=1",
    "MJX random steps",
    "model training",
    "bfloat16 predictions",
    "same sequence chosen",
  ):
    assert what in proc.stdout
  assert "| what | result | notes |" in proc.stdout


@pytest.mark.slow
def test_bench_cem_rows_run_at_tiny_size():
  proc = subprocess.run(
    [sys.executable, "experiments/bench.py", "--tiny", "--only", "cem"],
    cwd=ROOT,
    capture_output=True,
    text=True,
    timeout=600,
  )
  assert proc.returncode == 0, proc.stderr[-2000:]
  assert proc.stdout.count("CEM action (tiny)") == 2 and "float32" in proc.stdout and "bfloat16" in proc.stdout


@pytest.mark.slow
def test_mpc_profile_runs_at_tiny_size():
  proc = subprocess.run(
    [
      sys.executable,
      "experiments/profile_mpc.py",
      "--only",
      "plan",
      "--candidates",
      "8",
      "--horizon",
      "2",
      "--steps",
      "3",
      "--hidden",
      "8",
      "--repeats",
      "1",
      "--batches",
      "1",
      "2",
      "--predict-dtype",
      "bfloat16",
    ],
    cwd=ROOT,
    capture_output=True,
    text=True,
    timeout=300,
  )
  assert proc.returncode == 0, proc.stderr[-2000:]
  lines = [l for l in proc.stdout.splitlines() if l.startswith("plan ")]
  assert len(lines) == 2 and "ms/step" in lines[0] and "ls=8" in lines[0] and "bfloat16" in lines[0]


@pytest.mark.slow  # ~30 s of compiling two MJX programs for a smoke test; make test-slow runs it
def test_solver_fidelity_runs_at_tiny_size():
  proc = subprocess.run(
    [
      sys.executable,
      "experiments/solver_fidelity.py",
      "--episodes",
      "2",
      "--steps",
      "12",
      "--snapshots",
      "2",
      "--horizon",
      "3",
      "--variants",
      "reference",
    ],
    cwd=ROOT,
    capture_output=True,
    text=True,
    timeout=300,
  )
  assert proc.returncode == 0, proc.stderr[-2000:]
  rows = [l for l in proc.stdout.splitlines() if l.startswith("| reference")]
  assert "4 start states" in proc.stdout and len(rows) == 1  # the reference against itself: no gap
  assert rows[0].split("|")[2].strip() == "0.0000"


@pytest.mark.slow  # compiles two MJX programs; make test-slow runs it
def test_solver_trace_counts_and_times_variants():
  proc = subprocess.run(
    [
      sys.executable,
      "experiments/trace_mjx.py",
      "--batch",
      "2",
      "--steps",
      "3",
      "--repeats",
      "1",
      "--variants",
      "ls=4,tol=1e-5",
    ],
    cwd=ROOT,
    capture_output=True,
    text=True,
    timeout=300,
  )
  assert proc.returncode == 0, proc.stderr[-2000:]
  assert "ls=4,tol=1e-5" in proc.stdout and "ms/step" in proc.stdout
  proc = subprocess.run(
    [sys.executable, "experiments/trace_mjx.py", "--count", "--batch", "2", "--steps", "3", "--variants", "default"],
    cwd=ROOT,
    capture_output=True,
    text=True,
    timeout=300,
  )
  assert proc.returncode == 0, proc.stderr[-2000:]
  assert "Newton iterations per substep" in proc.stdout and "line-search steps" in proc.stdout
