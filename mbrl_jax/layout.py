"""How R runs are laid out for one program: a 1-D device mesh over a run axis, padding to the
devices, the batched (`jit(vmap)`) stages with their shardings, and arrays placed on the mesh.

`runner.py` runs a `Program`; a sweep makes one per group of runs whose configs share a program
(`configs.program_config`).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple, Optional, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from mbrl_jax import configs, mbrl
from mbrl_jax.configs import MBRLConfig

RUN_AXIS = "runs"


def run_mesh(num_runs: int, devices: Optional[Sequence[Any]] = None) -> Mesh:
  """A 1-D mesh over min(num_runs, len(devices)) devices (default: every device of every process)."""
  devices = list(jax.devices() if devices is None else devices)
  return Mesh(np.asarray(devices[: max(1, min(num_runs, len(devices)))]), (RUN_AXIS,))


def run_sharding(mesh: Mesh) -> NamedSharding:
  """Arrays split along their leading (run) axis over the mesh."""
  return NamedSharding(mesh, PartitionSpec(RUN_AXIS))


def padded_runs(num_runs: int, mesh: Mesh) -> int:
  """Runs in the program: num_runs rounded up to a multiple of the mesh's devices."""
  return -(-num_runs // mesh.size) * mesh.size


class Stages(NamedTuple):
  """The five stages of Algorithm 1, each `jit(vmap(stage))` over the run axis."""

  init: Any
  train: Any
  collect: Any
  evaluate: Any
  aggregate: Any


@functools.lru_cache(maxsize=32)
def batched_stages(stages: mbrl.MBRL, mesh: Mesh) -> Stages:
  """`jit(vmap(stage))` over a leading run axis for init, train, collect, evaluate, aggregate.

  Every argument and result is sharded on its leading (run) axis over `mesh`. Cached per set of
  stages and mesh, so a run resumed (or repeated) in the same process, and a program compiled
  ahead by `compile_ahead`, reuse the compiled programs instead of tracing and compiling again.
  """
  sharding = run_sharding(mesh)
  batched = lambda f: jax.jit(jax.vmap(f), in_shardings=sharding, out_shardings=sharding)
  return Stages(
    batched(stages.init),
    batched(stages.train),
    batched(stages.collect),
    batched(stages.evaluate),
    batched(stages.aggregate),
  )


@functools.lru_cache(maxsize=8)
def key_chain(mesh: Mesh):
  """`mbrl.next_iteration_keys` with its keys kept on the mesh's run axis."""
  sharding = run_sharding(mesh)
  return jax.jit(mbrl.next_iteration_keys, in_shardings=sharding, out_shardings=sharding)


class Program(NamedTuple):
  """R runs that share one compiled program (configs.program_config), laid out for a mesh."""

  runs: tuple  # the R real runs' configs
  stages: mbrl.MBRL
  mesh: Mesh
  num_padded: int  # R rounded up to the mesh's devices
  keys: jax.Array  # [R_pad, 2] root keys
  hparams: mbrl.RunParams  # [R_pad] each field

  @property
  def batched(self) -> Stages:
    return batched_stages(self.stages, self.mesh)


def make_program(runs: Sequence[MBRLConfig], devices: Optional[Sequence[Any]] = None) -> Program:
  """Lays out runs with equal program configs (and decided predict dtypes) for a mesh of devices."""
  runs = tuple(runs)
  if not runs:
    raise ValueError("runs: a program needs at least one run")
  program = configs.program_config(runs[0])
  for c in runs[1:]:
    if configs.program_config(c) != program:
      raise ValueError(
        "runs: these configs differ in fields that shape the program (only "
        f"{', '.join(configs.PACKED_FIELDS)} may differ within one program)"
      )
  if program.dynamics.predict_dtype == "auto":
    raise ValueError("dynamics.predict_dtype: 'auto' is decided before the runs are packed (precision.resolve)")
  mesh = run_mesh(len(runs), devices)
  padded = runs + (runs[-1],) * (padded_runs(len(runs), mesh) - len(runs))
  hparams = jax.tree.map(lambda *xs: np.stack(xs), *[mbrl.run_params(c) for c in padded])
  return Program(
    runs=runs,
    stages=mbrl.make_mbrl(program),
    mesh=mesh,
    num_padded=len(padded),
    keys=mbrl.root_keys([c.seed for c in padded]),
    hparams=hparams,
  )


def place(program: Program, tree: Any) -> Any:
  """Puts [R_pad, ...] arrays on the program's mesh, split along the run axis."""
  sharding = run_sharding(program.mesh)

  def place(x):
    x = np.asarray(x)  # once, not once per shard
    return jax.make_array_from_callback(x.shape, sharding, lambda i: x[i])

  return jax.tree.map(place, tree)
