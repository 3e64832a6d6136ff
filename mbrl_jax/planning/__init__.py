"""MPC planners as pure functions: random shooting (the paper), CEM, iCEM and MPPI.

`plan(config, dynamics_fn, reward_fn, params, obs, key, planner_state)` has one signature for every
planner and picks the algorithm by the config's type (`RandomShootingConfig`, `CEMConfig`,
`ICEMConfig`, `MPPIConfig`). Nothing is closed over: the config, dynamics and reward functions are
static arguments, the rest are arrays, so a planner is deterministic for a key and composes with
`jit`, `vmap` (over observations, keys, planner states) and `scan`.
"""

from __future__ import annotations

import functools
from typing import Any

import jax

from mbrl_jax import configs
from mbrl_jax.planning.cem import colored_noise, plan_cem, plan_icem
from mbrl_jax.planning.core import (
  DynamicsFn,
  PlanInfo,
  PlannerState,
  RewardFn,
  TerminationFn,
  evaluate_sequences,
  init_planner_state,
)
from mbrl_jax.planning.mppi import plan_mppi
from mbrl_jax.planning.oracle import make_oracle
from mbrl_jax.planning.shooting import plan as plan_random_shooting
from mbrl_jax.planning.shooting import sample_candidates

_PLANNERS = {
  configs.RandomShootingConfig: plan_random_shooting,
  configs.CEMConfig: plan_cem,
  configs.ICEMConfig: plan_icem,
  configs.MPPIConfig: plan_mppi,
}


def plan(
  config: Any,
  dynamics_fn: DynamicsFn,
  reward_fn: RewardFn,
  params: Any,
  obs: Any,
  key: jax.Array,
  planner_state: PlannerState,
  termination_fn: TerminationFn | None = None,
):
  """One MPC decision.

  Args:
    config: static; a planner config (its type picks the planner).
    dynamics_fn: static; (params, obs [N, O], action [N, A], key) -> next obs [N, O], e.g.
      `models.make_dynamics_fn(model)`.
    reward_fn: static; (obs [N, O], action [N, A], next_obs [N, O]) -> [N].
    params: pytree passed to `dynamics_fn`.
    obs: [O] current observation (or the env state, for the oracle).
    key: PRNG key of the candidates and the model's sampling.
    planner_state: `PlannerState` from `init_planner_state` or the previous step.
    termination_fn: static; (obs, action, next_obs) -> [N] bool, the env's done from observations
      (`envs.get_termination_fn`): imagined trajectories earn nothing after they are predicted to
      end. None for an env that never terminates.
  Returns:
    (action [A], new PlannerState, PlanInfo).
  """
  try:
    planner = _PLANNERS[type(config)]
  except KeyError:
    raise TypeError(
      f"plan: no planner for config type {type(config).__name__}; one of {', '.join(c.__name__ for c in _PLANNERS)}"
    ) from None
  return planner(config, dynamics_fn, reward_fn, params, obs, key, planner_state, termination_fn=termination_fn)


def make_planner(
  config: Any, dynamics_fn: DynamicsFn, reward_fn: RewardFn, termination_fn: TerminationFn | None = None
):
  """`plan` with its static arguments bound: (params, obs, key, planner_state) -> (action, state, info)."""
  return functools.partial(plan, config, dynamics_fn, reward_fn, termination_fn=termination_fn)


__all__ = [
  "DynamicsFn",
  "PlanInfo",
  "PlannerState",
  "RewardFn",
  "colored_noise",
  "evaluate_sequences",
  "init_planner_state",
  "make_oracle",
  "make_planner",
  "plan",
  "plan_cem",
  "plan_icem",
  "plan_mppi",
  "plan_random_shooting",
  "sample_candidates",
]
