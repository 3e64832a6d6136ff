"""End to end: the session's tiny Algorithm-1 run (tiny_runs.SMALL, conftest.py) compiles each stage
once, checkpoints every iteration and round-trips them, replays to video; under `-m slow`, a bigger
one (tiny_runs.TINY) learns to run and a killed run resumes to exactly the uninterrupted metrics."""

import math
import os

import jax
import numpy as np
import pytest
from tiny_runs import SMALL, TINY, time_free

from mbrl_jax import configs, mbrl, rundir, runner
from mbrl_jax.checkpoint import Checkpointer


def test_stages_compile_once_per_run(small_trained_with_compiles):
  *_, marks, seen = small_trained_with_compiles  # compilations seen at D_RAND and after each iteration
  # D_RAND's programs, then the first iteration's stages, whose compile-ahead threads may finish
  # before D_RAND's progress call or after it (timing decides which mark counts them)
  assert marks[1] >= marks[0] > 0
  assert marks[2:] == [marks[1]] * (len(marks) - 2), marks  # later iterations reuse them
  # The iteration's stages compile ahead on background threads, and the run's calls use those
  # programs: none is traced and lowered again on the main thread.
  stages = {f"Compiling jit({s})" for s in ("train", "collect", "evaluate", "aggregate")}
  assert {m for t, m in seen if t.startswith("compile-ahead")} == stages
  assert not [m for t, m in seen if m in stages and not t.startswith("compile-ahead")], seen


def test_history_has_a_row_per_iteration(small_trained):
  history = small_trained[1].history
  assert [r["iteration"] for r in history] == list(range(SMALL.iterations + 1))
  for r in history[1:]:
    assert r["train_steps"] > 0 and math.isfinite(r["train_loss"]) and math.isfinite(r["val_loss"])
    assert all(math.isfinite(r[f"pred_err_h{h}"]) for h in SMALL.eval_horizons)
    assert r["pred_err_h1"] < r["pred_err_h15"]  # errors compound open loop
    assert r["time_mpc_s"] > 0 and r["time_train_s"] > 0
  sizes = [r["d_rl_size"] for r in history[1:]]
  assert sizes == [SMALL.env.episode_length * i for i in range(1, SMALL.iterations + 1)]  # aggregation


@pytest.mark.slow  # TINY's own programs and 1000-step episodes (the default suite's run is SMALL)
def test_mpc_learns_to_run(full_run):
  _, history = full_run
  random_return = history[0]["return_mean"]  # about -260 for 1000 random steps
  best = max(r["return_mean"] for r in history[1:])
  assert random_return < -100
  # measured: seeds 0/1/2 gain 300/430/380 over random by iteration 3
  assert best > random_return + 150, [r["return_mean"] for r in history]
  assert best > 0


def test_checkpoint_per_iteration_with_config(small_trained):
  out = small_trained[0]
  ckpt = Checkpointer(out / "checkpoints")
  assert ckpt.all_steps() == list(range(SMALL.iterations + 1))
  assert [configs.MBRLConfig.from_dict(d) for d in ckpt.restore_metrics(SMALL.iterations)["runs"]] == [SMALL]
  ckpt.close()


def test_checkpoint_round_trip_preserves_every_array_and_type(small_trained, tmp_path):
  """The run's newest checkpoint, restored as a resume does, saved again and restored again."""
  from mbrl_jax import checkpoint, layout

  out = small_trained[0]
  ckpt = Checkpointer(out / "checkpoints")
  _, (state, key), _ = checkpoint.restore_newest_intact(ckpt, layout.make_program([SMALL]), out)
  ckpt.close()
  assert type(state) is mbrl.MBRLState
  # The abstract state a restore asks for (built without simulating) has the saved arrays' types.
  like, _ = mbrl.checkpoint_like(mbrl.make_mbrl(SMALL), 1)
  assert jax.tree.structure(like) == jax.tree.structure(state)
  assert [(x.shape, x.dtype) for x in jax.tree.leaves(like)] == [(x.shape, x.dtype) for x in jax.tree.leaves(state)]
  ckpt = Checkpointer(tmp_path / "ck")
  ckpt.save(0, (state, key), SMALL, [{"iteration": 0}])
  ckpt.wait()
  (restored, rkey), metrics = ckpt.restore(0, jax.eval_shape(lambda: (state, key)))
  ckpt.close()
  assert type(restored) is type(state) and type(restored.model.params.normalizer) is type(state.model.params.normalizer)
  assert jax.tree.structure(restored) == jax.tree.structure(state)
  for a, b in zip(jax.tree.leaves((state, key)), jax.tree.leaves((restored, rkey))):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  assert metrics == [{"iteration": 0}]


class _Killed(Exception):
  pass


@pytest.mark.slow  # tests/test_signals.py resumes exactly after interrupts at the tiny size
def test_resume_after_interruption_matches_uninterrupted_run(full_run, tmp_path):
  _, reference = full_run

  def kill_after_first_iteration(p):
    if p.iteration == 1:
      raise _Killed()

  with pytest.raises(_Killed):
    runner.run([TINY], tmp_path, progress_fn=kill_after_first_iteration)
  assert Checkpointer(tmp_path / "checkpoints").latest_step() == 1
  [resumed] = runner.run([TINY], tmp_path, resume=True)
  assert time_free(resumed) == time_free(reference)


def test_resuming_a_finished_run_compiles_nothing_ahead(small_trained, tmp_path, monkeypatch):
  """A complete run resumed returns its history at once: no background compile outlives the call
  (a process exiting mid-compile crashes)."""
  import shutil

  out, result, _ = small_trained
  shutil.copytree(out, tmp_path / "run")
  (tmp_path / "run" / rundir.LOCK_NAME).unlink(missing_ok=True)
  started = []
  monkeypatch.setattr(runner, "_compile_ahead", lambda *a: started.append(a) or {})
  assert time_free(runner.run([SMALL], tmp_path / "run", resume=True)[0]) == time_free(result.history)
  assert started == []


def _gl_or_skip():
  from mbrl_jax import render

  problem = render.check_gl()
  if problem:
    if os.environ.get("CI"):
      pytest.fail(problem)  # CI installs libosmesa6 (.ci/run): rendering must work there
    pytest.skip(problem)


@pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")  # the test's own ffmpeg reader
def test_render_replays_the_recorded_episode_to_video(small_trained):
  from mbrl_jax import render

  _gl_or_skip()
  out, result, _ = small_trained
  episode = render.replay_mpc_episode(out)
  assert episode.iteration == SMALL.iterations
  # the re-simulated episode is the one the run recorded (one MPC episode per iteration here)
  np.testing.assert_allclose(episode.replayed_return, result.history[-1]["return_mean"], rtol=1e-5, atol=1e-3)
  assert episode.qpos.shape == (SMALL.env.episode_length + 1, 9)
  assert np.abs(episode.qpos[-1] - episode.qpos[0]).max() > 0.05  # the body moved
  mp4, gif = render.render_run(out, steps=12, width=96, height=64, episode=episode)
  import imageio.v2 as imageio

  frames = [f for f in imageio.get_reader(mp4)]
  assert len(frames) == 13 and frames[0].shape == (64, 96, 3)
  assert frames[0].std() > 5  # a picture, not a blank buffer
  assert gif.stat().st_size > 1000


def test_a_body_without_a_tracking_camera_renders_from_the_free_camera():
  from mbrl_jax import envs, render

  _gl_or_skip()
  pendulum = envs.make_env(configs.EnvConfig(name="inverted_pendulum"))  # its XML has no "track" camera
  qpos = np.array([[0.0, 0.0], [0.5, 0.15]])
  frames = render.render_frames(pendulum.mj_model, qpos, width=64, height=48)
  assert len(frames) == 2 and frames[0].shape == (48, 64, 3) and frames[0].std() > 5
  assert np.abs(frames[1].astype(int) - frames[0].astype(int)).max() > 0  # the cart and pole moved
  with pytest.raises(ValueError, match="nowhere"):
    render.render_frames(pendulum.mj_model, qpos, camera="nowhere")


def test_summary_table_lists_every_iteration(small_trained):
  from mbrl_jax import reporting

  history = small_trained[1].history
  table = reporting.summary_table(history, SMALL.eval_horizons).splitlines()
  assert len(table) == 1 + len(history)
  assert table[0].split()[:4] == ["iter", "ret_mean", "ret_min", "ret_max"]
  assert table[1].split()[0] == "rand"
  last = table[-1].split()
  assert last[0] == str(SMALL.iterations) and float(last[1]) == pytest.approx(history[-1]["return_mean"], abs=0.06)
  assert last[-1].endswith("s")


def test_metrics_csv_round_trip(small_trained, tmp_path):
  from mbrl_jax import reporting

  history = small_trained[1].history
  reporting.write_metrics_csv(tmp_path / "m.csv", history)
  back = reporting.read_metrics_csv(tmp_path / "m.csv")
  assert [r["iteration"] for r in back] == [r["iteration"] for r in history]
  assert back[-1]["return_mean"] == pytest.approx(history[-1]["return_mean"], rel=1e-5)
  reporting.plot_rewards(tmp_path / "r.png", history, "t")
  assert (tmp_path / "r.png").stat().st_size > 1000


def test_a_resume_may_only_add_iterations(small_trained, tmp_path):
  """Fewer iterations, or another field, are refused naming the field, before anything runs."""
  import shutil

  import mbrl_jax

  shutil.copytree(small_trained[0], tmp_path / "run")
  (tmp_path / "run" / rundir.LOCK_NAME).unlink(missing_ok=True)
  with pytest.raises(configs.ConfigError, match="a resume extends a run") as e:
    mbrl_jax.train(configs.replace(SMALL, iterations=1), tmp_path / "run", resume=True)
  assert e.value.field == "iterations"
  longer = {"iterations": SMALL.iterations + 1, "planner.horizon": SMALL.planner.horizon + 1}
  with pytest.raises(configs.ConfigError, match="a resume may change iterations only") as e:
    mbrl_jax.train(configs.replace(SMALL, **longer), tmp_path / "run", resume=True)
  assert e.value.field == "planner.horizon"


@pytest.mark.slow  # the longer run's programs compile anew (its D_RL is bigger)
def test_a_resume_with_more_iterations_extends_the_run_as_if_started_with_them(small_trained, tmp_path):
  """A finished run resumed with more iterations: its D_RL grows to the new capacity, and the new
  iteration continues as in a run started with the larger count. Not bit for bit: D_RL's capacity
  is a shape, and the model's masked sums over more (empty) slots round differently in the last
  bits (measured: relative 1e-7 in losses and open-loop errors at this size, returns equal)."""
  import shutil

  import mbrl_jax
  from mbrl_jax import render

  out, result, _ = small_trained
  shutil.copytree(out, tmp_path / "run")
  (tmp_path / "run" / rundir.LOCK_NAME).unlink(missing_ok=True)
  longer = configs.replace(SMALL, iterations=SMALL.iterations + 1)
  extended = mbrl_jax.train(longer, tmp_path / "run", resume=True)
  assert mbrl_jax.saved_config(tmp_path / "run") == extended.config == longer
  straight = runner.run([longer], tmp_path / "straight")[0]
  assert time_free(extended.history[:-1]) == time_free(result.history)
  for it in (1, longer.iterations):  # an episode of before and of after the extension replays as recorded
    episode = render.replay_mpc_episode(tmp_path / "run", it)
    assert episode.replayed_return == pytest.approx(episode.recorded_return[0], rel=1e-5)
  for ext, ref in zip(time_free(extended.history), time_free(straight)):
    assert ext.keys() == ref.keys()
    assert {k: v for k, v in ext.items() if isinstance(v, int)} == {k: v for k, v in ref.items() if isinstance(v, int)}
    floats = [k for k, v in ext.items() if isinstance(v, float)]
    np.testing.assert_allclose([ext[k] for k in floats], [ref[k] for k in floats], rtol=1e-4)


def test_the_interrupt_notice_names_the_stage_after_a_commit(small_trained, tmp_path):
  """After a checkpoint commits, a signal's notice says the iteration is committed, not that its
  checkpoint is still being written."""
  from mbrl_jax import interrupts

  seen = []
  with interrupts.Watch() as watch:
    runner.run([SMALL], tmp_path / "r", progress_fn=lambda p: seen.append(watch.stage))
  assert seen == [f"iteration {i}'s report (checkpoint {i} is committed)" for i in range(SMALL.iterations + 1)]
