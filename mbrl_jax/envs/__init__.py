"""The project's MJX envs, batched reset/step, the action box, and the planner's reward and
termination from observations.

Each env is pure functions over `mujoco.mjx` (see `core.Env`), one module per body over the shared
`locomotion` helpers; `REGISTRY` maps a name to its constructor, its reward- and
termination-from-observations functions and its sizes, so another env is one entry.
The paper's MPC scores imagined trajectories with a reward of (s_t, a_t, s_{t+1}) alone, since the
learned model predicts observations, not simulator state. brax's PPO gets an env through
`mbrl_jax.envs.brax_env.BraxEnv`.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.configs import ConfigError, EnvConfig
from mbrl_jax.envs import ant, halfcheetah, hopper, inverted_pendulum, swimmer, walker2d
from mbrl_jax.envs.core import Env, State, import_mjx
from mbrl_jax.envs.halfcheetah import halfcheetah_reward, halfcheetah_termination

TerminationFn = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]

RewardFn = Callable[[jax.Array, jax.Array, jax.Array], jax.Array]


def never_terminates(obs: jax.Array, action: jax.Array, next_obs: jax.Array) -> jax.Array:
  """[...] False: the termination of an env whose episodes always run their full length."""
  del obs, action
  return jnp.zeros(next_obs.shape[:-1], bool)


class EnvSpec(NamedTuple):
  """A registry entry.

  Attributes:
    make: EnvConfig -> Env.
    reward_fn: (obs [..., O], action [..., A], next_obs [..., O]) -> [...] reward, for the planner.
    observation_size, action_size: O and A, known without building the env.
    termination_fn: (obs [..., O], action [..., A], next_obs [..., O]) -> [...] bool, the env's done
      from observations, for the planner (default: never done).
    terminates: whether the env's episodes can end early (its `done`): then real episodes carry a
      done mask and the planner's imagined trajectories stop earning at a predicted termination.
    objective_fn: what the planner maximises over imagined steps where that is not `reward_fn`
      (same signature; None: the reward). Returns stay the env's reward; metrics.csv's pred_return
      is the planner's own score, so of this objective.
  """

  make: Callable[[EnvConfig], Env]
  reward_fn: RewardFn
  observation_size: int
  action_size: int
  termination_fn: TerminationFn = never_terminates
  terminates: bool = False
  objective_fn: RewardFn | None = None


REGISTRY = {
  "halfcheetah": EnvSpec(
    halfcheetah.make_halfcheetah,
    halfcheetah_reward,
    halfcheetah.OBSERVATION_SIZE,
    halfcheetah.ACTION_SIZE,
    halfcheetah_termination,
  ),
  "swimmer": EnvSpec(
    swimmer.make_swimmer,
    swimmer.swimmer_reward,
    swimmer.OBSERVATION_SIZE,
    swimmer.ACTION_SIZE,
    swimmer.swimmer_termination,
  ),
  "hopper": EnvSpec(
    hopper.make_hopper,
    hopper.hopper_reward,
    hopper.OBSERVATION_SIZE,
    hopper.ACTION_SIZE,
    hopper.hopper_termination,
    True,
  ),
  "walker2d": EnvSpec(
    walker2d.make_walker2d,
    walker2d.walker2d_reward,
    walker2d.OBSERVATION_SIZE,
    walker2d.ACTION_SIZE,
    walker2d.walker2d_termination,
    True,
  ),
  "ant": EnvSpec(ant.make_ant, ant.ant_reward, ant.OBSERVATION_SIZE, ant.ACTION_SIZE, ant.ant_termination, True),
  "inverted_pendulum": EnvSpec(
    inverted_pendulum.make_inverted_pendulum,
    inverted_pendulum.inverted_pendulum_reward,
    inverted_pendulum.OBSERVATION_SIZE,
    inverted_pendulum.ACTION_SIZE,
    inverted_pendulum.inverted_pendulum_termination,
    True,
    inverted_pendulum.inverted_pendulum_objective,
  ),
}


def names() -> tuple:
  """The registered envs' names (the built-in bodies and every `register`ed one)."""
  return tuple(REGISTRY)


def get_spec(name: str) -> EnvSpec:
  """The registered spec of `name`; ConfigError('env.name') naming the choices if there is none."""
  if name not in REGISTRY:
    raise ConfigError("env.name", f"unknown environment (choose from {', '.join(REGISTRY)})", name)
  return REGISTRY[name]


def make_env(config: EnvConfig) -> Env:
  """The unwrapped single env; batch with `reset_batch` / `step_batch`."""
  return get_spec(config.name).make(config)


def _name(config: EnvConfig | str) -> str:
  return config if isinstance(config, str) else config.name


def get_reward_fn(config: EnvConfig | str) -> RewardFn:
  """The env's (an EnvConfig's or a registered name's) reward from observations (equal to its
  own, or within a tested bound)."""
  return get_spec(_name(config)).reward_fn


def get_objective_fn(config: EnvConfig | str) -> RewardFn:
  """What the run's planner maximises: the env's `objective_fn` where it has one, else its reward."""
  spec = get_spec(_name(config))
  return spec.reward_fn if spec.objective_fn is None else spec.objective_fn


def get_termination_fn(config: EnvConfig | str) -> TerminationFn | None:
  """The planner's termination from observations; None for an env that never terminates."""
  spec = get_spec(_name(config))
  return spec.termination_fn if spec.terminates else None


def terminates(env_or_name) -> bool:
  """Whether an env's (a registered name's, or an `Env`'s) episodes can end early."""
  name = env_or_name if isinstance(env_or_name, str) else env_or_name.name
  return get_spec(name).terminates


def register(name: str, spec: EnvSpec, replace: bool = False) -> None:
  """Adds an env to REGISTRY (every command, preset and config check then knows `name`). A name
  already registered (a built-in body's too) is refused unless `replace=True`, as gymnasium does."""
  if not isinstance(spec, EnvSpec):
    raise TypeError(f"register: spec must be an EnvSpec (got {type(spec).__name__})")
  if not name or not isinstance(name, str):
    raise ValueError(f"register: name must be a non-empty string (got {name!r})")
  if name in REGISTRY and not replace:
    raise ValueError(f"register: {name!r} is already registered; pass replace=True to replace it")
  REGISTRY[name] = spec


def observation_size(env) -> int:
  """O; brax envs (which have no static size) by tracing a reset, not running one eagerly."""
  if isinstance(env, Env):
    return env.observation_size
  return jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs.shape[-1]


def action_bounds(env) -> tuple:
  """(low [A], high [A]) of the actions the env's step takes: its `action_box` where it has one
  (InvertedPendulum's [-1, 1]), else its actuators' control range (HalfCheetah: [-1, 1])."""
  box = getattr(env.unwrapped, "action_box", None)
  if box is not None:
    return tuple(np.asarray(b, np.float32) for b in box)
  mj_model = env.unwrapped.mj_model
  ctrl = np.asarray(mj_model.actuator_ctrlrange, np.float32)
  limited = np.asarray(mj_model.actuator_ctrllimited, bool)
  low = np.where(limited, ctrl[:, 0], -np.inf).astype(np.float32)
  high = np.where(limited, ctrl[:, 1], np.inf).astype(np.float32)
  if not np.all(np.isfinite(low)) or not np.all(np.isfinite(high)):
    raise ValueError(f"env: actuators without a control range cannot be planned over (low {low}, high {high})")
  return low, high


def reset_batch(env: Env, key: jax.Array, num_envs: int) -> State:
  """Resets `num_envs` envs; every leaf of the returned state has a leading [N] axis."""
  return jax.vmap(env.reset)(jax.random.split(key, num_envs))


def step_batch(env: Env, state: State, action: jax.Array) -> State:
  """Steps a batch of envs; action: [N, A]."""
  return jax.vmap(env.step)(state, action)


__all__ = [
  "Env",
  "EnvSpec",
  "State",
  "REGISTRY",
  "RewardFn",
  "TerminationFn",
  "halfcheetah_reward",
  "halfcheetah_termination",
  "never_terminates",
  "names",
  "get_spec",
  "make_env",
  "get_reward_fn",
  "get_objective_fn",
  "get_termination_fn",
  "terminates",
  "register",
  "observation_size",
  "action_bounds",
  "reset_batch",
  "step_batch",
  "import_mjx",
]
