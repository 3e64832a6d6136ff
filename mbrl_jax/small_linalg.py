"""Cholesky factor and solve for tiny matrices as plain XLA ops, for MJX's solver on accelerators.

MJX factors HalfCheetah's 9x9 mass matrix and Newton Hessian with `jax.scipy.linalg.cho_factor`,
which on a GPU is a cuSOLVER/cuBLAS library call per factor and per triangular solve: for a batch
of tiny matrices each call is a launch-bound kernel sequence that XLA cannot fuse with its
neighbours. Unrolled over the (static) size, the same algorithm is a few fusable element-wise ops.

`patched()` swaps these in for `jax.scipy.linalg.cho_factor` / `cho_solve` while a function is
traced (see `envs.core.with_small_linalg`); nothing outside that trace sees the change.
"""

from __future__ import annotations

import contextlib
import threading

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

_ORIGINAL = (jsl.cho_factor, jsl.cho_solve)
_LOCK = threading.Lock()
_USERS = 0  # blocks open across threads (run_seeds traces stages concurrently): restore after the last


def cholesky_lower(a: jax.Array) -> jax.Array:
  """Lower Cholesky factor L (a = L L^T) of a symmetric positive definite [..., n, n]; NaN if not PD.

  Column by column; the sums over earlier columns are written as explicit products of columns so
  XLA sees element-wise ops (no reductions between them).
  """
  n = a.shape[-1]
  rows = jnp.arange(n)
  cols = []
  for j in range(n):
    v = a[..., :, j]
    for k in range(j):
      v = v - cols[k] * cols[k][..., j : j + 1]
    d = jnp.sqrt(v[..., j : j + 1])
    cols.append(jnp.where(rows >= j, v / d, 0.0))
  return jnp.stack(cols, axis=-1)


def _solve_lower(l: jax.Array, b: jax.Array, transpose: bool) -> jax.Array:
  """Solves L x = b (or L^T x = b); l [n, n], b [n, m]."""
  n = l.shape[-1]
  x = [None] * n
  order = range(n - 1, -1, -1) if transpose else range(n)
  for i in order:
    r = b[i]
    for k in range(i + 1, n) if transpose else range(i):
      r = r - (l[k, i] if transpose else l[i, k]) * x[k]
    x[i] = r / l[i, i]
  return jnp.stack(x)


def cho_factor(a, lower: bool = False, overwrite_a: bool = False, check_finite: bool = True):
  """`jax.scipy.linalg.cho_factor`'s contract: (factor, lower), the other triangle zero."""
  del overwrite_a, check_finite
  l = cholesky_lower(a)
  return (l if lower else jnp.swapaxes(l, -1, -2)), lower


def cho_solve(c_and_lower, b, overwrite_b: bool = False, check_finite: bool = True):
  """`jax.scipy.linalg.cho_solve`'s contract for an unbatched factor [n, n] and b [n] or [n, m]."""
  del overwrite_b, check_finite
  c, lower = c_and_lower
  if c.ndim != 2 or b.ndim not in (1, 2):
    return _ORIGINAL[1](c_and_lower, b)
  l = c if lower else c.T
  b2 = b[:, None] if b.ndim == 1 else b
  x = _solve_lower(l, _solve_lower(l, b2, transpose=False), transpose=True)
  return x[:, 0] if b.ndim == 1 else x


@contextlib.contextmanager
def patched():
  """Within the block, `jax.scipy.linalg.cho_factor` / `cho_solve` are the unrolled versions.

  Re-entrant and thread-safe: the library versions come back when the last open block closes.
  """
  global _USERS
  with _LOCK:
    _USERS += 1
    jsl.cho_factor, jsl.cho_solve = cho_factor, cho_solve
  try:
    yield
  finally:
    with _LOCK:
      _USERS -= 1
      if not _USERS:
        jsl.cho_factor, jsl.cho_solve = _ORIGINAL
