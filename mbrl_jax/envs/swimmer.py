"""Swimmer on MJX: brax's `swimmer` task, its brax defaults, reproduced on the mjx pipeline.

brax's Swimmer refuses every backend but 'generalized'; MJX has the XML's fluid model (viscosity
0.1, density 4000), so this env runs brax's task on MJX, and tests/test_envs.py checks it against
brax's own Swimmer code with brax's mjx pipeline swapped in. Timestep 0.01, 4 frames (dt 0.04), the
XML's 8 solver iterations; it never terminates.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from mbrl_jax.envs import locomotion
from mbrl_jax.envs.core import Env

if TYPE_CHECKING:  # configs validates env names against envs.REGISTRY at call time
  from mbrl_jax.configs import EnvConfig

# Observation: qpos[2:] (the body angle and two joint angles; the root x, y excluded) then qvel
# (5 values); qvel[0] is the root x velocity.
TASK = locomotion.ForwardTask(
  name="swimmer",
  xml="swimmer.xml",
  n_frames=4,
  observation_size=8,
  action_size=2,
  reset_noise_scale=0.1,
  forward_reward_weight=1.0,
  ctrl_cost_weight=1e-4,
)
OBSERVATION_SIZE, ACTION_SIZE = TASK.observation_size, TASK.action_size
XVEL = 3


def _observe(data) -> jax.Array:
  return jnp.concatenate([data.qpos[2:], data.qvel])


def make_swimmer(config: EnvConfig) -> Env:
  """The single env; forward velocity is the root slide joint's (brax's `q[0]`), not a body's."""
  return locomotion.make_forward_env(TASK, config, _observe, x_position=lambda data: data.qpos[0])


def swimmer_reward(obs: jax.Array, action: jax.Array, next_obs: jax.Array) -> jax.Array:
  """Forward velocity minus 1e-4 |a|^2, from observations: obs, next_obs [..., 8], action [..., 2] -> [...].

  The env rewards the root x displacement over dt; the observation has only its velocity at the
  step's ends (their mean, `locomotion.mean_velocity`; the gap is bounded in tests/test_envs.py).
  """
  return locomotion.forward_reward(TASK, obs, action, next_obs, XVEL)
