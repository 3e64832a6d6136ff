"""brax's `Env` interface over this project's env, for brax's PPO (mbrl_jax.finetune).

A thin adapter, not a fork: brax's training wrappers (episode, auto-reset, vmap) only call
`reset` / `step` and read the sizes, and our `State` has brax's `State` fields. Importing this
module imports brax (and with it mujoco.mjx), so only the PPO path does.
"""

from __future__ import annotations

import jax
from brax.envs import base as brax_base

from mbrl_jax.envs.core import Env, State


class BraxEnv(brax_base.Env):
  """`env` (an `mbrl_jax.envs.Env`) as a brax `Env`; reset(key) / step(state, action [A]) unbatched."""

  def __init__(self, env: Env):
    self._env = env

  def reset(self, rng: jax.Array) -> State:
    return self._env.reset(rng)

  def step(self, state: State, action: jax.Array) -> State:
    return self._env.step(state, action)

  @property
  def observation_size(self) -> int:
    return self._env.observation_size

  @property
  def action_size(self) -> int:
    return self._env.action_size

  @property
  def backend(self) -> str:
    return f"mjx-{self._env.impl}"

  @property
  def dt(self) -> float:
    return self._env.dt

  @property
  def env(self) -> Env:
    """The adapted env."""
    return self._env

  @property
  def action_box(self):
    """The adapted env's action box, where it is not the actuators' range (`envs.action_bounds`)."""
    return self._env.action_box

  @property
  def mj_model(self):
    """The host MuJoCo model (`envs.action_bounds` reads its actuator box through `unwrapped`)."""
    return self._env.mj_model


def as_brax_env(env) -> brax_base.Env:
  """`env` if it already is a brax Env, else the adapter around it."""
  return env if isinstance(env, brax_base.Env) else BraxEnv(env)
