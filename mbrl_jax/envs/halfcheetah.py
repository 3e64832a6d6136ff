"""HalfCheetah on MJX as pure functions: brax's `halfcheetah` task (mjx backend), reproduced exactly.

The model is the XML brax ships (brax/envs/assets/half_cheetah.xml, read from the installed
package, not copied): timestep 0.01, 5 frames per control step (dt 0.05), the solver options as
the XML sets them (Newton, 4 iterations, line search 50) unless EnvConfig caps them. Loading,
reset noise and the frame-skipped step are envs/locomotion.py's (tests/test_envs.py checks the
dynamics against brax's env step for step).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from mbrl_jax.envs import locomotion
from mbrl_jax.envs.core import Env, State

if TYPE_CHECKING:  # configs validates env names against envs.REGISTRY at call time
  from mbrl_jax.configs import EnvConfig

XML = "half_cheetah.xml"
N_FRAMES = 5
FORWARD_REWARD_WEIGHT = 1.0
CTRL_COST_WEIGHT = 0.1
RESET_NOISE_SCALE = 0.1
# Observation: qpos[1:] (8 values, the root x excluded) then qvel (9 values); qvel[0] is the root
# x velocity.
OBSERVATION_SIZE, ACTION_SIZE = 17, 6
XVEL = 8


def make_halfcheetah(config: EnvConfig) -> Env:
  """The single env; reset and step are brax's Halfcheetah's with the mjx pipeline.

  No auto-reset: episodes are fixed-length (HalfCheetah never terminates), so every collected
  (s, a, s') pair is a real simulator transition.
  """
  physics = locomotion.make_physics(XML, N_FRAMES, config)

  def observe(data) -> jax.Array:
    return jnp.concatenate([data.qpos[1:], data.qvel])

  def reset(key: jax.Array) -> State:
    """key -> State; obs [17]. The same key splitting and noise as brax, so resets match exactly."""
    qpos, qvel = locomotion.reset_noise(key, physics, RESET_NOISE_SCALE, qvel_normal=True)
    data = physics.init(qpos, qvel)
    zero = jnp.zeros(())
    metrics = locomotion.zeros(("x_position", "x_velocity", "reward_ctrl", "reward_run"))
    return State(pipeline_state=data, obs=observe(data), reward=zero, done=zero, metrics=metrics)

  def step(state: State, action: jax.Array) -> State:
    """(State, action [6]) -> State after N_FRAMES physics steps; reward is brax's."""
    data0 = state.pipeline_state
    data = physics.step(data0, action)
    x_velocity = locomotion.torso_velocity(data0, data, physics.dt)[0]
    forward_reward = FORWARD_REWARD_WEIGHT * x_velocity
    ctrl_cost = locomotion.ctrl_cost(CTRL_COST_WEIGHT, action)
    metrics = dict(
      state.metrics,
      x_position=data.xpos[locomotion.TORSO, 0],
      x_velocity=x_velocity,
      reward_run=forward_reward,
      reward_ctrl=-ctrl_cost,
    )
    return state.replace(pipeline_state=data, obs=observe(data), reward=forward_reward - ctrl_cost, metrics=metrics)

  return locomotion.make_env("halfcheetah", physics, config, reset, step, OBSERVATION_SIZE, ACTION_SIZE)


def halfcheetah_reward(obs: jax.Array, action: jax.Array, next_obs: jax.Array) -> jax.Array:
  """Forward velocity minus 0.1 |a|^2, from observations (the planner's reward).

  The env rewards the torso's x displacement over the step divided by dt. The observation holds
  the instantaneous root velocity at the step's ends; their mean is that average velocity to
  within the gap bounded in tests/test_envs.py, 5x closer than the end velocity alone.

  Args:
    obs: [..., 17] observation before the step.
    action: [..., 6] action.
    next_obs: [..., 17] observation after the step.
  Returns:
    [...] reward.
  """
  velocity = locomotion.mean_velocity(obs, next_obs, XVEL)
  return FORWARD_REWARD_WEIGHT * velocity - locomotion.ctrl_cost(CTRL_COST_WEIGHT, action)
