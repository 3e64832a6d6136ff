"""Signals: Ctrl-C and SIGTERM at each stage (in process, the real handler and safe points) and in
a real process, a start killed before its first checkpoint, an interrupt a library re-raised, and
the same metrics from a cold and a warm compilation cache. docs/RELIABILITY.md has the table."""

import os
import shutil
import signal
import subprocess
import sys

import pytest
from faults_common import ROOT, T, _metrics, _run, finished_run

from mbrl_jax import cli, rundir, runner
from mbrl_jax.checkpoint import Checkpointer


@pytest.fixture(scope="module")
def finished(small_trained):
  return finished_run(small_trained)


# --- signals ----------------------------------------------------------------------------------------


def _start(out, *extra):
  code = (
    "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "from mbrl_jax.cli import main; sys.exit(main(sys.argv[1:], exiting=True))"
  )
  env = dict(os.environ, MBRL_JAX_CACHE=str(ROOT / ".jax_cache"), PYTHONUNBUFFERED="1")
  return subprocess.Popen(
    [sys.executable, "-c", code, "run", "halfcheetah", "--out", str(out), *T, *extra],
    cwd=ROOT,
    env=env,
    text=True,
    stdout=subprocess.PIPE,
    stderr=subprocess.PIPE,
  )


# A process of its own traces every program again (~50 s with the cache warm on the 2-core CPU), so
# these run under `make test-slow`; by default the real handler takes Ctrl-C in process at each stage
# (test_ctrl_c_at_each_stage_...).
@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGTERM then SIGINT", "SIGKILL"])
def test_a_signal_after_a_checkpoint_then_resume_gives_the_uninterrupted_metrics(finished, tmp_path, sig):
  """A real process signalled right after D_RAND's checkpoint committed, while the iteration's
  programs compile on background threads (where a lost Ctrl-C once let a run exit 0)."""
  _, expected = finished
  out = tmp_path / "sig"
  proc = _start(out)
  for line in proc.stdout:
    if "[iter 0/2]" in line:  # D_RAND's checkpoint has committed
      if sig == "SIGKILL":
        proc.kill()
      else:
        proc.send_signal(signal.SIGTERM)
        proc.send_signal(signal.SIGINT)  # a second signal: quits at once, the committed checkpoints intact
      break
  _, err = proc.communicate(timeout=300)
  if sig == "SIGKILL":
    assert proc.returncode == -signal.SIGKILL
  else:
    assert proc.returncode == 130, err[-2000:]  # an interrupted command never exits 0
    assert f"continue with --resume --out {out}" in err
  rows = _metrics(out)  # whole (a temporary file is renamed over it) and only committed iterations
  assert 1 <= len(rows) <= 3 and rows == expected[: len(rows)]
  if sig != "SIGKILL":
    return  # resuming after a handled signal: test_ctrl_c_at_each_stage_... (the same committed state)
  assert cli.main(["run", "halfcheetah", "--resume", "--out", str(out), "--no-render"]) == 0
  assert not list(out.glob(".*.tmp"))  # a temporary file of the killed process is cleared
  assert _metrics(out) == expected


def test_an_interrupt_a_library_rewrapped_is_still_an_interrupt(tmp_path, capsys, monkeypatch):
  """A KeyboardInterrupt that a library turned into its own error (jaxlib's cache did, seen in CI)
  still ends as an interrupt (exit 130), not an internal error."""

  def interrupted_inside_jax(*a, **k):
    try:
      raise KeyboardInterrupt
    except KeyboardInterrupt:
      raise ValueError("Cache keys should be comparable using __eq__. The error was: ")

  monkeypatch.setattr(runner, "run", interrupted_inside_jax)
  assert _run(tmp_path / "int") == 130
  assert "interrupted; nothing was committed" in capsys.readouterr().err


# --- Ctrl-C at each stage, in process: the real handler, the real safe points ------------------------


def _signal_self():
  os.kill(os.getpid(), signal.SIGINT)


def _interrupt_at(monkeypatch, where):
  """Sends SIGINT to this process at `where`: while a stage's program runs (it was dispatched and
  has not been waited for), while a checkpoint is being written, or while compile-ahead is waited for."""
  if where in ("D_RAND", "training", "MPC episode"):
    names = {"D_RAND": "collecting D_RAND", "training": "model training", "MPC episode": "MPC episodes"}
    real = runner._timed

    def timed(fn, *args):
      if names[where] in runner_stage[0]:
        out = fn(*args)  # dispatched, running
        _signal_self()
        return real(lambda *_: out)
      return real(fn, *args)

    monkeypatch.setattr(runner, "_timed", timed)
  elif where == "before D_RAND":
    real_ahead = runner._compile_ahead

    def ahead(*a, **k):
      _signal_self()
      return real_ahead(*a, **k)

    monkeypatch.setattr(runner, "_compile_ahead", ahead)
  elif where == "checkpoint write":
    real_save = Checkpointer.save

    def save(self, step, *a, **k):
      out = real_save(self, step, *a, **k)  # Orbax's write is under way
      if step == 1:
        _signal_self()
      return out

    monkeypatch.setattr(Checkpointer, "save", save)
  elif where == "compile-ahead":
    from mbrl_jax import interrupts

    real_wait = interrupts.Watch.wait

    def wait(self, future, *a, **k):
      _signal_self()
      return real_wait(self, future, *a, **k)

    monkeypatch.setattr(interrupts.Watch, "wait", wait)
  from mbrl_jax import interrupts

  runner_stage = [""]
  real_at = interrupts.Watch.at

  def at(self, stage):
    real_at(self, stage)
    runner_stage[0] = stage

  monkeypatch.setattr(interrupts.Watch, "at", at)


@pytest.mark.parametrize(
  "where,committed",
  [
    # the default suite keeps one point of each kind: nothing committed, a stage's program, a write
    ("before D_RAND", []),
    pytest.param("D_RAND", [0], marks=pytest.mark.slow),
    pytest.param("compile-ahead", [0], marks=pytest.mark.slow),
    pytest.param("training", [0], marks=pytest.mark.slow),
    ("MPC episode", [0]),
    ("checkpoint write", [0, 1]),
  ],
)
def test_ctrl_c_at_each_stage_exits_130_and_the_advice_resumes_exactly(
  finished, tmp_path, capsys, monkeypatch, where, committed
):
  """The stage that was running finishes, the run stops at the next safe point (a checkpoint being
  written commits first), exits 130 and prints advice that, followed as printed, gives the
  uninterrupted run's metrics. Nothing committed: the directory is removed and the same command
  starts over."""
  import time

  _, expected = finished
  out = tmp_path / "r"
  with monkeypatch.context() as m:
    _interrupt_at(m, where)
    start = time.perf_counter()
    assert _run(out) == 130
    assert time.perf_counter() - start < 120  # prompt: no wait on a stuck write
  err = capsys.readouterr().err
  assert rundir.committed_steps(out / "checkpoints") == committed, err
  if committed:
    assert f"interrupted; continue with --resume --out {out}" in err
    assert len(_metrics(out)) == len(committed)  # metrics.csv holds every committed iteration
    assert cli.main(["run", "halfcheetah", "--resume", "--out", str(out), "--no-render"]) == 0
  else:
    assert "nothing was committed and" in err and not out.exists()
    assert _run(out) == 0  # "run the command again"
  assert _metrics(out) == expected


def test_a_start_killed_before_its_first_checkpoint_is_no_dead_end(finished, tmp_path, capsys):
  """What a SIGKILL in the first seconds leaves (config.json, an empty checkpoints/, .lock) is
  accepted by the same command, which starts over; another config there is refused."""
  _, expected = finished
  out = tmp_path / "k"
  (out / "checkpoints" / "0.orbax-checkpoint-tmp-1").mkdir(parents=True)
  (out / rundir.LOCK_NAME).write_text("12345\n")
  assert _run(out, "--seed", "3") == 0 and (out / "config.json").is_file()
  other = tmp_path / "k2"
  (other / "checkpoints").mkdir(parents=True)
  shutil.copy(out / "config.json", other / "config.json")
  capsys.readouterr()
  assert _run(other) == 2  # seed 0 here, seed 3 there
  assert "another run's config.json" in capsys.readouterr().err
  (other / "config.json").unlink()
  assert _run(other) == 0 and _metrics(other) == expected


@pytest.mark.slow  # a process compiling everything (40 s); the presets' float32 is what makes runs repeat
def test_a_seed_gives_the_same_metrics_with_a_cold_and_a_warm_compilation_cache(finished, tmp_path):
  """A process compiling everything into an empty cache ends with the metrics of this process's run,
  whose programs came from the suite's cache or its own compile-ahead threads: metrics.csv equal,
  wall times aside (a cold- and a warm-cache process: the slow test below)."""
  _, expected = finished
  cache = tmp_path / "cache"
  env = dict(os.environ, MBRL_JAX_CACHE=str(cache), PYTHONUNBUFFERED="1")
  done = subprocess.run(
    [sys.executable, "-m", "mbrl_jax", "run", "halfcheetah", "--out", str(tmp_path / "cold"), *T],
    cwd=ROOT,
    env=env,
    capture_output=True,
    text=True,
    timeout=600,
  )
  assert done.returncode == 0, done.stderr[-2000:]
  assert any(cache.iterdir())  # it compiled into the empty cache
  assert _metrics(tmp_path / "cold") == expected


@pytest.mark.slow  # two fresh processes, one compiling everything
def test_a_cold_and_a_warm_cache_process_give_the_same_metrics(finished, tmp_path):
  _, expected = finished
  cache = tmp_path / "cache"
  for name in ("cold", "warm"):
    env = dict(os.environ, MBRL_JAX_CACHE=str(cache), PYTHONUNBUFFERED="1")
    done = subprocess.run(
      [sys.executable, "-m", "mbrl_jax", "run", "halfcheetah", "--out", str(tmp_path / name), *T],
      cwd=ROOT,
      env=env,
      capture_output=True,
      text=True,
      timeout=600,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert _metrics(tmp_path / name) == expected, name
