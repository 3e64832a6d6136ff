"""experiments/gpu.sh, the GPU entry point, runs its sweep and clone tasks on the CPU as on a device:
results in $OUT (at most 8 files), the sweep left resumable, the clone's directory packed with its
labels, the controllers' rows in one CSV; an unknown task and a clone without its run are refused."""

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


def _env(out: Path, **more) -> dict:
  path = f"{Path(sys.executable).parent}:{os.environ['PATH']}"  # the script's `python` is this one
  return dict(os.environ, OUT=str(out), MBRL_JAX_CACHE=str(ROOT / ".jax_cache"), PATH=path, **more)


def test_gpu_sh_refuses_an_unknown_task_and_a_clone_without_its_run(tmp_path):
  for argv, says in (
    (["nope"], "unknown task"),
    (["clone"], "RUN=an MB run directory"),
    (["controllers"], "RUN=an MB run directory"),
  ):
    bad = subprocess.run(
      ["bash", "experiments/gpu.sh", *argv], cwd=ROOT, env=_env(tmp_path), capture_output=True, text=True
    )
    assert bad.returncode == 2 and says in bad.stderr, bad.stderr


@pytest.mark.slow  # a distillation in a fresh process
def test_gpu_sh_clone_task_packs_the_distillation_and_its_labels(full_run, tmp_path):
  import tarfile

  out = tmp_path / "out"
  out.mkdir()
  tag = f"test-{os.getpid()}"
  env = _env(out, RUN=str(full_run[0]), TAG=tag, LIMIT="300")
  small = ["distill.dagger_rounds=1", "distill.dagger_episodes=1", "distill.epochs=2", "distill.last_iterations=1"]
  cmd = ["bash", "experiments/gpu.sh", "clone", "--eval-episodes", "2", "--set", *small]
  done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
  assert done.returncode == 0, done.stderr[-2000:]
  assert sorted(p.name for p in out.iterdir()) == [f"clone-{tag}.tgz", f"clone-{tag}_log.txt"]
  with tarfile.open(out / f"clone-{tag}.tgz") as t:
    names = t.getnames()
  assert f"mbrl-clone-{tag}/labels/round1.npz" in names and f"mbrl-clone-{tag}/distill/0/commit_success.txt" in names
  log = (out / f"clone-{tag}_log.txt").read_text()
  assert "[distill 1/1]" in log and f"clone {tag}: finished" in log
  subprocess.run(["rm", "-rf", f"/tmp/mbrl-clone-{tag}"])


@pytest.mark.slow  # planners as controllers in a fresh process
def test_gpu_sh_controllers_task_writes_a_row_per_planner(full_run, tmp_path):
  import csv

  out = tmp_path / "out"
  out.mkdir()
  tag = f"test-{os.getpid()}"
  env = _env(out, RUN=str(full_run[0]), TAG=tag, LIMIT="300")
  cmd = ["bash", "experiments/gpu.sh", "controllers", "--expert-candidates", "4", "8", "--eval-episodes", "2"]
  done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
  assert done.returncode == 0, done.stderr[-2000:]
  assert sorted(p.name for p in out.iterdir()) == [f"controllers-{tag}.csv", f"controllers-{tag}_log.txt"]
  with open(out / f"controllers-{tag}.csv") as f:
    rows = list(csv.DictReader(f))
  assert [(r["start"], r["candidates"], r["eval_episodes"]) for r in rows] == [("cold", "4", "2"), ("cold", "8", "2")]
  assert "4 candidates per round" in (out / f"controllers-{tag}_log.txt").read_text()
  subprocess.run(["rm", "-rf", f"/tmp/mbrl-controllers-{tag}"])
