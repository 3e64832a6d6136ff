"""Bad command lines: a one-line error naming the option, exit code 2, nothing written."""

import subprocess
import sys
from pathlib import Path

import pytest

from mbrl_jax import cli

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
  "argv, option",
  [
    (["run", "halfcheetah", "--candidates", "0"], "--candidates"),
    (["run", "halfcheetah", "--candidates", "-3"], "--candidates"),
    (["run", "halfcheetah", "--horizon", "0"], "--horizon"),
    (["run", "halfcheetah", "--horizon", "ten"], "--horizon"),
    (["run", "halfcheetah", "--iterations", "1.5"], "--iterations"),
    (["run", "halfcheetah", "--episode-length", "x"], "--episode-length"),
    (["run", "halfcheetah", "--lr", "nan"], "--lr"),
    (["run", "halfcheetah", "--rl-fraction", "2"], "--rl-fraction"),
    (["run", "halfcheetah", "--hidden", "500,,5"], "--hidden"),
    (["run", "halfcheetah", "--hidden", "0"], "argument --hidden: must be one or more positive integers"),
    (["run", "halfcheetah", "--predict", "velocity"], "--predict"),
    (["run", "halfcheetah", "--preset", "laptop"], "--preset"),
    (["run", "humanoid"], "env"),
    (["run", "halfcheetah", "--resume"], "--resume"),
  ],
)
def test_bad_values_fail_with_one_line_and_exit_2(argv, option, tmp_path, capsys, monkeypatch):
  monkeypatch.chdir(tmp_path)
  code = cli.main(argv + ["--out", str(tmp_path / "run")] if "--resume" not in argv else argv)
  err = capsys.readouterr().err.strip()
  assert code == 2
  assert len(err.splitlines()) == 1, err
  assert option in err and err.startswith("mbrl_jax: error:")
  assert list(tmp_path.iterdir()) == []  # nothing written


def test_out_path_that_is_a_file_is_refused(tmp_path, capsys):
  f = tmp_path / "file.txt"
  f.write_text("keep me")
  assert cli.main(["run", "halfcheetah", "--out", str(f)]) == 2
  err = capsys.readouterr().err
  assert "--out" in err and "file" in err
  assert f.read_text() == "keep me"


def test_existing_run_is_not_overwritten_and_resume_rejects_new_flags(tmp_path, capsys):
  run = tmp_path / "run"
  (run / "checkpoints" / "0").mkdir(parents=True)  # a committed checkpoint: a run, not leftovers
  (run / "config.json").write_text(cli.configs.CPU.to_json())
  assert cli.main(["run", "halfcheetah", "--out", str(run)]) == 2
  assert "already holds a run" in capsys.readouterr().err
  assert cli.main(["run", "halfcheetah", "--out", str(run), "--resume", "--horizon", "3"]) == 2
  assert "--horizon" in capsys.readouterr().err
  assert sorted(p.name for p in run.iterdir()) == ["checkpoints", "config.json"]


def test_overrides_reach_the_config():
  args = cli.build_parser().parse_args(
    [
      "run",
      "halfcheetah",
      "--preset",
      "paper",
      "--horizon",
      "5",
      "--candidates",
      "64",
      "--hidden",
      "32,16",
      "--predict",
      "next",
      "--no-aggregation",
      "--seed",
      "3",
      "--ls-iterations",
      "8",
      "--unroll",
      "5",
      "--solver-tolerance",
      "1e-5",
    ]
  )
  cfg = cli.resolve_config(args)
  assert cfg.planner.horizon == 5 and cfg.planner.num_candidates == 64
  assert cfg.dynamics.hidden_sizes == (32, 16) and cfg.dynamics.predict_delta is False
  assert cfg.data.aggregate is False and cfg.seed == 3
  assert cfg.env.ls_iterations == 8 and cfg.env.solver_iterations is None and cfg.planner.unroll == 5
  assert cfg.env.solver_tolerance == 1e-5
  assert cfg.iterations == cli.configs.PAPER.iterations  # untouched fields come from the preset
  one = cli.build_parser().parse_args(["run", "halfcheetah", "--hidden", "500", "--lr", ".5", "--seed", "+2"])
  cfg = cli.resolve_config(one)
  assert cfg.dynamics.hidden_sizes == (500,) and cfg.dynamics.learning_rate == 0.5 and cfg.seed == 2


def test_the_parser_is_the_table_of_commands():
  """Each command takes exactly its table row's arguments, and every Option sets a config field."""
  from mbrl_jax.configs import options

  sub = next(a for a in cli.build_parser()._actions if a.dest == "command").choices
  assert list(sub) == list(options.COMMANDS)
  for name, (_, arguments) in options.COMMANDS.items():
    dests = {a.dest for a in sub[name]._actions} - {"help"}
    assert dests == {a.dest for a in arguments}, name
  preset = cli.configs.PRESETS["cpu"]
  for o in options.RUN_OPTIONS:  # a dotted field of the run's config (replace refuses any other)
    group, _, leaf = o.field.rpartition(".")
    assert hasattr(getattr(preset, group) if group else preset, leaf), o.flag
  given = {"planner.horizon": "--horizon", "seed": "--set"}
  e = cli.configs.ConfigError("seed", "must be an integer", -1)
  assert options.blame(e, given, "--preset cpu") == "argument --set: seed: must be an integer (got -1)"


def test_printed_logs_prints_the_librarys_lines_and_leaves_the_logger_as_it_was(capsys):
  import logging

  from mbrl_jax import process

  logger = logging.getLogger("mbrl_jax")
  before = logger.level, logger.propagate, list(logger.handlers)
  with process.printed_logs():
    logging.getLogger("mbrl_jax.runner").info("[iter 1/8] return 70.2")
  assert capsys.readouterr().out == "[iter 1/8] return 70.2\n"
  assert (logger.level, logger.propagate, list(logger.handlers)) == before


def test_no_top_level_name_hides_a_module():
  """`from mbrl_jax import render` must stay the module: a lazy top-level name of the same spelling
  would shadow it (the package's __getattr__ answers first)."""
  import pkgutil

  import mbrl_jax

  modules = {m.name for m in pkgutil.iter_modules(mbrl_jax.__path__)}
  assert not modules & set(mbrl_jax.__all__)


def test_module_entry_point_exits_2_in_a_real_process(tmp_path):
  proc = subprocess.run(
    [sys.executable, "-m", "mbrl_jax", "run", "halfcheetah", "--candidates", "0", "--out", str(tmp_path / "r")],
    capture_output=True,
    text=True,
    cwd=ROOT,
  )
  assert proc.returncode == 2
  assert proc.stderr.strip().count("\n") == 0 and "--candidates" in proc.stderr
  assert not (tmp_path / "r").exists()


def test_missing_gl_backend_gives_a_notice_not_a_crash(tmp_path):
  """Where no offscreen GL works, check_gl explains how to enable it (the run then skips the video)."""
  env = dict(__import__("os").environ, MUJOCO_GL="glfw", DISPLAY="")
  proc = subprocess.run(
    [sys.executable, "-c", "from mbrl_jax import render; print(render.check_gl())"],
    capture_output=True,
    text=True,
    cwd=ROOT,
    env=env,
    timeout=300,
  )
  assert proc.returncode == 0, proc.stderr[-1000:]
  line = proc.stdout.strip().splitlines()[-1]
  assert line.startswith("rendering unavailable") and "libosmesa6" in line


@pytest.mark.parametrize(
  "libs, nvidia, expected",
  [
    ({"EGL", "OSMesa"}, True, "egl"),
    ({"EGL", "OSMesa"}, False, "osmesa"),
    ({"OSMesa"}, True, "osmesa"),
    ({"EGL"}, False, "egl"),
    (set(), True, "disable"),
  ],
)
def test_gl_backend_follows_the_libraries_present(monkeypatch, libs, nvidia, expected):
  from mbrl_jax import process as _gl

  monkeypatch.delenv("MUJOCO_GL", raising=False)
  monkeypatch.delenv("PYOPENGL_PLATFORM", raising=False)
  monkeypatch.setattr(_gl.ctypes.util, "find_library", lambda name: f"lib{name}.so" if name in libs else None)
  monkeypatch.setattr(_gl.os.path, "exists", lambda p: nvidia and "nvidia" in p)
  assert _gl.choose_gl_backend() == expected
  monkeypatch.setenv("MUJOCO_GL", "glfw")  # the user's choice wins
  assert _gl.choose_gl_backend() == "glfw"


# A minute of cold compilation: slow. test_faults' in-process cases cover every safe point with the
# real handler; experiments/interrupt_loop.py repeats this one (docs/RELIABILITY.md: 20 of 20).
@pytest.mark.slow
def test_interrupt_during_the_background_compile_exits_cleanly(tmp_path):
  """Ctrl-C while D_RAND runs and the iteration's programs compile on other threads: exit code 130
  (never 0: a Ctrl-C landing in jaxlib's garbage-collector callback was once lost), the advice, no
  crash from the interpreter ending under XLA."""
  import os
  import signal

  # SIGINT's handler set explicitly: a child of a shell's background job starts with it ignored.
  code = (
    "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "from mbrl_jax.cli import main; sys.exit(main(sys.argv[1:], exiting=True))"
  )
  argv = [
    "run",
    "halfcheetah",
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
    "--out",
    str(tmp_path / "r"),
  ]
  env = dict(os.environ, MBRL_JAX_CACHE="")  # cold: the compile is still running when the signal comes
  proc = subprocess.Popen(
    [sys.executable, "-c", code, *argv], cwd=ROOT, env=env, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE
  )
  for line in proc.stdout:
    if line.startswith("collecting D_RAND"):
      proc.send_signal(signal.SIGINT)
      break
  _, err = proc.communicate(timeout=300)
  assert proc.returncode == 130, err[-2000:]
  # D_RAND, which was running, finished and its checkpoint committed before the stop
  assert f"interrupted; continue with --resume --out {tmp_path / 'r'}" in err


def test_importing_the_package_changes_no_process_settings():
  env = {k: v for k, v in __import__("os").environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
  code = (
    "import os, sys; import mbrl_jax, mbrl_jax.runner, mbrl_jax.sweep; "
    "print('MUJOCO_GL' in os.environ, 'mujoco' in sys.modules)"
  )
  proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
  assert proc.returncode == 0, proc.stderr[-1000:]
  assert proc.stdout.split() == ["False", "False"] and proc.stderr.strip() == ""


def test_the_advice_after_a_signal_says_a_finished_run_is_complete(tmp_path):
  # A run directory whose last iteration has committed (Orbax names a step's directory by its
  # number once the write is complete), and one that has not finished.
  out = tmp_path / "r"
  (out / "checkpoints").mkdir(parents=True)
  (out / "config.json").write_text(cli.configs.replace(cli.configs.CPU, iterations=2).to_json())
  cmd = cli.Command()
  cmd.kind, cmd.out = "run", str(out)
  for step in (0, 1):
    (out / "checkpoints" / str(step)).mkdir()
  assert cmd.hint() == f"continue with --resume --out {out}"
  (out / "checkpoints" / "2").mkdir()
  assert cmd.hint().startswith("the run is complete (all 2 iterations committed")


def test_an_interrupted_process_does_not_wait_for_compilations_nothing_will_use():
  """`python -m mbrl_jax` interrupted while a compile-ahead thread still runs (a cold cache) ends
  at once with 130 and its advice, not when XLA finishes (the thread here never does)."""
  code = (
    "import contextlib, threading\n"
    "from mbrl_jax import cli\n"
    "threading.Thread(target=threading.Event().wait, name='compile-ahead-train').start()\n"
    "cli._interrupted(cli.Command(), True, contextlib.ExitStack())\n"
    "print('not reached')\n"
  )
  proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
  assert proc.returncode == 130 and "not reached" not in proc.stdout
  assert "interrupted; nothing was written" in proc.stderr


def test_render_that_cannot_write_the_run_directory_says_what_to_do(tmp_path, capsys, monkeypatch):
  from mbrl_jax import render

  def refuse(run_dir, *a):
    raise PermissionError(13, "Permission denied", f"{run_dir}/.lock")

  monkeypatch.setattr(render, "check_gl", lambda: None)
  monkeypatch.setattr(render, "render", refuse)
  assert cli.main(["render", str(tmp_path)]) == 1
  err = capsys.readouterr().err.strip()
  assert len(err.splitlines()) == 1 and "Permission denied" in err
  assert f"render writes {tmp_path}/videos" in err and "a copy renders the same" in err
