"""A sweep over several processes on JAX's multi-controller runtime (`jax.distributed`).

Every process runs the same command: the same plan, the same programs in the same order, each
stage one `jit` over the global mesh whose run axis spans every process's devices, so each
process steps only its own devices' runs (runner.py, layout.py). Metrics are gathered for every
process (`runner._host`), Orbax writes each process's shards of a checkpoint and commits the step
once all have written, and only process 0 writes the sweep's files (`is_primary`). On the CPU the
collectives are gloo's, so the path runs (and is tested) with several processes on one machine.
"""

from __future__ import annotations

import hashlib
import logging
from typing import Optional

import numpy as np

from mbrl_jax.configs import ConfigError

logger = logging.getLogger(__name__)


class ProcessLost(RuntimeError):
  """Another process of the job ended (killed, crashed) while this one needed it."""


def initialize(
  coordinator: Optional[str] = None, num_processes: Optional[int] = None, process_id: Optional[int] = None
):
  """`jax.distributed.initialize` (once per process; before any JAX computation), with gloo's CPU
  collectives. Without arguments JAX reads SLURM's, Open MPI's or its own environment variables
  (JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID). ConfigError naming a bad field."""
  import jax

  if jax.distributed.is_initialized():
    return
  given = [v is not None for v in (coordinator, num_processes, process_id)]
  if any(given) and not all(given):
    raise ConfigError("coordinator", "needs --coordinator HOST:PORT, --num-processes N and --process-id I together")
  if num_processes is not None and not (isinstance(num_processes, int) and num_processes >= 1):
    raise ConfigError("num_processes", "must be an integer >= 1", num_processes)
  if process_id is not None and not (isinstance(process_id, int) and 0 <= process_id < num_processes):
    raise ConfigError("process_id", f"must be in [0, {num_processes})", process_id)
  jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU devices of several processes
  # JAX's preemption service would take SIGTERM from interrupts.Watch (and a SIGTERM'd sweep then ran
  # on): the sweep's own safe points handle it, as in one process.
  jax.config.update("jax_enable_preemption_service", False)
  # A program read from the persistent compilation cache deadlocked in its first gloo collective
  # (tests/test_distributed.py, 2 processes on the CPU): every process compiles its programs.
  jax.config.update("jax_enable_compilation_cache", False)
  try:
    jax.distributed.initialize(coordinator, num_processes, process_id)
  except (RuntimeError, ValueError) as e:
    first = (str(e).strip().splitlines() or [type(e).__name__])[0][:300]
    raise ConfigError("coordinator", f"jax.distributed.initialize failed: {first}") from None
  logger.info(
    f"process {jax.process_index()} of {jax.process_count()}: {len(jax.local_devices())} local device(s), "
    f"{len(jax.devices())} in all"
  )


def process_index() -> int:
  import jax

  return jax.process_index()


def is_primary() -> bool:
  """Whether this process writes the sweep's files (process 0, or the only one)."""
  return process_index() == 0


def gather(values: np.ndarray) -> np.ndarray:
  """[...] on each process -> [P, ...] on every process (P = 1: as it is, stacked)."""
  import jax

  values = np.asarray(values)
  if jax.process_count() == 1:
    return values[None]
  from jax.experimental import multihost_utils

  try:
    return np.asarray(multihost_utils.process_allgather(values))
  except Exception as e:
    raise lost(e) from e


def check_same(text: str, what: str, field: str) -> None:
  """Refuses (ConfigError `field`) where another process holds other `text` (its plan, say)."""
  digest = np.frombuffer(hashlib.sha256(text.encode()).digest()[:8], np.int64)
  digests = gather(digest)[:, 0]
  other = [i for i, d in enumerate(digests) if d != digests[0]]
  if other:
    raise ConfigError(
      field,
      f"process {other[0]}'s {what} differs from process 0's: run the same command (preset, studies, "
      "--vary, --seeds, --set) on every process",
    )


def from_primary(value: str, choices) -> str:
  """Process 0's `value` (one of `choices`) on every process: a choice each might make otherwise."""
  return choices[int(gather(np.asarray(list(choices).index(value), np.int32))[0])]


def agreed(fn):
  """`fn()`, where every process learns whether any failed: with several processes a refusal on
  one (a bad argument, a held lock, another plan) would leave the others waiting in their first
  collective, so each raises (its own error, or one naming the other process's)."""
  import jax

  try:
    result, failed = fn(), None
  except Exception as e:
    result, failed = None, e
  if jax.process_count() > 1 and any_process(failed is not None) and failed is None:
    raise ConfigError("plan", "another process of the job refused the sweep (its own message says why)")
  if failed is not None:
    raise failed
  return result


def any_process(flag: bool) -> bool:
  """Whether `flag` holds on any process (a stop that every process must take at the same point)."""
  return bool(np.any(gather(np.asarray(flag))))


def lost(e: BaseException) -> BaseException:
  """`e` as ProcessLost where it is a collective that lost its peer, else `e`. By its text: gloo's
  and the coordination service's failures reach Python as JaxRuntimeError / ValueError with no
  errno or status code of their own."""
  import jax

  text = str(e)
  if jax.process_count() > 1 and any(s in text for s in ("Connection closed by peer", "Connection reset", "heartbeat")):
    others = [i for i in range(jax.process_count()) if i != jax.process_index()]
    who = f"process {others[0]}" if len(others) == 1 else f"one of processes {others}"
    return ProcessLost(
      f"{who} of this {jax.process_count()}-process job was lost (its connection closed); the committed "
      "checkpoints are intact: run the same command again on every process"
    )
  return e
