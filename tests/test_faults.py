"""Fault injection: bad inputs, concurrent owners, damaged checkpoints, full and read-only disks,
memory, MB-MF's checks (signals: tests/test_signals.py).

Every case ends with exact resume or a clean refusal (one line, the documented exit code, nothing
written); docs/RELIABILITY.md is the table of what is tried here and what happens.
"""

import contextlib
import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from faults_common import ROOT, T, _copy, _metrics, _run, finished_run
from tiny_runs import SMALL_SET, captured_logs

from mbrl_jax import cli, configs, rundir, runner
from mbrl_jax.checkpoint import Checkpointer


@pytest.fixture(scope="module")
def finished(small_trained):
  return finished_run(small_trained)


# --- bad inputs: exit 2, one line on stderr, nothing written --------------------------------------


def _bad_config_dir(tmp, text):
  d = tmp / "given"
  (d / "checkpoints").mkdir(parents=True)
  (d / "config.json").write_text(text)
  return d


BAD_RUN = [
  (["--candidates", "0"], "--candidates"),
  (["--candidates", "-3"], "--candidates"),
  (["--horizon", "0"], "--horizon"),
  (["--horizon", "ten"], "--horizon"),
  (["--iterations", "1.5"], "--iterations"),
  (["--iterations", "0"], "--iterations"),
  (["--iterations", "1000000000000"], "--iterations"),
  (["--episode-length", "x"], "--episode-length"),
  (["--episode-length", "3"], "--episode-length"),
  (["--lr", "nan"], "--lr"),
  (["--lr", "0"], "--lr"),
  (["--rl-fraction", "2"], "--rl-fraction"),
  (["--hidden", "500,,5"], "--hidden"),
  (["--hidden", "0"], "--hidden"),
  (["--predict", "velocity"], "--predict"),
  (["--preset", "laptop"], "--preset"),
  (["--seed", "-1"], "--seed"),
  (["--seed", str(2**31)], "--seed"),
  (["--ensemble-size", "0"], "--ensemble-size"),
  (["--planner", "ga"], "--planner"),
  (["--model", "gp"], "--model"),
  (["--particles", "0"], "--particles"),
  (["--propagation", "ts2"], "--propagation"),
  (["--predict-dtype", "float16"], "--predict-dtype"),
  (["--ls-iterations", "0"], "--ls-iterations"),
  (["--solver-tolerance", "2"], "--solver-tolerance"),
  (["--set", "foo.bar=1"], "--set"),
  (["--set", "env=5"], "--set"),
  (["--set", "planner.horizon=x"], "--set"),
  (["--set", "planner.iterations=2"], "--set"),
  (["--set", "novalue"], "--set"),
  (["--set", "dynamics.hidden_sizes=[0]"], "--set"),
  (["--set", "planner=cem", "planner.elite_fraction=0"], "--set"),
  (["--set", "eval_horizons=[1,2000]"], "--set"),
  (["--preset", "pets", "--particles", "3"], "--particles"),
  (["--model", "pe", "--set", "dynamics.ensemble_size=2", "dynamics.num_elites=3"], "--set"),
  (["--bogus"], "unrecognized"),
]


@pytest.mark.parametrize("argv,option", BAD_RUN, ids=[" ".join(a) for a, _ in BAD_RUN])
def test_bad_run_options_are_one_line_errors_that_write_nothing(tmp_path, capsys, argv, option):
  out = tmp_path / "r"
  assert cli.main(["run", "halfcheetah", "--out", str(out), *argv]) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and option in err[0], err
  assert not out.exists()


BAD_PLACES = {
  "out is empty": lambda tmp: (["run", "halfcheetah", "--out", ""], "--out: must name a directory (got '')"),
  "sweep negative seed": lambda tmp: (["sweep", "--seeds", "-1", "--out", str(tmp / "s")], "argument --seeds:"),
  "sweep unknown study": lambda tmp: (["sweep", "--studies", "x", "--out", str(tmp / "s")], "argument --studies:"),
  "unknown env": lambda tmp: (["run", "humanoid", "--out", str(tmp / "r")], "argument env: unknown environment"),
  "out is a file": lambda tmp: (["run", "halfcheetah", "--out", str(_touch(tmp / "f"))], "is a file"),
  "out under a file": lambda tmp: (["run", "halfcheetah", "--out", str(_touch(tmp / "f") / "sub")], "is a file"),
  "out holds a run": lambda tmp: (
    ["run", "halfcheetah", "--out", str(_mkdir(_bad_config_dir(tmp, "{}") / "checkpoints" / "0").parents[1])],
    "already holds",
  ),
  "out holds part of a run": lambda tmp: (
    ["run", "halfcheetah", "--out", str(_mkdir(tmp / "p" / "checkpoints" / "0").parents[1])],
    "part of a run",
  ),
  "resume without out": lambda tmp: (["run", "halfcheetah", "--resume"], "--resume"),
  "resume of nothing": lambda tmp: (["run", "halfcheetah", "--resume", "--out", str(tmp / "none")], "no config.json"),
  "resume with options": lambda tmp: (
    ["run", "halfcheetah", "--resume", "--horizon", "3", "--out", str(_bad_config_dir(tmp, "{}"))],
    "argument --horizon: differs from",
  ),
  "config.json is a list": lambda tmp: (
    ["run", "halfcheetah", "--resume", "--out", str(_bad_config_dir(tmp, "[]"))],
    "not a valid config",
  ),
  "config.json not JSON": lambda tmp: (
    ["run", "halfcheetah", "--resume", "--out", str(_bad_config_dir(tmp, "{x"))],
    "not a valid config",
  ),
  "config.json unknown field": lambda tmp: (
    ["run", "halfcheetah", "--resume", "--out", str(_bad_config_dir(tmp, '{"foo": 1}'))],
    "not a config field",
  ),
  "config.json unknown planner": lambda tmp: (
    ["run", "halfcheetah", "--resume", "--out", str(_bad_config_dir(tmp, '{"planner": {"type": "ga"}}'))],
    "planner.type",
  ),
  "config.json bad value": lambda tmp: (
    [
      "run",
      "halfcheetah",
      "--resume",
      "--out",
      str(_bad_config_dir(tmp, '{"planner": {"type": "rs", "horizon": -1}}')),
    ],
    "horizon",
  ),
  "render of nothing": lambda tmp: (["render", str(tmp / "none")], "not a run directory"),
  "render bad iteration": lambda tmp: (["render", str(tmp), "--iteration", "0"], "--iteration"),
  "render bad size": lambda tmp: (["render", str(tmp), "--width", "2"], "--width"),
  "render bad steps": lambda tmp: (["render", str(tmp), "--steps", "0"], "--steps"),
  "sweep negative time limit": lambda tmp: (["sweep", "--time-limit", "-1", "--out", str(tmp / "s")], "--time-limit"),
  "sweep no devices": lambda tmp: (["sweep", "--devices", "0", "--out", str(tmp / "s")], "--devices"),
  "mbmf of nothing": lambda tmp: (["mbmf", str(tmp / "none")], "not a run directory"),
  "mbmf bad stage": lambda tmp: (["mbmf", str(tmp), "--stages", "rl"], "--stages"),
  "mbmf bad preset": lambda tmp: (["mbmf", str(tmp), "--preset", "huge"], "--preset"),
  "mbmf bad timesteps": lambda tmp: (["mbmf", str(tmp), "--timesteps", "-1"], "--timesteps"),
  "no command": lambda tmp: ([], "required"),
}


def _touch(p):
  p.write_text("x")
  return p


def _mkdir(p):
  p.mkdir(parents=True)
  return p


@pytest.mark.parametrize("case", sorted(BAD_PLACES))
def test_bad_places_and_configs_are_one_line_errors(tmp_path, capsys, case):
  argv, expected = BAD_PLACES[case](tmp_path)
  before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
  assert cli.main(argv) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and expected in err[0], err
  assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


def test_a_sweep_stops_at_its_time_limit_and_the_same_command_finishes_it(finished, tmp_path, capsys):
  """What the device scripts rely on: a call cut by --time-limit leaves a committed checkpoint, and
  the same command finishes the sweep (T's config: the programs `finished` compiled)."""
  _, expected = finished
  out = tmp_path / "seeds"
  argv = ["sweep", "--seeds", "0", "--out", str(out), "--iterations", "2", "--set", *SMALL_SET]
  assert cli.main(argv + ["--time-limit", "0"]) == 0
  printed = capsys.readouterr().out
  assert f"sweep {out}: 1 run (1 variant x 1 seed) in 1 program" in printed  # where, once checked
  assert "the same command continues" in printed and not (out / "finished").exists()
  assert cli.main(argv + ["--time-limit", "0"]) == 0  # one more iteration per call
  assert cli.main(argv) == 0
  assert "resumed from" in capsys.readouterr().out and (out / "finished").exists()
  assert "| 2 |" in (out / "results" / "summary.md").read_text()
  with open(out / "runs" / "baseline" / "metrics_seed0.csv") as f:
    rows = [{k: v for k, v in r.items() if not k.startswith("time") and k != "wall_s"} for r in csv.DictReader(f)]
  assert rows == expected  # the same run as `run` with these options


# --- one owner per run directory ------------------------------------------------------------------


def test_a_held_run_directory_is_refused_naming_the_holder(tmp_path, capsys):
  out = tmp_path / "busy"
  with rundir.lock(out):
    assert _run(out) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and f"pid {os.getpid()}" in err[0]
  assert rundir.run_files(out) == []  # the loser wrote nothing of a run
  with rundir.lock(out):  # released: taken again at once
    pass


@pytest.mark.slow  # two processes compiling at once; the held-lock test covers the refusal
def test_two_processes_on_one_directory_leave_one_run(tmp_path):
  out = tmp_path / "race"
  env = dict(os.environ, MBRL_JAX_CACHE=str(ROOT / ".jax_cache"))
  cmd = lambda seed: [
    sys.executable,
    "-m",
    "mbrl_jax",
    "run",
    "halfcheetah",
    "--out",
    str(out),
    *T,
    "--seed",
    str(seed),
  ]
  procs = [subprocess.Popen(cmd(s), cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True) for s in (0, 1)]
  results = [(p.wait(timeout=600), p.stderr.read()) for p in procs]
  codes = sorted(r[0] for r in results)
  assert codes == [0, 2], results
  loser = next(err for code, err in results if code == 2)
  assert "in use by another mbrl_jax process" in loser.strip().splitlines()[-1] or "already holds a run" in loser
  winner_seed = [s for s, (code, _) in zip((0, 1), results) if code == 0][0]
  assert json.loads((out / "config.json").read_text())["seed"] == winner_seed
  saved = Checkpointer(out / "checkpoints")
  try:
    assert saved.restore_metrics(saved.latest_step())["seeds"] == [winner_seed]
  finally:
    saved.close()


# --- damaged checkpoints and configs --------------------------------------------------------------


def _biggest_file(d):
  return max((p for p in d.rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)


# Orbax's late callbacks after a failed read or write ("Event loop is closed") would surface here as
# unraisable-exception warnings: as errors, they fail the test (on the terminal they were a flood).
NO_LATE_CALLBACKS = pytest.mark.filterwarnings("error::pytest.PytestUnraisableExceptionWarning")


@NO_LATE_CALLBACKS
# A missing state directory fails the same restore as a truncated array (slow-marked: one more resume).
@pytest.mark.parametrize(
  "damage", ["truncated array file", pytest.param("missing state", marks=pytest.mark.slow), "truncated metrics"]
)
def test_a_damaged_latest_checkpoint_falls_back_to_the_one_before(finished, tmp_path, capsys, damage):
  src, expected = finished
  out = _copy(src, tmp_path / "run")
  latest = out / "checkpoints" / "2"
  if damage == "truncated array file":  # cut mid-file, as the re-probe's `truncate -s` did
    f = _biggest_file(latest / "state")
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
  elif damage == "missing state":
    shutil.rmtree(latest / "state")
  else:
    f = latest / "metrics" / "metrics"
    f.write_text(f.read_text()[:20])
  assert cli.main(["run", "halfcheetah", "--resume", "--out", str(out), "--no-render"]) == 0
  captured = capsys.readouterr()
  printed = captured.out
  assert "checkpoint 2 is damaged" in printed and "resumed from" in printed and "iteration 1" in printed
  assert captured.err.strip() == "", captured.err[-2000:]  # no flood of Orbax's late tracebacks
  assert any((out / "corrupt").iterdir())  # moved aside, not deleted
  assert _metrics(out) == expected  # exact resume from iteration 1


def test_a_failed_orbax_operation_keeps_to_its_one_exception():
  """A failed restore or save leaves TensorStore operations in flight whose callbacks, arriving after
  Orbax closed its event loop, raise RuntimeError('Event loop is closed') into sys.unraisablehook
  (342 tracebacks on the terminal for one truncated manifest.ocdbt, measured by hand), and the read
  coroutines left pending raise Orbax's Exception when Python closes them (the suite failed on CI
  once with 10 of those): both are dropped while the operation runs and until its stragglers are in
  and collected; anything else passes on."""
  import os
  import threading
  import types

  from mbrl_jax import checkpoint

  def unraisable(e):
    return types.SimpleNamespace(exc_type=type(e), exc_value=e, exc_traceback=None, err_msg=None, object=None)

  # Orbax's read (serialization._read_array_index_and_device_put) in miniature, from a file in a
  # package named orbax and from one elsewhere: pending at its await, as a failed restore leaves it.
  read = (
    "async def read(wait):\n  try:\n    await wait\n  except BaseException as e:\n    raise Exception('read') from e\n"
  )

  def pending_read(package):
    scope = {}
    exec(compile(read, os.path.join(os.sep, "site-packages", package, "serialization.py"), "exec"), scope)
    coro = scope["read"](types.coroutine(lambda: (yield))())
    coro.send(None)
    return coro

  seen, previous = [], sys.unraisablehook
  sys.unraisablehook = seen.append
  try:
    late = threading.Thread(target=lambda: [sys.unraisablehook(unraisable(RuntimeError("Event loop is closed")))])
    with pytest.raises(ValueError, match="bad read"):
      with checkpoint._drained_on_failure():
        sys.unraisablehook(unraisable(KeyError("another problem")))  # not Orbax's: passed on
        pending_read("orbax")  # closed at once (no reference left)
        cycle = [pending_read("orbax")]
        cycle.append(cycle)  # closed only by the garbage collector
        del cycle
        pending_read("elsewhere")  # not Orbax's coroutine: passed on
        late.start()  # a straggler arriving after the failure
        raise ValueError("bad read")
    late.join()
    assert sys.unraisablehook == seen.append  # the hook that was there is back
  finally:
    sys.unraisablehook = previous
  assert [type(u.exc_value) for u in seen] == [KeyError, Exception]
  assert "elsewhere" in seen[1].object.cr_code.co_filename


def test_a_checkpoint_write_cut_by_sigkill_is_not_counted(finished, tmp_path, capsys):
  """What a SIGKILL during Orbax's write of step 2 leaves on disk: its temporary directory, never
  renamed to 2. The resume continues from step 1 and ends with the uninterrupted metrics."""
  src, expected = finished
  out = _copy(src, tmp_path / "run")
  step = out / "checkpoints" / "2"
  partial = out / "checkpoints" / "2.orbax-checkpoint-tmp"
  step.rename(partial)
  for f in partial.rglob("commit_success.txt"):
    f.unlink()
  shutil.rmtree(partial / "metrics")
  assert cli.main(["run", "halfcheetah", "--resume", "--out", str(out), "--no-render"]) == 0
  assert "resumed from" in capsys.readouterr().out
  assert _metrics(out) == expected


def test_a_config_json_that_no_longer_matches_the_checkpoints_is_refused(finished, tmp_path, capsys):
  src, _ = finished
  out = _copy(src, tmp_path / "run")
  cfg = json.loads((out / "config.json").read_text())
  cfg["dynamics"]["hidden_sizes"] = [32, 32]
  (out / "config.json").write_text(json.dumps(cfg))
  assert cli.main(["run", "halfcheetah", "--resume", "--out", str(out), "--no-render"]) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "config.json was changed" in err[0]
  assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["0", "1", "2"]  # nothing moved


def test_resume_without_checkpoints_says_it_starts_over(finished, tmp_path, capsys):
  src, expected = finished
  out = _copy(src, tmp_path / "run")
  shutil.rmtree(out / "checkpoints")
  assert cli.main(["run", "halfcheetah", "--resume", "--out", str(out), "--no-render"]) == 0
  assert "no committed checkpoint" in capsys.readouterr().out
  assert _metrics(out) == expected


def test_a_checkpoint_saved_on_another_platform_restores_here(tmp_path):
  """The CPU -> GPU hand-off: the saved sharding names a device this process does not have."""
  ckpt = Checkpointer(tmp_path / "ck")
  state = {"a": jnp.arange(4.0), "b": jnp.ones((2, 3), jnp.int32)}
  ckpt.save(0, state, configs.CPU, {"m": 1})
  ckpt.close()
  sharding = tmp_path / "ck" / "0" / "state" / "_sharding"
  sharding.write_text(sharding.read_text().replace("cpu:0", "cuda:0"))
  ckpt = Checkpointer(tmp_path / "ck")
  try:
    out, meta = ckpt.restore(0, jax.eval_shape(lambda: state))
  finally:
    ckpt.close()
  np.testing.assert_array_equal(out["a"], state["a"])
  assert meta == {"m": 1} and out["b"].dtype == jnp.int32


# --- numerical faults and internal errors ---------------------------------------------------------


def _train_metrics(train, val):
  return {"train_loss": np.array([train]), "val_loss": np.array([val]), "train_steps": np.array([1])}


def test_a_nan_model_loss_stops_the_iteration_naming_it_and_divergence_warns():
  with pytest.raises(FloatingPointError, match="iteration 3, stage train"):
    runner._check_training(3, _train_metrics(np.nan, np.nan), [[{"val_loss": 0.1}]])
  with captured_logs() as lines:
    runner._check_training(3, _train_metrics(1.0, 3e6), [[{"val_loss": 0.2}]])
    assert len(lines) == 1 and "diverging" in lines[0]
    runner._check_training(3, _train_metrics(0.1, 0.21), [[{"val_loss": 0.2}]])
  assert len(lines) == 1


def test_a_floating_point_error_is_one_line_with_exit_1(tmp_path, capsys, monkeypatch):
  def diverge(*a, **k):
    raise FloatingPointError("iteration 1, stage mpc: non-finite return in the MPC episode")

  monkeypatch.setattr(runner, "run", diverge)
  assert _run(tmp_path / "nan") == 1
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "stage mpc" in err[0] and "last good checkpoint is kept" in err[0]


def test_an_internal_error_is_one_line_and_a_saved_traceback(tmp_path, capsys, monkeypatch):
  def broken(*a, **k):
    raise RuntimeError("something inside broke")

  monkeypatch.setattr(runner, "run", broken)
  assert _run(tmp_path / "bug") == 1
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "internal error: RuntimeError: something inside broke" in err[0]
  path = Path(err[0].rsplit("traceback: ", 1)[1].rstrip(")"))
  assert "Traceback" in path.read_text() and "something inside broke" in path.read_text()
  path.unlink()


# --- full and read-only filesystems ---------------------------------------------------------------


@contextlib.contextmanager
def _tmpfs(path, options):
  path.mkdir(parents=True, exist_ok=True)
  done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True, text=True)
  if done.returncode != 0:
    pytest.skip(f"cannot mount a tmpfs here ({done.stderr.strip() or 'not root'})")
  try:
    yield path
  finally:
    subprocess.run(["umount", "-l", str(path)], capture_output=True)


@NO_LATE_CALLBACKS
def test_a_full_disk_ends_the_run_in_one_line_and_keeps_what_was_committed(finished, tmp_path, capsys):
  _, expected = finished
  with _tmpfs(tmp_path / "small", "size=400k") as disk:
    out = disk / "run"
    code = _run(out)
    err = capsys.readouterr().err.strip().splitlines()
    if code == 0:
      pytest.skip("the tiny run fit in 400 KiB")
    assert code == 1 and len(err) == 1 and ("No space left" in err[0] or "cannot write" in err[0]), err
    committed = [r for r in _metrics(out)] if (out / "metrics.csv").exists() else []
    assert committed == expected[: len(committed)]  # every row it kept is a committed iteration's
    saved = tmp_path / "moved"
    shutil.copytree(out, saved, ignore=shutil.ignore_patterns(".*.tmp", rundir.LOCK_NAME))
  assert cli.main(["run", "halfcheetah", "--resume", "--out", str(saved), "--no-render"]) == 0
  assert _metrics(saved) == expected


@NO_LATE_CALLBACKS
def test_a_disk_full_from_the_start_names_where_it_was_writing(tmp_path, capsys):
  with _tmpfs(tmp_path / "tiny", "size=8k") as disk:
    out = disk / "run"
    assert _run(out) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left" in err[0] and str(out) in err[0], err
    assert not out.exists()  # nothing was committed: the directory it began is gone


def test_a_read_only_filesystem_is_one_line(finished, tmp_path, capsys):
  src, _ = finished
  with _tmpfs(tmp_path / "ro", "ro,size=1m") as disk:
    assert _run(disk / "run") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ("not writable" in err[0] or "Read-only" in err[0]), err
    assert cli.main(["mbmf", str(src), "--out", str(disk / "mbmf")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not writable" in err[0], err


# --- memory: refused before anything is allocated or written ---------------------------------------


@pytest.mark.parametrize(
  "args,option",
  [
    (["--candidates", "100000000"], "--candidates"),
    (["--horizon", "100000000"], "--horizon"),
    (["--particles", "100000000"], "--particles"),
    (["--hidden", "100000,100000"], "--hidden"),
    (["--ensemble-size", "100000"], "--ensemble-size"),
    (["--batch-size", "100000000"], "--batch-size"),
    (["--set", "dynamics.batch_size=100000000"], "--set"),
  ],
)
def test_sizes_that_cannot_fit_are_refused_before_anything_is_written(tmp_path, capsys, args, option):
  out = tmp_path / "big"
  assert cli.main(["run", "halfcheetah", "--out", str(out), *args]) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and f"argument {option}:" in err[0] and "GiB" in err[0], err
  assert not out.exists()


@pytest.mark.parametrize(
  "args, option",
  [(["--planner", "cem", "--set", "planner.iterations=100000"], "--set"), (["--horizon", "100000"], "--horizon")],
)
def test_absurd_work_is_refused_in_one_line_before_anything_is_written(tmp_path, capsys, args, option):
  # Sizes whose planning would take days per episode (a rough estimate). CEM's iterations cost no
  # memory; H = 100000 needs ~7 GiB of candidates, which a smaller machine refuses as memory first.
  out = tmp_path / "slow"
  assert cli.main(["run", "halfcheetah", "--out", str(out), *args]) == 2
  err = capsys.readouterr().err.strip().splitlines()
  expected = ("days per MPC episode",) if option == "--set" else ("days per MPC episode", "GiB")
  assert len(err) == 1 and f"argument {option}:" in err[0] and any(t in err[0] for t in expected), err
  assert not out.exists()


def test_a_sweep_whose_programs_cannot_fit_is_refused_before_it_starts(tmp_path, capsys):
  out = tmp_path / "sw"
  assert cli.main(["sweep", "--vary", "planner.num_candidates=100000000,200000000", "--out", str(out)]) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "GiB" in err[0] and not out.exists(), err


def test_mbmf_checks_everything_before_writing_and_knows_its_own_expert(finished, tmp_path, capsys):
  src, _ = finished
  run = _copy(src, tmp_path / "run")
  assert cli.main(["mbmf", str(run), "--stages", "ppo"]) == 2  # no distilled policy to fine-tune
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "argument --stages:" in err[0] and not (run / "mbmf").exists(), err
  other = _copy(src, tmp_path / "other")
  (other / "mbmf").mkdir()
  shutil.copy(src / "config.json", other / "mbmf" / "config.json")  # not an MB-MF config at all
  assert cli.main(["mbmf", str(run), "--out", str(other / "mbmf"), "--stages", "distill"]) == 2
  assert "argument --out:" in capsys.readouterr().err
  foreign = tmp_path / "foreign"
  foreign.mkdir()
  (foreign / "config.json").write_text(cli.configs.MBMF_PRESETS["cpu"].to_json())
  (foreign / "expert.json").write_text('{"run": {}, "run_index": 0, "iteration": 1}\n')  # another expert's
  assert cli.main(["mbmf", str(run), "--out", str(foreign), "--stages", "distill"]) == 2
  assert "another expert" in capsys.readouterr().err
