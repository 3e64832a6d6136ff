"""Fixed-capacity transition datasets as pytrees: D_RAND, D_RL and their aggregation.

Capacities are static (they follow from the config), so adding data never changes a shape and
the whole Algorithm-1 iteration compiles once.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct


class Transitions(NamedTuple):
  """A batch of real transitions; leading axes are [T, N] from rollouts or [M] once flattened."""

  obs: jax.Array  # [..., O]
  action: jax.Array  # [..., A]
  next_obs: jax.Array  # [..., O]
  reward: jax.Array  # [...], the simulator's reward
  alive: Any = None  # [...] bool, the episode had not ended before this step (None: it never ends)


@struct.dataclass
class Dataset:
  """A ring buffer of `capacity` transitions.

  Attributes:
    obs, action, next_obs: [C, O], [C, A], [C, O].
    is_val: [C] bool, held out from training for the validation loss.
    size: scalar int32, number of filled slots.
    cursor: scalar int32, next slot to write.
  """

  obs: jax.Array
  action: jax.Array
  next_obs: jax.Array
  is_val: jax.Array
  size: jax.Array
  cursor: jax.Array

  @property
  def capacity(self) -> int:
    return self.obs.shape[0]

  @property
  def valid(self) -> jax.Array:
    """[C] bool: slots holding data."""
    return jnp.arange(self.capacity) < self.size


def empty(capacity: int, obs_dim: int, action_dim: int) -> Dataset:
  return Dataset(
    obs=jnp.zeros((capacity, obs_dim), jnp.float32),
    action=jnp.zeros((capacity, action_dim), jnp.float32),
    next_obs=jnp.zeros((capacity, obs_dim), jnp.float32),
    is_val=jnp.zeros((capacity,), bool),
    size=jnp.zeros((), jnp.int32),
    cursor=jnp.zeros((), jnp.int32),
  )


def resized(ds: Dataset, capacity: int) -> Dataset:
  """The dataset with room for `capacity` >= its capacity transitions: zero slots appended, and a
  full dataset's cursor (wrapped to 0) moved to the first new slot, as if it had been this big."""
  pad = capacity - ds.capacity
  if pad < 0:
    raise ValueError(f"capacity: cannot shrink a dataset of {ds.capacity} to {capacity}")
  grow = lambda x: jnp.concatenate([x, jnp.zeros((pad,) + x.shape[1:], x.dtype)])
  cursor = jnp.where(ds.size == ds.capacity, ds.size, ds.cursor).astype(jnp.int32)
  return ds.replace(
    obs=grow(ds.obs), action=grow(ds.action), next_obs=grow(ds.next_obs), is_val=grow(ds.is_val), cursor=cursor
  )


def flatten(t: Transitions) -> Transitions:
  """[T, N, ...] -> [T * N, ...]."""
  return jax.tree.map(lambda x: x.reshape((-1,) + x.shape[2:]), t)


def add(ds: Dataset, t: Transitions, key: jax.Array, val_fraction: float) -> Dataset:
  """Writes M flat transitions at the cursor (wrapping), marking a random `val_fraction` as held out;
  with `t.alive`, only the live ones count (the steps after an episode ended are dropped).

  Args:
    ds: dataset with capacity C >= M.
    t: Transitions with [M, ...] fields.
    key: PRNG key for the validation split.
    val_fraction: probability that a transition is held out.
  """
  m = t.obs.shape[0]
  if m > ds.capacity:
    raise ValueError(f"cannot add {m} transitions to a dataset of capacity {ds.capacity}")
  idx = (ds.cursor + jnp.arange(m)) % ds.capacity
  is_val = jax.random.uniform(key, (m,)) < val_fraction
  count = m
  if t.alive is not None:
    # The live transitions first, in their order; size and cursor advance by the live ones. The
    # dead ones go to an index past the end, which the scatter drops: in a full ring the slots
    # after the live ones still hold counted transitions.
    count = jnp.sum(t.alive.astype(jnp.int32))
    order = jnp.argsort(~t.alive, stable=True)
    t = jax.tree.map(lambda x: x[order], t._replace(alive=None))
    idx = jnp.where(jnp.arange(m) < count, idx, ds.capacity)
  return ds.replace(
    obs=ds.obs.at[idx].set(t.obs, mode="drop"),
    action=ds.action.at[idx].set(t.action, mode="drop"),
    next_obs=ds.next_obs.at[idx].set(t.next_obs, mode="drop"),
    is_val=ds.is_val.at[idx].set(is_val, mode="drop"),
    size=jnp.minimum(ds.size + count, ds.capacity).astype(jnp.int32),
    cursor=((ds.cursor + count) % ds.capacity).astype(jnp.int32),
  )


def clear(ds: Dataset) -> Dataset:
  """Forgets the contents (no-aggregation ablation) without changing shapes."""
  return ds.replace(size=jnp.zeros((), jnp.int32), cursor=jnp.zeros((), jnp.int32))


class TrainingView(NamedTuple):
  """D_RAND and D_RL side by side, with per-slot sampling weights."""

  obs: jax.Array  # [C, O]
  action: jax.Array  # [C, A]
  next_obs: jax.Array  # [C, O]
  train_weight: jax.Array  # [C] float, unnormalized sampling weight (0 = never sampled)
  val_mask: jax.Array  # [C] bool


def training_view(d_rand: Dataset, d_rl: Dataset, rl_fraction: Any) -> TrainingView:
  """Concatenates the two datasets and weights them for minibatch sampling.

  With rl_fraction None (or a NaN array) every training transition is equally likely; otherwise a
  minibatch draws rl_fraction of its samples from D_RL in expectation (all from D_RAND while D_RL
  is empty). An array rl_fraction lets runs with different shares pack into one program.
  """
  cat = lambda a, b: jnp.concatenate([a, b], axis=0)
  train_rand = (d_rand.valid & ~d_rand.is_val).astype(jnp.float32)
  train_rl = (d_rl.valid & ~d_rl.is_val).astype(jnp.float32)
  if rl_fraction is not None:
    fraction = jnp.asarray(rl_fraction, jnp.float32)
    n_rand = jnp.maximum(jnp.sum(train_rand), 1.0)
    n_rl = jnp.sum(train_rl)
    has_rl = n_rl > 0
    uniform = jnp.isnan(fraction)
    train_rand = jnp.where(uniform, train_rand, train_rand * jnp.where(has_rl, (1.0 - fraction) / n_rand, 1.0 / n_rand))
    train_rl = jnp.where(uniform, train_rl, train_rl * jnp.where(has_rl, fraction / jnp.maximum(n_rl, 1.0), 0.0))
  return TrainingView(
    obs=cat(d_rand.obs, d_rl.obs),
    action=cat(d_rand.action, d_rl.action),
    next_obs=cat(d_rand.next_obs, d_rl.next_obs),
    train_weight=cat(train_rand, train_rl),
    val_mask=cat(d_rand.valid & d_rand.is_val, d_rl.valid & d_rl.is_val),
  )
