"""Hopper on MJX: brax's `hopper` task (mjx backend) with brax's defaults, reproduced exactly.

Timestep 0.002, 4 frames per control step (dt 0.008), the XML's 4 solver iterations. Reward:
x velocity of the torso + 1 (healthy) - 1e-3 |a|^2; the episode ends (done) when unhealthy:
torso z <= 0.7, |torso angle| >= 0.2, or any of qpos[2:], qvel outside (-100, 100).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from mbrl_jax.envs import locomotion
from mbrl_jax.envs.core import Env

if TYPE_CHECKING:  # configs validates env names against envs.REGISTRY at call time
  from mbrl_jax.configs import EnvConfig

TASK = locomotion.ForwardTask(
  name="hopper",
  xml="hopper.xml",
  n_frames=4,
  observation_size=11,
  action_size=3,
  reset_noise_scale=5e-3,
  forward_reward_weight=1.0,
  ctrl_cost_weight=1e-3,
  healthy_reward=1.0,
  terminate_when_unhealthy=True,
)
OBSERVATION_SIZE, ACTION_SIZE = TASK.observation_size, TASK.action_size
HEALTHY_STATE_RANGE = (-100.0, 100.0)
HEALTHY_Z_RANGE = (0.7, float("inf"))
HEALTHY_ANGLE_RANGE = (-0.2, 0.2)
VELOCITY_CLIP = 10.0
# Observation: torso z, then qpos[2:] (torso angle, 3 joint angles), then qvel clipped to +-10
# (6 values; qvel[0] is the root x velocity).
Z, ANGLE, XVEL = 0, 1, 5


def planar_observe(data) -> jax.Array:
  """[nq - 1 + nv] brax's Hopper / Walker2d observation: qpos with the root z replaced by the torso's
  world z, the root x dropped, then qvel clipped to +-10."""
  position = data.qpos.at[1].set(data.xpos[locomotion.TORSO, 2])
  return jnp.concatenate([position[1:], jnp.clip(data.qvel, -VELOCITY_CLIP, VELOCITY_CLIP)])


def _healthy(z: jax.Array, angle: jax.Array, state: jax.Array) -> jax.Array:
  """z, angle [...], state [..., S] -> [...] bool: brax's Hopper health check."""
  ok = jnp.all(locomotion.inside(state, *HEALTHY_STATE_RANGE), axis=-1)
  return ok & locomotion.inside(z, *HEALTHY_Z_RANGE) & locomotion.inside(angle, *HEALTHY_ANGLE_RANGE)


def make_hopper(config: EnvConfig) -> Env:
  """The single env; health is checked on the unclipped qvel, as brax does."""

  def healthy(data):
    state = jnp.concatenate([data.qpos[2:], data.qvel])
    return _healthy(data.xpos[locomotion.TORSO, 2], data.qpos[2], state)

  return locomotion.make_forward_env(TASK, config, planar_observe, healthy)


def hopper_reward(obs: jax.Array, action: jax.Array, next_obs: jax.Array) -> jax.Array:
  """Forward velocity + 1 - 1e-3 |a|^2 from observations: obs, next_obs [..., 11], action [..., 3] -> [...].

  The env rewards the torso's x displacement over dt; the observation has the (clipped) root x
  velocity at the step's ends, whose mean stands in for it (gap bounded in tests/test_envs.py).
  """
  return locomotion.forward_reward(TASK, obs, action, next_obs, XVEL)


def hopper_termination(obs: jax.Array, action: jax.Array, next_obs: jax.Array) -> jax.Array:
  """[...] bool: the env's done from next_obs [..., 11].

  Exact but for one case the observation cannot show: a |qvel| entry over 100 (clipped to 10 in
  the observation) ends the env's episode and not this check.
  """
  del obs, action
  return ~_healthy(next_obs[..., Z], next_obs[..., ANGLE], next_obs[..., ANGLE:])
