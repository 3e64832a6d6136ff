"""The Python API a notebook uses: train() with a brax-style progress_fn and TensorBoard files, and
the same run continued with resume=True."""

import math

import pytest
from tiny_runs import SMALL, time_free

import mbrl_jax


@pytest.fixture(scope="module")
def trained(small_trained):
  return small_trained  # conftest.py: SMALL through mbrl_jax.train with progress_fn and TensorBoard


def test_train_calls_progress_fn_per_iteration_and_writes_the_run_directory(trained):
  out, result, seen = trained
  assert [it for it, _ in seen] == [0, 1, 2]
  assert all(math.isfinite(m["return_mean"]) and "eta_s" in m for _, m in seen)
  assert [m["return_mean"] for _, m in seen] == [r["return_mean"] for r in result.history]
  assert result.out == out and result.config == SMALL
  for name in ("config.json", "metrics.csv", "reward.png", "checkpoints"):
    assert (out / name).exists(), name
  assert list((out / "tensorboard").glob("events.out.tfevents.*"))


def _scalars(directory, tag):
  """(step, value) of `tag` in TFRecord event files (length, crc, record, crc), read with
  tensorboardX's own protos (the tensorboard package is not installed)."""
  import struct

  from tensorboardX.proto import event_pb2

  out = []
  for path in sorted(directory.glob("events.out.tfevents.*")):
    data = path.read_bytes()
    i = 0
    while i < len(data):
      (n,) = struct.unpack("<Q", data[i : i + 8])
      event = event_pb2.Event.FromString(data[i + 12 : i + 12 + n])
      i += 12 + n + 4
      out += [(event.step, v.simple_value) for v in event.summary.value if v.tag == tag]
  return out


def test_tensorboard_holds_the_metrics(trained):
  out, result, _ = trained
  scalars = _scalars(out / "tensorboard", "return_mean")
  assert [s for s, _ in scalars] == [0, 1, 2]
  assert [v for _, v in scalars] == pytest.approx([r["return_mean"] for r in result.history], rel=1e-6)


def test_resume_of_a_finished_run_returns_its_history_and_refuses_another_config(trained):
  out, result, _ = trained
  again = mbrl_jax.train(None, out, resume=True)
  assert time_free(again.history) == time_free(result.history)
  with pytest.raises(ValueError, match="config"):
    mbrl_jax.train(mbrl_jax.replace(SMALL, seed=5), out, resume=True)
  with pytest.raises(ValueError, match="already holds a run"):
    mbrl_jax.train(SMALL, out)


def test_api_takes_preset_names_and_refuses_bad_configs_before_writing(tmp_path):
  out = tmp_path / "r"
  with pytest.raises(mbrl_jax.ConfigError, match="not a config nor a preset name") as e:
    mbrl_jax.train("huge", out)
  assert e.value.field == "config" and not out.exists()
  with pytest.raises(TypeError, match="MBRLConfig or a preset name"):
    mbrl_jax.train(42, out)
  with pytest.raises(mbrl_jax.ConfigError) as e:
    mbrl_jax.run_sweep(SMALL, str(tmp_path / "s"), seeds=[1, 1])
  assert e.value.field == "seeds" and not (tmp_path / "s").exists()


def test_a_failed_start_leaves_no_dead_end(tmp_path, monkeypatch):
  # An internal error after config.json is written but before the first commit: the directory is
  # gone (the call made it), so the same call is accepted again.
  from mbrl_jax import runner

  def broken(runs, out, **kw):  # what the runner writes before its first checkpoint commits
    (out / "config.json").write_text(runs[0].to_json())
    (out / "checkpoints" / "0.orbax-checkpoint-tmp").mkdir(parents=True)
    raise RuntimeError("something inside broke")

  out = tmp_path / "r"
  monkeypatch.setattr(runner, "run", broken)
  with pytest.raises(RuntimeError):
    mbrl_jax.train(SMALL, out)
  assert not out.exists()
  out.mkdir()  # a directory the user made: it stays, emptied of the run's files
  with pytest.raises(RuntimeError):
    mbrl_jax.train(SMALL, out)
  assert out.is_dir() and sorted(p.name for p in out.iterdir() if p.name != ".lock") == []
