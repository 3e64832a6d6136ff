"""A fixed-capacity ring buffer of SAC transitions that takes masked batches.

brax's `UniformSamplingQueue` inserts a static number of samples; the model's branched rollouts
end at predicted terminations and grow with the length schedule, so the live transitions of a
batch vary in number, and this buffer writes only those (the live ones first, as data.add does).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from mbrl_jax.mbpo.sac import Batch


@struct.dataclass
class Buffer:
  """`data`: a Batch with [C] leading fields; `size`, `cursor`: scalar int32."""

  data: Batch
  size: jax.Array
  cursor: jax.Array

  @property
  def capacity(self) -> int:
    return self.data.reward.shape[0]


def empty(capacity: int, obs_size: int, action_size: int) -> Buffer:
  z = lambda *shape: jnp.zeros((capacity, *shape), jnp.float32)  # noqa: E731
  data = Batch(obs=z(obs_size), action=z(action_size), reward=z(), discount=z(), next_obs=z(obs_size), truncation=z())
  return Buffer(data=data, size=jnp.zeros((), jnp.int32), cursor=jnp.zeros((), jnp.int32))


def add(buf: Buffer, batch: Batch, live: jax.Array) -> Buffer:
  """Writes the `live` [M] rows of `batch` ([M] leading, M <= capacity) at the cursor, wrapping."""
  m = batch.reward.shape[0]
  if m > buf.capacity:
    raise ValueError(f"cannot add {m} transitions to a buffer of capacity {buf.capacity}")
  order = jnp.argsort(~live, stable=True)  # the live rows first, in their order
  count = jnp.sum(live.astype(jnp.int32))
  # The dead rows go to an index past the end, which the scatter drops: nothing sampled is overwritten.
  idx = jnp.where(jnp.arange(m) < count, (buf.cursor + jnp.arange(m)) % buf.capacity, buf.capacity)
  data = jax.tree.map(lambda d, b: d.at[idx].set(b[order], mode="drop"), buf.data, batch)
  return Buffer(
    data=data,
    size=jnp.minimum(buf.size + count, buf.capacity).astype(jnp.int32),
    cursor=((buf.cursor + count) % buf.capacity).astype(jnp.int32),
  )


def sample(buf: Buffer, key: jax.Array, shape: tuple, newest=None) -> Batch:
  """Uniform draws (with replacement) of the filled slots, or of the `newest` (a scalar, traced or
  not) most recently written: fields [*shape, ...]. An empty buffer gives slot 0's zeros."""
  window = buf.size if newest is None else jnp.minimum(buf.size, newest)
  back = jax.random.randint(key, shape, 0, jnp.maximum(window, 1))
  idx = (buf.cursor - 1 - back) % buf.capacity  # the cursor's predecessors, newest first
  return jax.tree.map(lambda d: d[idx], buf.data)
