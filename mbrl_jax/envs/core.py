"""What every env shares: its state, its pure-function interface, and the MJX model it steps.

An env is pure functions over `mujoco.mjx` (MuJoCo Playground's style, no brax pipeline): `reset`
and `step` of one env, batched with `vmap` by the caller, plus the static sizes. `State` has brax's
`State` fields, so brax's training wrappers (`brax_env.BraxEnv`, for PPO) step it unchanged.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import io
import sys
from typing import TYPE_CHECKING, Any, Callable, Dict, Optional, Tuple

import jax
import numpy as np
from flax import struct

from mbrl_jax.configs import ConfigError

if TYPE_CHECKING:
  from mbrl_jax.configs import EnvConfig


@struct.dataclass
class State:
  """One env's state (brax's `State` fields); batched, every leaf has a leading [N] axis.

  Attributes:
    pipeline_state: the simulator's `mjx.Data` (qpos [nq], qvel [nv], xpos [nbody, 3], ...).
    obs: [O] observation.
    reward: [] reward of the step that led here (0 after reset).
    done: [] 1.0 when the episode ended (HalfCheetah never terminates).
    metrics: named [] diagnostics of the last step.
    info: what wrappers carry along (brax's episode and auto-reset wrappers use it).
  """

  pipeline_state: Any
  obs: jax.Array
  reward: jax.Array
  done: jax.Array
  metrics: Dict[str, jax.Array] = struct.field(default_factory=dict)
  info: Dict[str, Any] = struct.field(default_factory=dict)


@dataclasses.dataclass(frozen=True, eq=False)
class Env:
  """A single (unbatched) env: pure `reset(key) -> State` and `step(state, action [A]) -> State`.

  Attributes:
    name: registry name.
    reset, step: traceable; batch them with `envs.reset_batch` / `envs.step_batch`.
    mj_model: the MuJoCo model (host), for rendering and the actuator box.
    mjx_model: the device model `step` closes over.
    dt: seconds per control step (timestep x frames per step).
    observation_size, action_size: O and A.
    impl: the MJX implementation stepping it ('jax' or 'warp').
    action_box: (low [A], high [A]) of the actions `step` takes, where they are not the actuators'
      control range (InvertedPendulum rescales [-1, 1] to its ctrlrange); None: that range.
  """

  name: str
  reset: Callable[[jax.Array], State]
  step: Callable[[State, jax.Array], State]
  mj_model: Any
  mjx_model: Any
  dt: float
  observation_size: int
  action_size: int
  impl: str = "jax"
  action_box: Optional[Tuple[np.ndarray, np.ndarray]] = None

  @property
  def unwrapped(self) -> "Env":
    return self


def import_mjx():
  """`mujoco.mjx`, imported once with its stdout notice for the optional Warp backend swallowed.

  mujoco.mjx prints "Failed to import warp" on import when Warp is absent, which this project never
  needs for impl='jax'. Called from env construction (an explicit setup step), never at import time.
  """
  if "mujoco.mjx" in sys.modules:
    return sys.modules["mujoco.mjx"]
  from mbrl_jax.process import choose_gl_backend

  choose_gl_backend()  # before mujoco's first import, which reads MUJOCO_GL
  with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx
  return mjx


def warp_available() -> bool:
  return importlib.util.find_spec("warp") is not None


def check_impl(impl: str) -> None:
  """MuJoCo Warp only where its package imports (ConfigError 'env.impl' otherwise)."""
  if impl == "warp" and not warp_available():
    raise ConfigError(
      "env.impl",
      "'warp' needs MuJoCo Warp (pip install mujoco-warp warp-lang; an NVIDIA GPU), which is not importable here",
    )


def apply_options(mj_model, config: EnvConfig) -> None:
  """Writes the config's solver caps into `mj_model.opt` (in place, before `put_model` copies it)."""
  if config.solver_iterations is not None:
    mj_model.opt.iterations = config.solver_iterations
  if config.ls_iterations is not None:
    mj_model.opt.ls_iterations = config.ls_iterations
  if config.solver_tolerance is not None:
    mj_model.opt.tolerance = config.solver_tolerance


def put_model(mj_model, config: EnvConfig):
  """The device model of `mj_model` with the config's options, on the config's MJX implementation
  (ConfigError 'env.impl' for 'warp' where Warp is not importable)."""
  import jax

  mjx = import_mjx()
  check_impl(config.impl)
  apply_options(mj_model, config)
  # This process's own device: MJX's default, jax.devices()[0], is process 0's where there are several.
  return mjx.put_model(mj_model, impl=config.impl, device=jax.local_devices()[0])


def make_data(mjx_model, impl: str):
  """Zeroed `mjx.Data` for the model (reset fills qpos/qvel and runs `mjx.forward`)."""
  return import_mjx().make_data(mjx_model, impl=impl)
