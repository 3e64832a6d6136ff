"""HalfCheetah on MJX as pure functions: brax's `halfcheetah` task (mjx backend), reproduced exactly.

The model is the XML brax ships (brax/envs/assets/half_cheetah.xml, read from the installed
package, not copied): timestep 0.01, 5 frames per control step (dt 0.05), the solver options as
the XML sets them (Newton, 4 iterations, line search 50) unless EnvConfig caps them. brax's loader
fuses child bodies that have no joint into their parent; this XML has none, so MuJoCo loads it
as is (tests/test_envs.py checks the dynamics against brax's env step for step).
"""
from __future__ import annotations

import importlib.util
import pathlib
from typing import TYPE_CHECKING
from xml.etree import ElementTree

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.envs import core
from mbrl_jax.envs.core import Env, State

if TYPE_CHECKING:  # configs validates env names against envs.REGISTRY at call time
  from mbrl_jax.configs import EnvConfig

N_FRAMES = 5
FORWARD_REWARD_WEIGHT = 1.0
CTRL_COST_WEIGHT = 0.1
RESET_NOISE_SCALE = 0.1
# Observation: qpos[1:] (8 values, the root x excluded) then qvel (9 values); qvel[0] is the root
# x velocity.
OBSERVATION_SIZE, ACTION_SIZE = 17, 6
XVEL = 8
_TORSO = 1  # body id (0 is the world): brax's x.pos[0] is the torso's xpos


def xml_path() -> pathlib.Path:
  """brax's half_cheetah.xml inside the installed brax package (found without importing brax)."""
  spec = importlib.util.find_spec("brax")
  if spec is None or not spec.submodule_search_locations:
    raise FileNotFoundError("halfcheetah: the brax package (which ships half_cheetah.xml) is not installed")
  return pathlib.Path(list(spec.submodule_search_locations)[0]) / "envs" / "assets" / "half_cheetah.xml"


def load_mj_model():
  """The host `mujoco.MjModel`, as the XML sets it (EnvConfig's options are applied later).

  The XML's `<compiler settotalmass="14">` is deprecated in MuJoCo 4 (the compiler prints a warning
  on every load); MuJoCo's replacement, mj_setTotalmass + mj_setConst on the compiled model, gives
  the same model bit for bit (every array equal, checked on mujoco 4.0.1).
  """
  core.import_mjx()  # chooses the GL backend before mujoco's first import, which reads MUJOCO_GL
  import mujoco
  root = ElementTree.fromstring(xml_path().read_text())
  total_mass = None
  for compiler in root.iter("compiler"):
    if "settotalmass" in compiler.attrib:
      total_mass = float(compiler.attrib.pop("settotalmass"))
  mj_model = mujoco.MjModel.from_xml_string(ElementTree.tostring(root, encoding="unicode"))
  if total_mass is not None and total_mass > 0:  # MuJoCo's compiler ignores values <= 0
    mujoco.mj_setTotalmass(mj_model, total_mass)
    mujoco.mj_setConst(mj_model, mujoco.MjData(mj_model))
  return mj_model


def make_halfcheetah(config: EnvConfig) -> Env:
  """The single env; reset and step are brax's Halfcheetah's with the mjx pipeline.

  No auto-reset: episodes are fixed-length (HalfCheetah never terminates), so every collected
  (s, a, s') pair is a real simulator transition.
  """
  mjx = core.import_mjx()
  mj_model = load_mj_model()
  model = core.put_model(mj_model, config)
  init_q = jnp.asarray(mj_model.qpos0)
  nq, nv = mj_model.nq, mj_model.nv
  # in float32, as brax's `sys.opt.timestep * n_frames`: the rewards then round as brax's do
  dt = float(np.float32(mj_model.opt.timestep) * np.float32(N_FRAMES))

  def observe(data) -> jax.Array:
    return jnp.concatenate([data.qpos[1:], data.qvel])

  def reset(key: jax.Array) -> State:
    """key -> State; obs [17]. The same key splitting and noise as brax, so resets match exactly."""
    _, key_q, key_qd = jax.random.split(key, 3)
    lo, hi = -RESET_NOISE_SCALE, RESET_NOISE_SCALE
    qpos = init_q + jax.random.uniform(key_q, (nq,), minval=lo, maxval=hi)
    qvel = hi * jax.random.normal(key_qd, (nv,))
    data = core.make_data(model, config.impl).replace(qpos=qpos, qvel=qvel)
    data = mjx.forward(model, data)
    zero = jnp.zeros(())
    metrics = {"x_position": zero, "x_velocity": zero, "reward_ctrl": zero, "reward_run": zero}
    return State(pipeline_state=data, obs=observe(data), reward=zero, done=zero, metrics=metrics)

  def step(state: State, action: jax.Array) -> State:
    """(State, action [6]) -> State after N_FRAMES physics steps; reward is brax's."""
    data0 = state.pipeline_state
    data = jax.lax.scan(lambda d, _: (mjx.step(model, d), None), data0.replace(ctrl=action), (), N_FRAMES)[0]
    x_velocity = (data.xpos[_TORSO, 0] - data0.xpos[_TORSO, 0]) / dt
    forward_reward = FORWARD_REWARD_WEIGHT * x_velocity
    ctrl_cost = CTRL_COST_WEIGHT * jnp.sum(jnp.square(action))
    metrics = dict(state.metrics, x_position=data.xpos[_TORSO, 0], x_velocity=x_velocity,
                   reward_run=forward_reward, reward_ctrl=-ctrl_cost)
    return state.replace(pipeline_state=data, obs=observe(data), reward=forward_reward - ctrl_cost,
                         metrics=metrics)

  if config.small_linalg:
    reset, step = core.with_small_linalg(reset), core.with_small_linalg(step)
  return Env(name="halfcheetah", reset=reset, step=step, mj_model=mj_model, mjx_model=model, dt=dt,
             observation_size=OBSERVATION_SIZE, action_size=ACTION_SIZE, impl=config.impl)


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
  velocity = 0.5 * (obs[..., XVEL] + next_obs[..., XVEL])
  return FORWARD_REWARD_WEIGHT * velocity - CTRL_COST_WEIGHT * jnp.sum(jnp.square(action), axis=-1)
