"""Batched brax HalfCheetah on MJX, and the planner's reward computed from observations.

The paper's MPC scores imagined trajectories with a reward of (s_t, a_t, s_{t+1}) alone, since the
learned model predicts observations, not simulator state.
"""
from __future__ import annotations

import contextlib
import io
from typing import Callable

import jax
import jax.numpy as jnp

from mbrl_jax import small_linalg
from mbrl_jax.configs import EnvConfig

# mujoco.mjx prints a notice for its optional Warp backend on import; it is noise for this project.
with contextlib.redirect_stdout(io.StringIO()):
  from brax import envs as brax_envs

RewardFn = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]

# brax halfcheetah observation: qpos[1:] (8 values) then qvel (9 values); qvel[0] is the root x velocity.
HALFCHEETAH_XVEL = 8
HALFCHEETAH_CTRL_COST = 0.1


def halfcheetah_reward(obs: jax.Array, action: jax.Array, next_obs: jax.Array) -> jax.Array:
  """Forward velocity minus 0.1 |a|^2, from observations.

  brax rewards the torso's x displacement over the step divided by dt. The observation holds the
  instantaneous root velocity at the step's ends; their mean is that average velocity to within the
  gap bounded in tests/test_envs.py, 5x closer than the end velocity alone.

  Args:
    obs: [..., 17] observation before the step.
    action: [..., 6] action.
    next_obs: [..., 17] observation after the step.
  Returns:
    [...] reward.
  """
  velocity = 0.5 * (obs[..., HALFCHEETAH_XVEL] + next_obs[..., HALFCHEETAH_XVEL])
  return velocity - HALFCHEETAH_CTRL_COST * jnp.sum(jnp.square(action), axis=-1)


REWARD_FNS = {"halfcheetah": halfcheetah_reward}


def make_env(config: EnvConfig) -> brax_envs.Env:
  """The unwrapped single env; batch with `reset_batch` / `step_batch`.

  No AutoResetWrapper: episodes are fixed-length (HalfCheetah never terminates), so every collected
  (s, a, s') pair is a real simulator transition.
  """
  env = brax_envs.get_environment(config.name, backend=config.backend)
  opt = {k: v for k, v in (("iterations", config.solver_iterations), ("ls_iterations", config.ls_iterations),
                           ("tolerance", config.solver_tolerance)) if v is not None}
  if opt and config.backend == "mjx":  # the other brax pipelines have their own solvers
    env.sys = env.sys.replace(opt=env.sys.opt.replace(**opt))
  if config.small_linalg:
    env = _SmallLinalg(env)
  return env


class _SmallLinalg(brax_envs.Wrapper):
  """Traces the wrapped env's reset and step with mbrl_jax.small_linalg's Cholesky in MJX."""

  def reset(self, rng: jax.Array) -> brax_envs.State:
    with small_linalg.patched():
      return self.env.reset(rng)

  def step(self, state: brax_envs.State, action: jax.Array) -> brax_envs.State:
    with small_linalg.patched():
      return self.env.step(state, action)


def observation_size(env: brax_envs.Env) -> int:
  """brax's `env.observation_size` runs an eager (op-by-op, ~20 s on MJX) reset; tracing is enough."""
  return jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs.shape[-1]


def action_bounds(env: brax_envs.Env) -> tuple:
  """(low [A], high [A]) of the env's actuators' control range (HalfCheetah: [-1, 1])."""
  import numpy as np
  sys = env.unwrapped.sys if hasattr(env, "unwrapped") else env.sys
  ctrl = np.asarray(sys.actuator_ctrlrange, np.float32)
  limited = np.asarray(getattr(sys, "actuator_ctrllimited", np.ones(ctrl.shape[0], bool)), bool)
  low = np.where(limited, ctrl[:, 0], -np.inf).astype(np.float32)
  high = np.where(limited, ctrl[:, 1], np.inf).astype(np.float32)
  if not np.all(np.isfinite(low)) or not np.all(np.isfinite(high)):
    raise ValueError(f"env: actuators without a control range cannot be planned over (low {low}, high {high})")
  return low, high


def get_reward_fn(config: EnvConfig) -> RewardFn:
  return REWARD_FNS[config.name]


def reset_batch(env: brax_envs.Env, key: jax.Array, num_envs: int) -> brax_envs.State:
  """Resets `num_envs` envs; every leaf of the returned state has a leading [N] axis."""
  return jax.vmap(env.reset)(jax.random.split(key, num_envs))


def step_batch(env: brax_envs.Env, state: brax_envs.State, action: jax.Array) -> brax_envs.State:
  """Steps a batch of envs; action: [N, A]."""
  return jax.vmap(env.step)(state, action)
