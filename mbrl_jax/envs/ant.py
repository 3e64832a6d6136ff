"""Ant on MJX: brax's `ant` task (mjx backend) with brax's defaults, reproduced exactly.

brax's XML with its jointless leg bodies fused into the torso (as brax's loader does), the reset
pose from the XML's `init_qpos`, and the solver options brax sets for the mjx backend (Newton,
1 iteration, line search 4, Euler damping off) unless EnvConfig overrides them. Timestep 0.01,
5 frames (dt 0.05). Reward: torso x velocity + 1 (healthy) - 0.5 |a|^2 (contact cost 0, brax's
default use_contact_forces=False); done when the torso z leaves [0.2, 1.0].
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.envs import locomotion
from mbrl_jax.envs.core import Env

if TYPE_CHECKING:  # configs validates env names against envs.REGISTRY at call time
  from mbrl_jax.configs import EnvConfig

TASK = locomotion.ForwardTask(
  name="ant",
  xml="ant.xml",
  n_frames=5,
  observation_size=27,
  action_size=8,
  reset_noise_scale=0.1,
  forward_reward_weight=1.0,
  ctrl_cost_weight=0.5,
  healthy_reward=1.0,
  terminate_when_unhealthy=True,
  qvel_normal=True,
)
OBSERVATION_SIZE, ACTION_SIZE = TASK.observation_size, TASK.action_size
HEALTHY_Z_RANGE = (0.2, 1.0)
TIMESTEP = 0.01  # ant.xml's
# Observation: qpos[2:] (torso z, torso quaternion, 8 joint angles) then qvel (14; qvel[0:3] is the
# torso's world linear velocity).
Z, XVEL, ZVEL = 0, 13, 15


def _adjust(mj_model) -> None:
  """brax's Ant options for the mjx backend."""
  import mujoco

  mj_model.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
  mj_model.opt.disableflags = mujoco.mjtDisableBit.mjDSBL_EULERDAMP
  mj_model.opt.iterations = 1
  mj_model.opt.ls_iterations = 4


def _observe(data) -> jax.Array:
  return jnp.concatenate([data.qpos[2:], data.qvel])


def _healthy(z: jax.Array) -> jax.Array:
  """[...] bool: brax's Ant health check (a closed range: z on a bound is healthy)."""
  low, high = HEALTHY_Z_RANGE
  return (z >= low) & (z <= high)


def make_ant(config: EnvConfig) -> Env:
  """The single env (brax's Ant).

  brax checks the torso's `xpos` z, which MuJoCo computes at the start of the last physics step,
  before that step moves qpos: it is the z of one timestep before the observation's qpos[2].
  """
  return locomotion.make_forward_env(
    TASK, config, _observe, lambda data: _healthy(data.xpos[locomotion.TORSO, 2]), adjust=_adjust
  )


def ant_reward(obs: jax.Array, action: jax.Array, next_obs: jax.Array) -> jax.Array:
  """Forward velocity + 1 - 0.5 |a|^2 from observations: obs, next_obs [..., 27], action [..., 8] -> [...].

  The env rewards the torso's x displacement over dt; the mean of the step's end x velocities
  (the free joint's world-frame qvel[0]) stands in for it (gap bounded in tests/test_envs.py).
  """
  return locomotion.forward_reward(TASK, obs, action, next_obs, XVEL)


def ant_termination(obs: jax.Array, action: jax.Array, next_obs: jax.Array) -> jax.Array:
  """[...] bool: the env's done from next_obs [..., 27], exact up to float rounding.

  The env checks the torso z one physics timestep before the observed one (see `make_ant`). MuJoCo's
  Euler step moved the free joint's z by TIMESTEP times the observed (new) z velocity, so that z is
  qpos[2] - TIMESTEP * qvel[2]; it can differ from the env's by a float rounding, which flips the
  answer only within ~1e-7 of a bound.
  """
  del obs, action
  z_checked = next_obs[..., Z] - np.float32(TIMESTEP) * next_obs[..., ZVEL]
  return ~_healthy(z_checked)
