"""A sweep over two processes on localhost (jax.distributed, gloo's CPU collectives, one CPU device
each): the same metrics bit for bit as one process of two devices, a lost process named in one
line, a restart of both continuing to the uninterrupted metrics, and a mismatched plan refused
before any step."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from tiny_runs import SMALL_SET

ROOT = Path(__file__).resolve().parents[1]
SWEEP = ["-m", "mbrl_jax", "sweep", "--iterations", "2", "--set", *SMALL_SET]


def _port() -> int:
  with socket.socket() as s:
    s.bind(("localhost", 0))
    return s.getsockname()[1]


def _env(devices: int = 1) -> dict:
  env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT / "tests")}
  env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
  return env


def _start(out: Path, seeds=("0", "1", "2", "3"), other_seeds=None, other_args=()) -> list:
  """Both processes of the sweep (process 1 with `other_seeds` and `other_args` where given)."""
  port = _port()
  procs = []
  for i in (0, 1):
    s = other_seeds if (i == 1 and other_seeds) else seeds
    cmd = [sys.executable, *SWEEP, "--seeds", *s, "--out", str(out), "--distributed", *(other_args if i else ())]
    cmd += ["--coordinator", f"localhost:{port}", "--num-processes", "2", "--process-id", str(i)]
    procs.append(subprocess.Popen(cmd, cwd=ROOT, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
  return procs


def _errors(stderr: str) -> list:
  return [line for line in stderr.splitlines() if line.startswith("mbrl_jax:")]


def _histories(out: Path) -> list:
  """Every run's history at full precision, from the program's newest checkpoint."""
  ckpts = out / "programs" / "baseline" / "checkpoints"
  last = max(int(p.name) for p in ckpts.iterdir() if p.name.isdigit())
  histories = json.loads((ckpts / str(last) / "metrics" / "metrics").read_text())["histories"]
  return [[{k: v for k, v in r.items() if not k.startswith("time_") and k != "wall_s"} for r in h] for h in histories]


def test_a_plan_that_differs_between_processes_is_refused_before_any_step(tmp_path):
  procs = _start(tmp_path / "sw", seeds=("0", "1"), other_seeds=("0", "2"))
  for p in procs:
    _, err = p.communicate(timeout=300)
    assert p.returncode == 2, err[-2000:]
    assert _errors(err) == [
      "mbrl_jax: error: argument --distributed: process 1's sweep plan differs from process 0's: run the same "
      "command (preset, studies, --vary, --seeds, --set) on every process"
    ], err[-2000:]
  assert not (tmp_path / "sw" / "programs").exists()


@pytest.mark.slow  # two more processes tracing a sweep; the test above keeps one refusal in the default suite
def test_a_refusal_on_one_process_ends_the_others_in_one_line(tmp_path):
  """Process 1 alone refuses its arguments (more devices than there are): process 0 does not wait
  for it in a collective but exits too, saying so."""
  procs = _start(tmp_path / "sw", other_args=("--devices", "5"))
  (_, err0), (_, err1) = [p.communicate(timeout=300) for p in procs]
  assert [p.returncode for p in procs] == [2, 2], err0[-2000:] + err1[-2000:]
  assert _errors(err1) == ["mbrl_jax: error: argument --devices: 2 present (got 5)"], err1[-2000:]
  assert _errors(err0) == [
    "mbrl_jax: error: argument --distributed: another process of the job refused the sweep (its own message says why)"
  ], err0[-2000:]


@pytest.fixture(scope="module")
def one_process(tmp_path_factory):
  """The sweep in one process of two devices (the same split of runs over devices)."""
  out = tmp_path_factory.mktemp("one") / "sw"
  proc = subprocess.run(
    [sys.executable, *SWEEP, "--seeds", "0", "1", "2", "3", "--out", str(out)],
    cwd=ROOT, env=_env(devices=2), capture_output=True, text=True, timeout=900,
  )  # fmt: skip
  assert proc.returncode == 0, proc.stderr[-2000:]
  return out


@pytest.mark.slow  # two processes compile every stage, each on one core
def test_two_processes_give_the_metrics_of_one_bit_for_bit(one_process, tmp_path):
  """Through the launcher a user runs (experiments/local_sweep.sh)."""
  out = tmp_path / "sw"
  cmd = ["bash", "experiments/local_sweep.sh", "2", *SWEEP[3:], "--seeds", "0", "1", "2", "3", "--out", str(out)]
  proc = subprocess.run(
    cmd, cwd=ROOT, env={**_env(), "PYTHON": sys.executable}, capture_output=True, text=True, timeout=900
  )
  logs = [tmp_path / f"sw.process_{i}.log" for i in (0, 1)]
  assert proc.returncode == 0, proc.stdout[-2000:] + logs[1].read_text()[-2000:]
  assert "process 1: done" in logs[1].read_text() and (out / "results" / "summary.md").is_file()
  assert _histories(out) == _histories(one_process)


@pytest.mark.slow
def test_a_killed_process_is_named_and_a_restart_of_both_continues_exactly(one_process, tmp_path):
  out = tmp_path / "sw"
  procs = _start(out)
  committed = out / "programs" / "baseline" / "checkpoints" / "1"
  deadline = time.monotonic() + 600
  while not committed.is_dir() and time.monotonic() < deadline and procs[0].poll() is None:
    time.sleep(0.2)
  assert committed.is_dir(), procs[0].communicate()[1][-2000:]
  procs[1].send_signal(signal.SIGKILL)
  _, err = procs[0].communicate(timeout=120)  # not the heartbeat's 100 s and an abort: at its next collective
  procs[1].wait()
  assert procs[0].returncode == 1, err[-2000:]
  assert [line for line in _errors(err)] == [
    "mbrl_jax: error: process 1 of this 2-process job was lost (its connection closed); the committed "
    "checkpoints are intact: run the same command again on every process"
  ], err[-3000:]
  restarted = _start(out)  # the same command on both
  outs = [p.communicate(timeout=900) for p in restarted]
  assert [p.returncode for p in restarted] == [0, 0], [e[-2000:] for _, e in outs]
  assert _histories(out) == _histories(one_process)
