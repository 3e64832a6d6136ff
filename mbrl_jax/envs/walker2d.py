"""Walker2d on MJX: brax's `walker2d` task (mjx backend) with brax's defaults, reproduced exactly.

Timestep 0.002, 4 frames per control step (dt 0.008), the XML's 4 solver iterations. Reward:
x velocity of the torso + 1 (healthy) - 1e-3 |a|^2; done when unhealthy: torso z outside
(0.8, 2.0) or torso angle outside (-1, 1). The observation is Hopper's (`hopper.planar_observe`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax

from mbrl_jax.envs import locomotion
from mbrl_jax.envs.core import Env
from mbrl_jax.envs.hopper import planar_observe

if TYPE_CHECKING:  # configs validates env names against envs.REGISTRY at call time
  from mbrl_jax.configs import EnvConfig

TASK = locomotion.ForwardTask(
  name="walker2d",
  xml="walker2d.xml",
  n_frames=4,
  observation_size=17,
  action_size=6,
  reset_noise_scale=5e-3,
  forward_reward_weight=1.0,
  ctrl_cost_weight=1e-3,
  healthy_reward=1.0,
  terminate_when_unhealthy=True,
)
OBSERVATION_SIZE, ACTION_SIZE = TASK.observation_size, TASK.action_size
HEALTHY_Z_RANGE = (0.8, 2.0)
HEALTHY_ANGLE_RANGE = (-1.0, 1.0)
# Observation: torso z, torso angle, 6 joint angles, then qvel clipped to +-10 (qvel[0]: root x).
Z, ANGLE, XVEL = 0, 1, 8


def _healthy(z: jax.Array, angle: jax.Array) -> jax.Array:
  """[...] bool: brax's Walker2d health check."""
  return locomotion.inside(z, *HEALTHY_Z_RANGE) & locomotion.inside(angle, *HEALTHY_ANGLE_RANGE)


def make_walker2d(config: EnvConfig) -> Env:
  """The single env (brax's Walker2d)."""
  healthy = lambda data: _healthy(data.xpos[locomotion.TORSO, 2], data.qpos[2])
  return locomotion.make_forward_env(TASK, config, planar_observe, healthy)


def walker2d_reward(obs: jax.Array, action: jax.Array, next_obs: jax.Array) -> jax.Array:
  """Forward velocity + 1 - 1e-3 |a|^2 from observations: obs, next_obs [..., 17], action [..., 6] -> [...].

  As `hopper_reward`: the mean of the step's end root x velocities stands in for the displacement
  over dt (gap bounded in tests/test_envs.py).
  """
  return locomotion.forward_reward(TASK, obs, action, next_obs, XVEL)


def walker2d_termination(obs: jax.Array, action: jax.Array, next_obs: jax.Array) -> jax.Array:
  """[...] bool: the env's done, exactly, from next_obs [..., 17] (torso z and angle are observed)."""
  del obs, action
  return ~_healthy(next_obs[..., Z], next_obs[..., ANGLE])
