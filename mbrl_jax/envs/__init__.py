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

import contextlib
import dataclasses
import os
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.configs import ConfigError, EnvConfig
from mbrl_jax.envs import ant, halfcheetah, hopper, inverted_pendulum, swimmer, walker2d
from mbrl_jax.envs.core import Env, State, import_mjx
from mbrl_jax.envs.halfcheetah import halfcheetah_reward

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
    pitch_index: the observation entry that holds the torso's pitch (radians, 0 upright), for a
      planner told to keep the torso upright (`distill.label_pitch_limit`); None where the body
      has no such entry.
  """

  make: Callable[[EnvConfig], Env]
  reward_fn: RewardFn
  observation_size: int
  action_size: int
  termination_fn: TerminationFn = never_terminates
  terminates: bool = False
  objective_fn: RewardFn | None = None
  pitch_index: int | None = None


PITCH = 1  # the planar bodies' qpos[1:] observation starts (rootz, rooty): the pitch is entry 1

REGISTRY = {
  "halfcheetah": EnvSpec(
    halfcheetah.make_halfcheetah,
    halfcheetah_reward,
    halfcheetah.OBSERVATION_SIZE,
    halfcheetah.ACTION_SIZE,
    pitch_index=PITCH,
  ),
  "swimmer": EnvSpec(
    swimmer.make_swimmer,
    swimmer.swimmer_reward,
    swimmer.OBSERVATION_SIZE,
    swimmer.ACTION_SIZE,
  ),
  "hopper": EnvSpec(
    hopper.make_hopper,
    hopper.hopper_reward,
    hopper.OBSERVATION_SIZE,
    hopper.ACTION_SIZE,
    hopper.hopper_termination,
    True,
    pitch_index=PITCH,
  ),
  "walker2d": EnvSpec(
    walker2d.make_walker2d,
    walker2d.walker2d_reward,
    walker2d.OBSERVATION_SIZE,
    walker2d.ACTION_SIZE,
    walker2d.walker2d_termination,
    True,
    pitch_index=PITCH,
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


BUILTIN = tuple(REGISTRY)  # the bodies this package ships
# Specs that passed check_spec (the built-in ones are known good): tracing a body's reset and step
# takes seconds, and a module imported again (a resume, mbmf, render) registers the same spec again.
_CHECKED = set(REGISTRY.values())
ENTRY_POINTS = "mbrl_jax.envs"  # installed packages' envs: each entry point's module registers them
_loaded_entry_points = False


def import_modules(modules) -> dict:
  """Imports each module (which registers envs, as "Your own env" shows); returns {env name: the
  module that registered it}. ConfigError('env.module') naming a module that does not import."""
  import importlib

  added = {}
  for module in modules:
    before = set(REGISTRY)
    try:
      importlib.import_module(module)
    except Exception as e:  # any error of the user's module: named, with its first line
      raise ConfigError("env.module", f"cannot import {module!r} ({type(e).__name__}: {e})") from None
    added.update({name: module for name in REGISTRY if name not in before})
  return added


def module_of(name: str, modules=()) -> str | None:
  """Imports `modules` and those MBRL_JAX_ENV_MODULES names (M1,M2; each registers envs) and gives
  the one that registered `name`: None for a built-in body, or where several were given and none
  registered it anew. ConfigError ('env.module' or 'env.name') where a module does not import or
  `name` is not registered."""
  modules = [m for m in os.environ.get("MBRL_JAX_ENV_MODULES", "").split(",") if m] + list(modules)
  added = import_modules(modules)
  get_spec(name)
  if name in BUILTIN:
    return None
  return added.get(name) or (modules[0] if len(modules) == 1 else None)


def module_fields(name: str, modules=()) -> dict:
  """{'env.module': `module_of(name, modules)`} for a config to record; nothing for a built-in body."""
  module = module_of(name, modules)
  return {} if module is None else {"env.module": module}


def _load_entry_points() -> None:
  """Loads (and calls, where callable) every `mbrl_jax.envs` entry point, once per process."""
  global _loaded_entry_points
  if _loaded_entry_points:
    return
  _loaded_entry_points = True
  from importlib.metadata import entry_points

  for ep in entry_points(group=ENTRY_POINTS):
    try:
      target = ep.load()
      if callable(target):
        target()
    except Exception as e:
      raise ConfigError("env.module", f"entry point {ep.name!r} ({ep.value}) fails ({type(e).__name__}: {e})") from None


def get_spec(name: str, module: str | None = None) -> EnvSpec:
  """The registered spec of `name`; where it is not registered yet, `module` is imported, then the
  installed packages' entry points loaded. ConfigError('env.name') naming the choices if none has it."""
  if name not in REGISTRY and module is not None:
    import_modules([module])
  if name not in REGISTRY:
    _load_entry_points()
  if name not in REGISTRY:
    raise ConfigError("env.name", f"unknown environment (choose from {', '.join(REGISTRY)})", name)
  return REGISTRY[name]


def make_env(config: EnvConfig) -> Env:
  """The unwrapped single env; batch with `reset_batch` / `step_batch`. It carries the name it was
  built for, so that a spec registered under two names, or a task named after another env, looks
  up its own entry (`terminates`)."""
  env = _spec_of(config).make(config)
  return env if env.name == config.name else dataclasses.replace(env, name=config.name)


def _spec_of(config: EnvConfig | str) -> EnvSpec:
  return get_spec(config) if isinstance(config, str) else get_spec(config.name, config.module)


def get_reward_fn(config: EnvConfig | str) -> RewardFn:
  """The env's (an EnvConfig's or a registered name's) reward from observations (equal to its
  own, or within a tested bound)."""
  return _spec_of(config).reward_fn


def get_objective_fn(config: EnvConfig | str) -> RewardFn:
  """What the run's planner maximises: the env's `objective_fn` where it has one, else its reward."""
  spec = _spec_of(config)
  return spec.reward_fn if spec.objective_fn is None else spec.objective_fn


def get_pitch_index(config: EnvConfig | str) -> int | None:
  """The observation entry of the torso's pitch (`EnvSpec.pitch_index`); None where there is none."""
  return _spec_of(config).pitch_index


def get_termination_fn(config: EnvConfig | str) -> TerminationFn | None:
  """The planner's termination from observations; None for an env that never terminates."""
  spec = _spec_of(config)
  return spec.termination_fn if spec.terminates else None


def terminates(env_or_name) -> bool:
  """Whether an env's (a registered name's, or an `Env`'s) episodes can end early."""
  name = env_or_name if isinstance(env_or_name, str) else env_or_name.name
  return get_spec(name).terminates


def register(name: str, spec: EnvSpec, replace: bool = False) -> None:
  """Adds an env to REGISTRY (every command, preset and config check then knows `name`). A name
  already registered (a built-in body's too) is refused unless `replace=True`, as gymnasium does.
  A spec is checked (`check_spec`) the first time this process registers it, not again."""
  if not isinstance(spec, EnvSpec):
    raise TypeError(f"register: spec must be an EnvSpec (got {type(spec).__name__})")
  if not name or not isinstance(name, str):
    raise ValueError(f"register: name must be a non-empty string (got {name!r})")
  if name in REGISTRY and not replace:
    raise ValueError(f"register: {name!r} is already registered; pass replace=True to replace it")
  try:
    known = spec in _CHECKED
  except TypeError:  # a field that cannot be hashed: the spec is checked every time
    known = False
  if not known:
    check_spec(name, spec)
    with contextlib.suppress(TypeError):
      _CHECKED.add(spec)
  REGISTRY[name] = spec


def check_spec(name: str, spec: EnvSpec) -> None:
  """What `register` checks, each as a ConfigError naming the spec's field: the env builds (its XML
  found, at least one actuator), one traced reset and step give `observation_size` and
  `action_size`, reward / termination / objective take (obs [N, O], action [N, A], next_obs
  [N, O]) and return [N], and `terminates` agrees with `termination_fn`."""
  if spec.termination_fn is not never_terminates and not spec.terminates:
    raise ConfigError("spec.terminates", "is False but a termination_fn is given: set terminates=True or drop it")
  if spec.terminates and spec.termination_fn is never_terminates:
    raise ConfigError("spec.termination_fn", "is needed where terminates=True (the planner's termination)")
  try:
    env = spec.make(EnvConfig(name=name))
  except FileNotFoundError as e:
    raise ConfigError("spec.make", f"cannot build the env: {e}") from None
  if getattr(getattr(env, "mj_model", None), "nu", 1) == 0:
    raise ConfigError("spec.make", "the env's XML has no actuator: there is nothing to control")
  state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
  sizes = {"observation_size": state.obs.shape[-1], "action_size": env.action_size}
  for field, got in sizes.items():
    if getattr(spec, field) != got:
      raise ConfigError(f"spec.{field}", f"must equal what the env gives ({got})", getattr(spec, field))
  jax.eval_shape(env.step, state, jax.ShapeDtypeStruct((spec.action_size,), np.float32))
  n, o, a = (
    3,
    jax.ShapeDtypeStruct((3, spec.observation_size), np.float32),
    jax.ShapeDtypeStruct((3, spec.action_size), np.float32),
  )
  pitch = spec.pitch_index
  if pitch is not None and not (isinstance(pitch, int) and 0 <= pitch < spec.observation_size):
    raise ConfigError("spec.pitch_index", f"must be an observation entry in [0, {spec.observation_size})", pitch)
  for field in ("reward_fn", "termination_fn", "objective_fn"):
    fn = getattr(spec, field)
    if fn is None:
      continue
    try:
      out = jax.eval_shape(fn, o, a, o)
    except Exception as e:  # arity, indexing past the observation: named with the shapes it got
      raise ConfigError(
        f"spec.{field}", f"fails on obs [{n}, O], action [{n}, A], next_obs [{n}, O] ({type(e).__name__}: {e})"
      ) from None
    if getattr(out, "shape", None) != (n,):
      raise ConfigError(
        f"spec.{field}", f"must return one value per row, shape [{n}] for [{n}, O] inputs", getattr(out, "shape", out)
      )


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
  "never_terminates",
  "names",
  "get_spec",
  "make_env",
  "get_reward_fn",
  "get_objective_fn",
  "get_pitch_index",
  "get_termination_fn",
  "terminates",
  "register",
  "observation_size",
  "action_bounds",
  "reset_batch",
  "step_batch",
  "import_mjx",
]
