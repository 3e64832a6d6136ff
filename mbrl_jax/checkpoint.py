"""Orbax checkpoints of a run: arrays (model, optimizer, normalizer, datasets, PRNG key, iteration)
plus the config and the metrics history as JSON, one step per Algorithm-1 iteration.

Orbax writes each step to a temporary directory and renames it when complete, so `latest_step()`
never returns a half-written checkpoint of a killed run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import jax
import orbax.checkpoint as ocp

from mbrl_jax.configs import MBRLConfig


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
    self._manager.save(
      step,
      args=ocp.args.Composite(
        state=ocp.args.StandardSave(state),
        config=ocp.args.JsonSave(config.to_dict()),
        metrics=ocp.args.JsonSave(metrics),
      ),
    )

  def latest_step(self) -> Optional[int]:
    return self._manager.latest_step()

  def all_steps(self) -> list:
    return list(self._manager.all_steps())

  def restore(self, step: int, like: Any):
    """Restores (state, metrics JSON) of `step`; `like` is a pytree (or its `jax.eval_shape`) of the
    state's structure, without which NamedTuples and dataclasses would come back as dicts.

    Every array lands on this process's first device whatever the checkpoint's saved sharding
    names: a run directory made on a CPU resumes, renders and distils on a GPU and back (Orbax
    would otherwise refuse the other platform's topology)."""
    device = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=device), like)
    out = self._manager.restore(
      step,
      args=ocp.args.Composite(
        state=ocp.args.StandardRestore(abstract), config=ocp.args.JsonRestore(), metrics=ocp.args.JsonRestore()
      ),
    )
    return out.state, out.metrics

  def array_shapes(self, step: int) -> list:
    """Sorted (shape, dtype) of every array saved in `step`'s state (from its metadata alone)."""
    tree = self._manager.item_metadata(step)["state"]
    return sorted((tuple(m.shape), str(m.dtype)) for m in jax.tree.leaves(tree))

  def restore_config(self, step: int) -> MBRLConfig:
    out = self._manager.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore()))
    return MBRLConfig.from_dict(out.config)

  def restore_metrics(self, step: int) -> Any:
    out = self._manager.restore(step, args=ocp.args.Composite(metrics=ocp.args.JsonRestore()))
    return out.metrics

  def reload(self) -> None:
    """Re-reads the directory (after a step was moved away)."""
    self._manager.reload()

  def wait(self) -> None:
    self._manager.wait_until_finished()

  def close(self) -> None:
    self._manager.wait_until_finished()
    self._manager.close()
