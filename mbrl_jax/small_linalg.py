"""Cholesky factor and solve for tiny matrices as plain XLA ops, for MJX's solver on accelerators.

MJX factors HalfCheetah's 9x9 mass matrix and Newton Hessian with `jax.scipy.linalg.cho_factor`,
which on a GPU is a cuSOLVER/cuBLAS library call per factor and per triangular solve: for a batch
of tiny matrices each call is a launch-bound kernel sequence that XLA cannot fuse with its
neighbours. Unrolled over the (static) size, the same algorithm is a few fusable element-wise ops.

`patched()` makes `jax.scipy.linalg.cho_factor` / `cho_solve` the unrolled versions for the thread
that traces inside it (see `envs.core.with_small_linalg`). mujoco.mjx offers no hook for its linear
algebra (its solver calls `jax.scipy.linalg` by attribute), so this is the one place where a
library attribute is replaced: while any block is open, the attributes are dispatchers that give
the unrolled version only to a thread inside a block and the library's own to every other thread
(compile-ahead traces other programs concurrently); the library's functions are put back when the
last block closes.
"""

from __future__ import annotations

import contextlib
import threading

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

_ORIGINAL = (jsl.cho_factor, jsl.cho_solve)
_LOCK = threading.Lock()
_USERS = 0  # blocks open across threads: the dispatchers stay installed until the last one closes
_LOCAL = threading.local()  # .depth: blocks open in this thread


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


def _inside() -> bool:
  return getattr(_LOCAL, "depth", 0) > 0


def _dispatch_cho_factor(*args, **kwargs):
  return (cho_factor if _inside() else _ORIGINAL[0])(*args, **kwargs)


def _dispatch_cho_solve(*args, **kwargs):
  return (cho_solve if _inside() else _ORIGINAL[1])(*args, **kwargs)


@contextlib.contextmanager
def patched():
  """Within the block, this thread's `jax.scipy.linalg.cho_factor` / `cho_solve` are the unrolled
  versions; other threads keep the library's. Re-entrant; the library's attributes come back when
  the last open block (of any thread) closes."""
  global _USERS
  with _LOCK:
    _USERS += 1
    jsl.cho_factor, jsl.cho_solve = _dispatch_cho_factor, _dispatch_cho_solve
  _LOCAL.depth = getattr(_LOCAL, "depth", 0) + 1
  try:
    yield
  finally:
    _LOCAL.depth -= 1
    with _LOCK:
      _USERS -= 1
      if not _USERS:
        jsl.cho_factor, jsl.cho_solve = _ORIGINAL
