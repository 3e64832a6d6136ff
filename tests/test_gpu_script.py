"""experiments/gpu.sh, the GPU entry point, runs its sweep task on the CPU as on a device: results
in $OUT (at most 8 files), the sweep left resumable; an unknown task is refused."""

import os
import subprocess
import sys
from pathlib import Path

import pytest
from tiny_runs import SMALL_SET

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # a sweep in a fresh process
def test_gpu_sh_sweep_task_writes_at_most_8_files_and_finishes(tmp_path):
  out = tmp_path / "out"
  out.mkdir()
  path = f"{Path(sys.executable).parent}:{os.environ['PATH']}"  # the script's `python` is this one
  env = dict(os.environ, OUT=str(out), LIMIT="300", MBRL_JAX_CACHE=str(ROOT / ".jax_cache"), PATH=path)
  tag = f"test-{os.getpid()}"
  cmd = ["bash", "experiments/gpu.sh", "sweep", tag, "--seeds", "0", "--iterations", "2", "--set", *SMALL_SET]
  done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
  assert done.returncode == 0, done.stderr[-2000:]
  assert f"sweep {tag}: finished" in done.stdout, done.stdout[-2000:]
  files = sorted(p.name for p in out.iterdir())
  assert 1 <= len(files) <= 8 and "summary.md" in files and f"{tag}_log.txt" in files, files
  subprocess.run(["rm", "-rf", f"/tmp/mbrl-{tag}"])
  bad = subprocess.run(["bash", "experiments/gpu.sh", "nope"], cwd=ROOT, env=env, capture_output=True, text=True)
  assert bad.returncode == 2 and "unknown task" in bad.stderr
