"""Orbax checkpoints of a run: arrays (model, optimizer, normalizer, datasets, PRNG key, iteration)
plus the config and the metrics history as JSON, one step per Algorithm-1 iteration.

Orbax writes each step to a temporary directory and renames it when complete, so `latest_step()`
never returns a half-written checkpoint of a killed run.
"""

from __future__ import annotations

import contextlib
import errno
import gc
import logging
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any, Optional

import jax
import numpy as np
import orbax.checkpoint as ocp

from mbrl_jax import configs, layout, mbrl
from mbrl_jax.configs import MBRLConfig

logger = logging.getLogger(__name__)


def _is_late_callback(unraisable) -> bool:
  """Whether an unraisable exception is the aftermath of a failed Orbax operation (see below)."""
  exc = unraisable.exc_value
  if isinstance(exc, RuntimeError) and str(exc) == "Event loop is closed":
    return True
  # An abandoned read: Python closes the pending coroutine (GeneratorExit at its await), and Orbax's
  # `except BaseException` around that await re-raises it as an Exception, which close() can only report.
  code = getattr(unraisable.object, "cr_code", None)
  return (
    code is not None
    and f"{os.sep}orbax{os.sep}" in code.co_filename
    and isinstance(getattr(exc, "__cause__", None), GeneratorExit)
  )


@contextlib.contextmanager
def _drained_on_failure():
  """Keeps a failed Orbax read or write to its one exception.

  When one TensorStore operation of a step fails (a truncated file, a full disk), Orbax raises and
  closes its event loop while the step's other operations are still in flight; each of those, as
  it completes, calls back into the closed loop, and every callback's RuntimeError('Event loop is
  closed') reaches `sys.unraisablehook`, as does each read coroutine left pending, when Python
  closes it: hundreds of tracebacks on the terminal after the one line that says what failed.
  While an operation runs, and after a failure until its stragglers have come in (milliseconds for
  local files; at most 2 s) and the abandoned coroutines are collected, those errors, and only
  those, are dropped; anything else goes to the hook that was there, which is put back afterwards."""
  previous = sys.unraisablehook
  last = [0.0]

  def hook(unraisable):
    if _is_late_callback(unraisable):
      last[0] = time.monotonic()
      return
    previous(unraisable)

  # Only the main thread swaps the hook: a save or restore on a helper thread leaves it alone.
  swap = threading.current_thread() is threading.main_thread()
  if swap:
    sys.unraisablehook = hook
  try:
    yield
  except BaseException:
    if swap:
      start = last[0] = time.monotonic()
      while time.monotonic() - last[0] < 0.2 and time.monotonic() - start < 2.0:
        time.sleep(0.02)
      gc.collect()  # coroutines held in reference cycles (tasks, tracebacks) are closed now, not later
    raise
  finally:
    if swap:
      sys.unraisablehook = previous


def _os_error(e: BaseException) -> Optional[OSError]:
  """The first OSError with an errno in `e`'s chain of causes (Orbax re-raises them as its own)."""
  seen = set()
  while e is not None and id(e) not in seen:
    if isinstance(e, OSError) and e.errno:
      return e
    seen.add(id(e))
    e = e.__cause__ or e.__context__
  return None


class Checkpointer:
  """One CheckpointManager per run directory; `state` is any pytree of arrays."""

  def __init__(self, directory: Path, max_to_keep: Optional[int] = None):
    self.directory = Path(directory).absolute()  # orbax needs absolute paths
    self._manager = ocp.CheckpointManager(
      self.directory,
      options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True),
      item_handlers={
        "state": ocp.StandardCheckpointHandler(),
        "config": ocp.JsonCheckpointHandler(),
        "metrics": ocp.JsonCheckpointHandler(),
      },
    )

  def save(self, step: int, state: Any, config: MBRLConfig, metrics: Any) -> None:
    with _drained_on_failure():
      self._manager.save(
        step,
        args=ocp.args.Composite(
          state=ocp.args.StandardSave(state),
          config=ocp.args.JsonSave(config.to_dict()),
          metrics=ocp.args.JsonSave(metrics),
        ),
      )

  def commit(self, step: int, state: Any, config: MBRLConfig, metrics: Any) -> None:
    """`save` and wait until the step is committed. A failed write raises OSError naming the step,
    with the cause's errno where Orbax wrapped an OS error (disk full, permissions) in its own types."""
    try:
      self.save(step, state, config, metrics)
      self.wait()
    except Exception as e:
      cause = _os_error(e)
      code = cause.errno if cause is not None else errno.EIO
      why = os.strerror(code) if cause is not None else (str(e).strip().splitlines() or [type(e).__name__])[0][:200]
      raise OSError(code, f"checkpoint {step} did not commit ({why})", str(self.directory / str(step))) from e

  def latest_step(self) -> Optional[int]:
    return self._manager.latest_step()

  def all_steps(self) -> list:
    return list(self._manager.all_steps())

  def restore(self, step: int, like: Any, sharding: Any = None):
    """Restores (state, metrics JSON) of `step`; `like` is a pytree (or its `jax.eval_shape`) of the
    state's structure, without which NamedTuples and dataclasses would come back as dicts.

    Every array lands on this process's first device whatever the checkpoint's saved sharding
    names: a run directory made on a CPU resumes, renders and distils on a GPU and back (Orbax
    would otherwise refuse the other platform's topology). With `sharding` (several processes:
    the run axis over the global mesh), each process reads its own shards only."""
    device = sharding or jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=device), like)
    with _drained_on_failure():
      out = self._manager.restore(
        step,
        args=ocp.args.Composite(
          state=ocp.args.StandardRestore(abstract), config=ocp.args.JsonRestore(), metrics=ocp.args.JsonRestore()
        ),
      )
    return out.state, out.metrics

  def array_shapes(self, step: int) -> list:
    """Sorted (shape, dtype) of every array saved in `step`'s state (from its metadata alone)."""
    with _drained_on_failure():
      tree = self._manager.item_metadata(step)["state"]
    return sorted((tuple(m.shape), str(m.dtype)) for m in jax.tree.leaves(tree))

  def restore_metrics(self, step: int) -> Any:
    with _drained_on_failure():
      out = self._manager.restore(step, args=ocp.args.Composite(metrics=ocp.args.JsonRestore()))
    return out.metrics

  def reload(self) -> None:
    """Re-reads the directory (after a step was moved away)."""
    self._manager.reload()

  def wait(self) -> None:
    with _drained_on_failure():
      self._manager.wait_until_finished()

  def close(self) -> None:
    with _drained_on_failure():
      self._manager.wait_until_finished()
      self._manager.close()


# --- resuming a run directory: the newest intact step, damaged ones set aside ---------------------


class ConfigMismatch(configs.ConfigError):
  """The run directory's checkpoints were written with another config (field 'config')."""

  def __init__(self, message: str):
    super().__init__("config", message)


def step_stages(meta: dict, default: mbrl.MBRL) -> mbrl.MBRL:
  """The stages whose state a step holds (`meta`: its metrics JSON): those of the runs it saved (a
  run extended since has a smaller D_RL there), else `default`."""
  if "runs" not in meta:
    return default
  return mbrl.make_mbrl(configs.program_config(MBRLConfig.from_dict(meta["runs"][0])))


def restore_runs(ckpt, step: int, stages: mbrl.MBRL) -> tuple:
  """((state, key) of the step's real runs, its metrics JSON), on this process's first device, with
  the shapes the step was written with (`step_stages`; `stages` where it records no runs).

  The checkpoint may hold padding runs (a program sharded over more devices); they are dropped.
  """
  meta = ckpt.restore_metrics(step)
  stages = step_stages(meta, stages)
  num_runs = len(meta["seeds"])
  (state, key), saved = ckpt.restore(step, mbrl.checkpoint_like(stages, meta.get("padded", num_runs)))
  return jax.tree.map(lambda x: x[:num_runs], (state, key)), saved


def restore_newest_intact(ckpt, program: "layout.Program", out_dir: Path, stages_of=None):
  """(step, (state, key) laid out for `program`, metrics) of the newest checkpoint that restores, or None.

  A step that fails to restore (truncated or missing files) is reported with its step and moved to
  out_dir/corrupt/ (nothing is deleted), so the run continues from the one before it. A checkpoint
  written on another number of devices (other padding) restores too. `stages_of(step)`: the stages
  whose state a step holds (default: the program's; another where the run was extended since).
  """
  failed = None  # the step set aside before this one
  for step in sorted(ckpt.all_steps(), reverse=True):
    try:
      stages = program.stages if stages_of is None else stages_of(step)
    except Exception:  # its metrics JSON unreadable: the restore below reports the damage
      stages = program.stages
    want = sorted((tuple(x.shape[1:]), str(x.dtype)) for x in jax.tree.leaves(mbrl.checkpoint_like(stages, 1)))
    try:
      saved_shapes = sorted((shape[1:], dtype) for shape, dtype in ckpt.array_shapes(step))
    except Exception:  # unreadable metadata: the restore below reports the damage
      saved_shapes = want
    if saved_shapes != want:
      differ = sum(a != b for a, b in zip(saved_shapes, want)) + abs(len(saved_shapes) - len(want))
      raise ConfigMismatch(
        f"the arrays in {ckpt.directory}/{step} do not have the shapes config.json gives "
        f"({differ} differ): config.json was changed after the run started"
      )
    try:
      if jax.process_count() > 1:
        (state, key), saved = _restore_sharded(ckpt, step, stages, program)
      else:
        (state, key), saved = restore_runs(ckpt, step, stages)
    except ConfigMismatch:
      raise
    except Exception as e:  # Orbax raises many types for damaged files
      reason = f"{type(e).__name__}: {str(e).strip().splitlines()[0][:200] if str(e).strip() else ''}"
      if jax.process_count() > 1:  # every process reads the step: none moves it under the others
        raise OSError(
          errno.EIO, f"checkpoint {step} does not restore ({reason}); move it aside and run again", str(ckpt.directory)
        ) from e
      if failed is not None:  # two in a row: more likely this machine than the files; move nothing more
        raise OSError(
          errno.EIO,
          f"checkpoints {step} and {failed} both fail to restore ({reason}); left in place",
          str(ckpt.directory),
        ) from e
      set_aside(out_dir, ckpt.directory / str(step), step, reason)
      failed = step
      ckpt.reload()
      continue
    if jax.process_count() > 1:  # laid out already, padding included (_restore_sharded)
      return step, (state, key), saved
    if jax.tree.leaves(state)[0].shape[0] != len(program.runs):
      raise ConfigMismatch(
        f"checkpoint {step} in {ckpt.directory} holds {jax.tree.leaves(state)[0].shape[0]} "
        f"runs, not {len(program.runs)}: resume with the same runs"
      )
    pad = program.num_padded - len(program.runs)
    tree = jax.tree.map(lambda x: np.concatenate([np.asarray(x)] + [np.asarray(x[-1:])] * pad), (state, key))
    return step, layout.place(program, tree), saved
  return None


def _restore_sharded(ckpt, step: int, stages: mbrl.MBRL, program: "layout.Program") -> tuple:
  """Several processes: ((state, key) padded and laid out for `program`, metrics JSON), each process
  reading its own runs' shards. The step must have been written with the same padding (the same
  number of devices in all)."""
  meta = ckpt.restore_metrics(step)
  if len(meta["seeds"]) != len(program.runs):
    raise ConfigMismatch(
      f"checkpoint {step} in {ckpt.directory} holds {len(meta['seeds'])} runs, not {len(program.runs)}"
    )
  if meta.get("padded", len(meta["seeds"])) != program.num_padded:
    raise ConfigMismatch(
      f"checkpoint {step} in {ckpt.directory} was written padded to {meta.get('padded', len(meta['seeds']))} runs, "
      f"not {program.num_padded}: resume on as many devices (processes x local devices) as it started on"
    )
  return ckpt.restore(step, mbrl.checkpoint_like(stages, program.num_padded), layout.run_sharding(program.mesh))


def damaged_metrics(directory: Path) -> list:
  """Steps under `directory` whose committed metrics JSON is unreadable (truncated, edited)."""
  import json

  bad = []
  for step_dir in sorted(Path(directory).glob("[0-9]*")):
    if not step_dir.name.isdigit():  # Orbax's temporary directories of an unfinished write
      continue
    f = step_dir / "metrics" / "metrics"
    if f.is_file():
      try:
        json.loads(f.read_text())
      except (ValueError, UnicodeDecodeError):
        bad.append(int(step_dir.name))
  return bad


def set_aside(out_dir: Path, step_dir: Path, step: int, reason: str) -> None:
  """Moves a damaged checkpoint step to out_dir/corrupt/ (nothing is deleted) and says so."""
  aside = out_dir / "corrupt" / f"{step}-{int(time.time())}"
  aside.parent.mkdir(parents=True, exist_ok=True)
  step_dir.rename(aside)
  logger.info(f"checkpoint {step} is damaged ({reason}); moved to {aside}, trying the one before")
