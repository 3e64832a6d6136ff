"""What every planner shares: the planner state, the plan's report and the scoring of sequences.

A planner scores candidate action sequences by rolling them through a dynamics function with
`lax.scan` over the horizon. With P particles per candidate (trajectory sampling, PETS) the K
candidates become K * P imagined rollouts laid out particle-major, row p * K + k for particle p of
candidate k, so a model that gives member e the e-th equal block of rows (models/propagation.py)
hands every candidate the same number of particles of each member. A candidate's score is the
mean of its particles' returns.

The rolled "observation" may be any pytree with a leading batch axis per leaf: an observation
array for a learned model, a simulator state for the oracle (planning/oracle.py).

A return that is NaN is not hidden: it reaches `PlanInfo.best_return`, which the run checks.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

# (params, obs [N, O], action [N, A], key) -> next obs [N, O]; the key is mandatory (a
# deterministic model ignores it).
DynamicsFn = Callable[..., Any]
RewardFn = Callable[[Any, jax.Array, Any], jax.Array]  # (obs [N, ...], action [N, A], next_obs) -> [N]


class PlannerState(NamedTuple):
  """Carried between control steps (one per env; vmap it for a batch).

  `mean` is the warm start: the unexecuted tail of the last plan shifted by one step (random
  shooting: its best sequence's tail, which it does not read; CEM / iCEM / MPPI start from it).
  `elites` are iCEM's kept elite sequences, shifted likewise ([0, H, A] for the others).
  `low` / `high` are the env's action box.
  """

  mean: jax.Array  # [H, A]
  elites: jax.Array  # [M, H, A]
  last_action: jax.Array  # [A] the action executed last (MPPI's smoothing starts from it)
  low: jax.Array  # [A]
  high: jax.Array  # [A]


class PlanInfo(NamedTuple):
  best_return: jax.Array  # scalar: best predicted H-step return sampled (NaN if any score was NaN)
  mean_return: jax.Array  # scalar: mean predicted return over the last round's candidates


TerminationFn = Callable[[Any, jax.Array, Any], jax.Array]


class _HorizonCarry(NamedTuple):
  obs: Any  # [N, ...] pytree
  ret: jax.Array  # [N]
  alive: Any = None  # [N] bool: not predicted to have terminated yet (None: the env never terminates)


def init_planner_state(config: Any, action_dim: int, low: Any = -1.0, high: Any = 1.0) -> PlannerState:
  """The state before the first control step: a zero-centred (box-centred) warm start.

  Args:
    config: any planner config (its horizon and kept-elite count fix the shapes).
    action_dim: A.
    low, high: the action box, scalars or [A] (the env's: `envs.action_bounds`).
  """
  low = jnp.broadcast_to(jnp.asarray(low, jnp.float32), (action_dim,))
  high = jnp.broadcast_to(jnp.asarray(high, jnp.float32), (action_dim,))
  h = config.horizon
  return PlannerState(
    mean=jnp.broadcast_to(0.5 * (low + high), (h, action_dim)),
    elites=jnp.broadcast_to(0.5 * (low + high), (num_kept_elites(config), h, action_dim)),
    last_action=0.5 * (low + high),
    low=low,
    high=high,
  )


def num_elites(config: Any, population: int) -> int:
  """Elites of a CEM-family round of `population` samples (at least 2, so a std exists)."""
  return max(2, min(population, int(round(config.elite_fraction * config.num_candidates))))


def num_kept_elites(config: Any) -> int:
  """iCEM's elites carried over to the next round and control step (0 for other planners)."""
  fraction = getattr(config, "keep_elites_fraction", 0.0)
  return int(round(fraction * num_elites(config, config.num_candidates))) if fraction else 0


def shift(seq: jax.Array, fill: jax.Array) -> jax.Array:
  """[..., H, A] -> the same one step later: drop step 0, append `fill` [A]."""
  fill = jnp.broadcast_to(fill, seq[..., :1, :].shape).astype(seq.dtype)
  return jnp.concatenate([seq[..., 1:, :], fill], axis=-2)


def evaluate_sequences(
  dynamics_fn: DynamicsFn,
  reward_fn: RewardFn,
  params: Any,
  obs: Any,
  actions: jax.Array,
  key: jax.Array | None = None,
  num_particles: int = 1,
  unroll: int = 1,
  termination_fn: TerminationFn | None = None,
) -> jax.Array:
  """Predicted return of each sequence from `obs`, averaged over `num_particles` rollouts.

  Args:
    dynamics_fn: (params, obs [N, ...], action [N, A], key) -> next obs.
    obs: start observation [O] (or a pytree of unbatched leaves).
    actions: [K, H, A] action sequences.
    key: PRNG key of the model's sampling (one per horizon step is split from it); None for a
      deterministic model.
    num_particles: P, rollouts per sequence (rows p * K + k).
    unroll: horizon steps per loop iteration (`lax.scan`'s unroll); the result does not depend on it.
    termination_fn: (obs, action, next_obs) -> [N] bool, the env's done; a trajectory predicted to
      terminate earns nothing after the step that ends it (mbrl-lib's convention). None: never.
  Returns:
    [K] mean over particles of the sum of rewards along each imagined trajectory.
  """
  members = getattr(dynamics_fn, "members", 1)  # trajectory sampling's member blocks
  if num_particles % members:
    raise ValueError(
      f"num_particles: {num_particles} particles do not split evenly over {members} members "
      "(each candidate would get an uneven mix); use a multiple of the members"
    )
  k, h = actions.shape[0], actions.shape[1]
  n = k * num_particles
  if num_particles > 1:
    actions = jnp.tile(actions, (num_particles, 1, 1))  # [P * K, H, A], particle-major
  keys = jax.random.split(jax.random.PRNGKey(0) if key is None else key, h)

  def step(c: _HorizonCarry, xs):
    action, step_key = xs
    next_obs = dynamics_fn(params, c.obs, action, step_key)
    reward = reward_fn(c.obs, action, next_obs)
    if termination_fn is None:
      return _HorizonCarry(obs=next_obs, ret=c.ret + reward), None
    # where, not a product: a diverged model's reward after the end may be inf or NaN
    ret = c.ret + jnp.where(c.alive, reward, 0.0)
    return _HorizonCarry(next_obs, ret, c.alive & ~termination_fn(c.obs, action, next_obs)), None

  leaves = jax.tree.leaves(obs)
  start = _HorizonCarry(
    obs=jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), obs),
    ret=jnp.zeros((n,), jnp.result_type(leaves[0].dtype, jnp.float32)),
    alive=None if termination_fn is None else jnp.ones((n,), bool),
  )
  final, _ = jax.lax.scan(step, start, (jnp.swapaxes(actions, 0, 1), keys), unroll=unroll)
  if num_particles == 1:
    return final.ret
  return jnp.mean(final.ret.reshape(num_particles, k), axis=0)
