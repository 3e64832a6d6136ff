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
  again = mbrl_jax.train(None, out, resume=True, log=lambda s: None)
  assert time_free(again.history) == time_free(result.history)
  with pytest.raises(ValueError, match="config"):
    mbrl_jax.train(mbrl_jax.replace(SMALL, seed=5), out, resume=True, log=lambda s: None)
  with pytest.raises(ValueError, match="already holds a run"):
    mbrl_jax.train(SMALL, out, log=lambda s: None)
