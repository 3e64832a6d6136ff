"""Trajectory sampling (PETS): how the planner's particles use an ensemble's members.

`make_dynamics_fn(model)` returns the keyed dynamics function the planners take,
(params, obs [N, O], action [N, A], key) -> next obs [N, O], for the config's propagation:

- 'expectation': every particle moves to the members' mean prediction (the paper's ensemble; for a
  probabilistic ensemble, the elites' mean of means). Deterministic: the key is unused.
- 'ts_inf': the N rows are E' equal blocks and member e always predicts block e. The planner lays
  particles out particle-major (row p * K + k), so with P a multiple of E' every candidate has
  P / E' particles of each member, each keeping its member for the whole horizon.
- 'ts1': the same blocks after a fresh random permutation of the rows every step (undone after
  the prediction), so a particle's member changes every step.

A probabilistic ensemble's TS modes also sample its Gaussian: mean + std * N(0, 1).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def member_of_rows(propagation: str, num_rows: int, members: int, key: jax.Array) -> jax.Array:
  """[N] the member that predicts each row at one step (what `make_dynamics_fn` does, for tests)."""
  block = jnp.arange(num_rows) // (num_rows // members)
  if propagation == "ts1":
    perm = jax.random.permutation(key, num_rows)
    return jnp.zeros((num_rows,), jnp.int32).at[perm].set(block.astype(jnp.int32))
  return block.astype(jnp.int32)


def mean_dynamics_fn(model):
  """(params, obs, action, key) -> the members' mean prediction (the key goes unused)."""

  def expectation(params, obs, action, key):
    del key
    return model.predict(params, obs, action)

  return expectation


def make_dynamics_fn(model):
  """The planners' keyed dynamics function for `model` (deterministic or probabilistic)."""
  propagation = model.config.propagation
  members = model.config.planning_members
  probabilistic = model.config.kind == "pe"  # Gaussian heads: TS modes also sample them

  if propagation == "expectation":
    return mean_dynamics_fn(model)

  def blocks(params, obs, action, key):
    perm_key, noise_key = jax.random.split(key)
    if propagation == "ts1":
      perm = jax.random.permutation(perm_key, obs.shape[0])
      obs, action = obs[perm], action[perm]
    mean, std = model.member_predictions(params, obs, action, members)
    nxt = mean + std * jax.random.normal(noise_key, mean.shape, mean.dtype) if probabilistic else mean
    if propagation == "ts1":
      nxt = jnp.zeros_like(nxt).at[perm].set(nxt)
    return nxt

  blocks.members = members  # evaluate_sequences checks that P particles split evenly over them
  return blocks
