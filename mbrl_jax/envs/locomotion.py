"""What brax's MuJoCo locomotion tasks share, as pure functions over `mujoco.mjx`.

brax's tasks (brax/envs/{halfcheetah,hopper,walker2d,ant,swimmer,inverted_pendulum}.py, mjx backend)
all load an XML from brax's package, reset to the initial pose plus uniform noise, step the
physics `n_frames` times per control step with the action held, and check health against open or
closed ranges. Each env module (one per body) keeps only its observation, reward and health terms.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import pathlib
from typing import TYPE_CHECKING, Callable, Optional, Tuple
from xml.etree import ElementTree

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax.envs import core
from mbrl_jax.envs.core import Env, State

if TYPE_CHECKING:  # configs validates env names against envs.REGISTRY at call time
  from mbrl_jax.configs import EnvConfig

TORSO = 1  # body id of every task's root body (0 is the world): brax's `x.pos[0]`


def xml_path(filename: str) -> pathlib.Path:
  """The MJCF file: `filename` itself where it names a file (a user's own body, relative to the
  working directory), else, for a bare file name, brax's `envs/assets/<filename>` inside the
  installed brax package (found without importing brax). FileNotFoundError names what was tried."""
  own = pathlib.Path(filename)
  if own.is_file():
    return own
  if own.name != filename:  # a path of the user's: never looked up among brax's assets
    raise FileNotFoundError(f"xml: {filename!r} is not a file (looked for {own.resolve()})")
  spec = importlib.util.find_spec("brax")
  if spec is None or not spec.submodule_search_locations:
    raise FileNotFoundError(f"envs: the brax package (which ships {filename}) is not installed")
  asset = pathlib.Path(list(spec.submodule_search_locations)[0]) / "envs" / "assets" / filename
  if not asset.is_file():
    raise FileNotFoundError(f"xml: {filename!r} is not a file here ({own.resolve()}) nor among brax's assets")
  return asset


def _fuse_bodies(elem: ElementTree.Element) -> None:
  """brax's loader step (brax.io.mjcf._fuse_bodies): a body with no joint merges into its parent.

  Its children move to the end of the parent's children, in brax's order, so body and geom ids are
  brax's. brax also offsets the moved children by the fused body's pose; none of the XMLs used here
  fuses a body with a pose, so that case is refused rather than re-implemented.
  """
  for child in list(elem):
    _fuse_bodies(child)
    if child.tag != "body" or child.find("joint") is not None or child.find("freejoint") is not None:
      continue
    pos = np.fromstring(child.attrib.get("pos", "0 0 0"), sep=" ")
    quat = np.fromstring(child.attrib.get("quat", "1 0 0 0"), sep=" ")
    if np.any(pos != 0) or np.any(quat != np.array([1.0, 0.0, 0.0, 0.0])):
      raise NotImplementedError(f"envs: fusing the jointless body {child.attrib.get('name')!r} with a pose")
    for grandchild in child:
      elem.append(grandchild)
    elem.remove(child)


def load_mj_model(filename: str):
  """The host `mujoco.MjModel` of brax's XML, loaded as brax's `mjcf.load` loads it.

  Jointless bodies are fused into their parents (brax's loader does; of these XMLs only ant.xml has
  such bodies). `<compiler settotalmass>` (half_cheetah.xml) is deprecated in MuJoCo 4, which prints
  a warning on every load; MuJoCo's replacement, mj_setTotalmass + mj_setConst on the compiled
  model, gives the same model bit for bit (every array equal, checked on mujoco 4.0.1).
  """
  core.import_mjx()  # chooses the GL backend before mujoco's first import, which reads MUJOCO_GL
  import mujoco

  root = ElementTree.fromstring(xml_path(filename).read_text())
  _fuse_bodies(root)
  total_mass = None
  for compiler in root.iter("compiler"):
    if "settotalmass" in compiler.attrib:
      total_mass = float(compiler.attrib.pop("settotalmass"))
  mj_model = mujoco.MjModel.from_xml_string(ElementTree.tostring(root, encoding="unicode"))
  if total_mass is not None and total_mass > 0:  # MuJoCo's compiler ignores values <= 0
    mujoco.mj_setTotalmass(mj_model, total_mass)
    mujoco.mj_setConst(mj_model, mujoco.MjData(mj_model))
  return mj_model


def init_qpos(filename: str, mj_model) -> np.ndarray:
  """[nq] the reset pose: the XML's `<numeric name="init_qpos">` where it has one (ant.xml), as brax's
  `sys.init_q`, else MuJoCo's qpos0."""
  root = ElementTree.fromstring(xml_path(filename).read_text())
  for numeric in root.iter("numeric"):
    if numeric.attrib.get("name") == "init_qpos":
      return np.fromstring(numeric.attrib["data"], sep=" ").astype(np.float32)
  return np.asarray(mj_model.qpos0, np.float32)


@dataclasses.dataclass(frozen=True, eq=False)
class Physics:
  """A task's MJX model and its two physics calls.

  Attributes:
    mj_model, model: the host model and the device model (the config's solver options applied).
    init_q: [nq] reset pose.
    dt: seconds per control step, in float32 as brax's `sys.opt.timestep * n_frames`, so rewards
      divided by it round as brax's do.
    init: (qpos [nq], qvel [nv]) -> mjx.Data after `mjx.forward` (brax's `pipeline_init`).
    step: (mjx.Data, ctrl [A]) -> mjx.Data after n_frames physics steps (brax's `pipeline_step`).
  """

  mj_model: object
  model: object
  init_q: jax.Array
  dt: float
  init: Callable
  step: Callable

  @property
  def nq(self) -> int:
    return self.mj_model.nq

  @property
  def nv(self) -> int:
    return self.mj_model.nv


def make_physics(
  filename: str, n_frames: int, config: EnvConfig, adjust: Optional[Callable[[object], None]] = None
) -> Physics:
  """Loads brax's XML and puts it on the config's MJX implementation.

  Args:
    filename: the XML in brax's envs/assets.
    n_frames: physics steps per control step.
    config: solver caps and implementation (applied after `adjust`, so they override it).
    adjust: writes a task's own option changes into the host model (brax's ant sets mjx solver
      options), before the device copy is made.
  """
  mjx = core.import_mjx()
  mj_model = load_mj_model(filename)
  if adjust is not None:
    adjust(mj_model)
  model = core.put_model(mj_model, config)
  dt = float(np.float32(mj_model.opt.timestep) * np.float32(n_frames))

  def init(qpos: jax.Array, qvel: jax.Array):
    data = core.make_data(model, config.impl).replace(qpos=qpos, qvel=qvel)
    return mjx.forward(model, data)

  def step(data, ctrl: jax.Array):
    return jax.lax.scan(lambda d, _: (mjx.step(model, d), None), data.replace(ctrl=ctrl), (), n_frames)[0]

  return Physics(
    mj_model=mj_model, model=model, init_q=jnp.asarray(init_qpos(filename, mj_model)), dt=dt, init=init, step=step
  )


def reset_noise(
  key: jax.Array, physics: Physics, scale: float, qvel_normal: bool = False
) -> Tuple[jax.Array, jax.Array]:
  """brax's reset draw: (qpos [nq], qvel [nv]) = init_q + U(-scale, scale), and U(-scale, scale) or
  scale * N(0, 1) (halfcheetah, ant) for the velocity; the same key splitting as brax's tasks."""
  _, key_q, key_qd = jax.random.split(key, 3)
  qpos = physics.init_q + jax.random.uniform(key_q, (physics.nq,), minval=-scale, maxval=scale)
  if qvel_normal:
    qvel = scale * jax.random.normal(key_qd, (physics.nv,))
  else:
    qvel = jax.random.uniform(key_qd, (physics.nv,), minval=-scale, maxval=scale)
  return qpos, qvel


def torso_velocity(data0, data, dt: float) -> jax.Array:
  """[3] the root body's average world velocity over a control step (brax's forward reward)."""
  return (data.xpos[TORSO] - data0.xpos[TORSO]) / dt


def mean_velocity(obs: jax.Array, next_obs: jax.Array, index: int) -> jax.Array:
  """[...] the planner's stand-in for `torso_velocity`'s x entry, from observations only.

  The observations hold the instantaneous root velocity at the step's two ends; their mean is
  close to the average velocity over the step (the gap is bounded per env in tests/test_envs.py).
  """
  return 0.5 * (obs[..., index] + next_obs[..., index])


def ctrl_cost(weight: float, action: jax.Array) -> jax.Array:
  """[...] weight * |action|^2 over the last axis."""
  return weight * jnp.sum(jnp.square(action), axis=-1)


def inside(x: jax.Array, low: float, high: float) -> jax.Array:
  """low < x < high (brax's open health ranges), elementwise."""
  return (x > low) & (x < high)


@dataclasses.dataclass(frozen=True)
class ForwardTask:
  """brax's forward-locomotion task (halfcheetah's, swimmer's, hopper's, walker2d's, ant's terms).

  reward = forward_reward_weight * x velocity + healthy reward - ctrl_cost_weight * |action|^2; the
  healthy reward is `healthy_reward` on every step where unhealthy steps end the episode
  (terminate_when_unhealthy, brax's default), else `healthy_reward` * healthy and never done.

  Attributes:
    name, xml, n_frames: registry name, brax's XML, physics steps per control step.
    observation_size, action_size: O and A.
    reset_noise_scale: half-width of the uniform qpos (and qvel) reset noise.
    qvel_normal: the qvel noise is reset_noise_scale * N(0, 1) (ant) instead of uniform.
  """

  name: str
  xml: str
  n_frames: int
  observation_size: int
  action_size: int
  reset_noise_scale: float
  forward_reward_weight: float = 1.0
  ctrl_cost_weight: float = 0.0
  healthy_reward: float = 0.0
  terminate_when_unhealthy: bool = False
  qvel_normal: bool = False


def torso_x(data) -> jax.Array:
  """[] the root body's world x (brax's `x.pos[0, 0]`)."""
  return data.xpos[TORSO, 0]


def make_forward_env(
  task: ForwardTask,
  config: EnvConfig,
  observe: Callable,
  healthy: Optional[Callable] = None,
  x_position: Callable = torso_x,
  adjust: Optional[Callable[[object], None]] = None,
) -> Env:
  """The single env of a `ForwardTask`: brax's reset and step with the mjx pipeline.

  Args:
    task: the task's constants.
    config: solver options and implementation.
    observe: mjx.Data -> [O] observation.
    healthy: mjx.Data -> [] bool, or None for a task that is always healthy (never done).
    x_position: mjx.Data -> [] the x whose change over a step, over dt, is the forward velocity.
    adjust: the task's changes to the host model's options (`make_physics`).
  No auto-reset: after `done` the env steps on, and the caller decides when to reset, so every
  (s, a, s') pair it yields is a real simulator transition.
  """
  physics = make_physics(task.xml, task.n_frames, config, adjust)
  metric_names = ("reward_forward", "reward_ctrl", "reward_healthy", "x_position", "x_velocity")

  def reset(key: jax.Array) -> State:
    """key -> State; obs [O], reward and done 0."""
    qpos, qvel = reset_noise(key, physics, task.reset_noise_scale, task.qvel_normal)
    data = physics.init(qpos, qvel)
    zero = jnp.zeros(())
    return State(pipeline_state=data, obs=observe(data), reward=zero, done=zero, metrics=zeros(metric_names))

  def step(state: State, action: jax.Array) -> State:
    """(State, action [A]) -> State after n_frames physics steps; reward and done are brax's."""
    data0 = state.pipeline_state
    data = physics.step(data0, action)
    x_velocity = (x_position(data) - x_position(data0)) / physics.dt
    forward_reward = task.forward_reward_weight * x_velocity
    is_healthy = jnp.ones((), bool) if healthy is None else healthy(data)
    if task.terminate_when_unhealthy:
      healthy_reward = jnp.asarray(task.healthy_reward, jnp.float32)
      done = 1.0 - is_healthy.astype(jnp.float32)
    else:
      healthy_reward = task.healthy_reward * is_healthy.astype(jnp.float32)
      done = jnp.zeros(())
    cost = ctrl_cost(task.ctrl_cost_weight, action)
    metrics = dict(
      state.metrics,
      reward_forward=forward_reward,
      reward_ctrl=-cost,
      reward_healthy=healthy_reward,
      x_position=x_position(data),
      x_velocity=x_velocity,
    )
    return state.replace(
      pipeline_state=data, obs=observe(data), reward=forward_reward + healthy_reward - cost, done=done, metrics=metrics
    )

  return make_env(task.name, physics, config, reset, step, task.observation_size, task.action_size)


def forward_reward(
  task: ForwardTask, obs: jax.Array, action: jax.Array, next_obs: jax.Array, velocity_index: int
) -> jax.Array:
  """[...] the task's reward from observations (the planner's): `mean_velocity` for the forward
  term; the healthy reward as the env pays it with terminate_when_unhealthy (on every step)."""
  velocity = mean_velocity(obs, next_obs, velocity_index)
  return task.forward_reward_weight * velocity + task.healthy_reward - ctrl_cost(task.ctrl_cost_weight, action)


def make_env(
  name: str,
  physics: Physics,
  config: EnvConfig,
  reset: Callable,
  step: Callable,
  observation_size: int,
  action_size: int,
  action_box=None,
) -> Env:
  """The `core.Env` of a task's reset and step."""
  return Env(
    name=name,
    reset=reset,
    step=step,
    mj_model=physics.mj_model,
    mjx_model=physics.model,
    dt=physics.dt,
    observation_size=observation_size,
    action_size=action_size,
    impl=config.impl,
    action_box=action_box,
  )


def zeros(keys) -> dict:
  """A metrics dict of [] zeros (what brax's reset returns)."""
  zero = jnp.zeros(())
  return {k: zero for k in keys}


__all__ = [
  "ForwardTask",
  "Physics",
  "TORSO",
  "ctrl_cost",
  "forward_reward",
  "init_qpos",
  "inside",
  "load_mj_model",
  "make_env",
  "make_forward_env",
  "make_physics",
  "mean_velocity",
  "reset_noise",
  "torso_velocity",
  "torso_x",
  "xml_path",
  "zeros",
]
