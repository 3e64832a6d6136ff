"""Fit / normalize / denormalize as pure functions on an explicit state.

The paper normalizes network inputs and delta targets by their dataset mean and standard deviation;
dimensions that barely vary get std 1 so that their noise is not blown up.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp


class Normalizer(NamedTuple):
  mean: jax.Array  # [D]
  std: jax.Array  # [D], every entry >= eps (or exactly 1)


def identity(dim: int) -> Normalizer:
  return Normalizer(mean=jnp.zeros((dim,), jnp.float32), std=jnp.ones((dim,), jnp.float32))


def fit(x: jax.Array, weights: Optional[jax.Array] = None, eps: float = 1e-4) -> Normalizer:
  """Weighted mean / std over the leading axis.

  Args:
    x: [N, D] samples.
    weights: [N] non-negative weights (0 for unused slots of a fixed-capacity buffer); None = all 1.
    eps: std below eps is replaced by 1.
  Returns:
    Normalizer with [D] fields. With zero total weight it is the identity (mean 0, std 1).
  """
  if weights is None:
    weights = jnp.ones(x.shape[:1], x.dtype)
  w = weights.astype(x.dtype)[:, None]
  total = jnp.sum(w)
  safe_total = jnp.maximum(total, 1.0)
  mean = jnp.sum(w * x, axis=0) / safe_total
  var = jnp.sum(w * jnp.square(x - mean), axis=0) / safe_total
  std = jnp.sqrt(var)
  std = jnp.where(std < eps, 1.0, std)
  empty = total <= 0
  return Normalizer(mean=jnp.where(empty, 0.0, mean), std=jnp.where(empty, 1.0, std))


def normalize(n: Normalizer, x: jax.Array) -> jax.Array:
  """x: [..., D] -> [..., D]."""
  return (x - n.mean) / n.std


def denormalize(n: Normalizer, y: jax.Array) -> jax.Array:
  """y: [..., D] -> [..., D]."""
  return y * n.std + n.mean
