"""What a run is checked against before it writes anything: the env it names, the directory it
writes, the MJX implementation it asks for and the memory its buffers need.

It sits above `configs` (a leaf) and `envs`, since the sizes need the env's dimensions. Every
check raises `ConfigError` naming a field (`OverMemory` names every field that sizes the largest
buffer, so that a caller can name the one its user typed).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple, Optional

from mbrl_jax import envs
from mbrl_jax.configs import ConfigError, MBRLConfig, real_steps


class Part(NamedTuple):
  """One buffer of `memory_parts`: what it is, the fields that size it, its bytes."""

  what: str
  fields: tuple
  bytes: int


class Oversize(ConfigError):
  """A size that cannot run here; `fields` are those that set it (`field` is the first), so that a
  caller names the one its user typed."""

  fields: tuple = ()


class OverMemory(Oversize):
  """The buffers need more than the device has; `fields` size the largest (`field` is the first)."""

  def __init__(self, part: Part, total: int, available: int, where: str, runs: int):
    self.fields = part.fields
    many = f" for {runs} runs" if runs > 1 else ""
    super().__init__(
      part.fields[0],
      f"{part.what} need ~{part.bytes / 2**30:.1f} GiB ({', '.join(part.fields)}; ~{total / 2**30:.1f} GiB in "
      f"all{many}), more than the {available / 2**30:.1f} GiB of {where}",
    )


def env_dims(name: str, module: Optional[str] = None) -> tuple:
  """(observation, action) sizes of a registered env, without building it."""
  spec = envs.get_spec(name, module)
  return spec.observation_size, spec.action_size


def dataset_bytes(config: MBRLConfig, seeds: int = 1) -> int:
  """Bytes of D_RAND + D_RL (obs, action, next obs as float32, a flag per slot) for `seeds` seeds."""
  obs_dim, action_dim = env_dims(config.env.name, config.env.module)
  return seeds * real_steps(config, config.iterations) * (4 * (2 * obs_dim + action_dim) + 1)


def _params(config: MBRLConfig) -> int:
  """Weights of the whole ensemble (a 'pe' member has a mean and a log-variance head)."""
  obs_dim, action_dim = env_dims(config.env.name, config.env.module)
  d = config.dynamics
  widths = [obs_dim + action_dim, *d.hidden_sizes, obs_dim * (2 if d.kind == "pe" else 1)]
  return d.ensemble_size * sum(a * b + b for a, b in zip(widths[:-1], widths[1:]))


def memory_parts(config: MBRLConfig, runs: int = 1) -> list:
  """The largest buffers `runs` packed runs of `config` need at once (a list of Part); a rough upper
  estimate, made before anything is allocated, so that a size which cannot fit is refused with
  its fields named instead of failing inside XLA:

  - one control step's imagined rollout over the batch of MPC envs: K x P particles through the
    planning members (all of them for the members' mean) at the widest layer (an oracle planner
    steps K x P simulator states instead, bounded at 16 kB each);
  - the K x H x A candidate sequences of those envs;
  - the ensemble's weights with Adam's two moments and the gradients;
  - one training step's activations (forward and backward) of every member;
  - D_RAND + D_RL (`dataset_bytes`).
  """
  obs_dim, action_dim = env_dims(config.env.name, config.env.module)
  d, p = config.dynamics, config.planner
  members = d.planning_members if d.propagation == "expectation" else 1
  n_envs = config.data.mpc_episodes
  if d.kind == "oracle":
    rollout = n_envs * p.num_candidates * p.num_particles * 16_384
  else:
    rollout = 4 * n_envs * p.num_candidates * p.num_particles * (members * max(d.hidden_sizes) * 2 + 4 * obs_dim)
  sizes_rollout = (
    "planner.num_candidates",
    "planner.num_particles",
    "dynamics.ensemble_size",
    "dynamics.hidden_sizes",
    "data.mpc_episodes",
  )
  parts = [
    Part("the planner's imagined rollouts", sizes_rollout, rollout),
    Part(
      "the planner's candidate sequences",
      ("planner.horizon", "planner.num_candidates", "data.mpc_episodes"),
      4 * 3 * n_envs * p.num_candidates * p.horizon * action_dim,
    ),
    Part(
      "the model's weights and Adam state", ("dynamics.hidden_sizes", "dynamics.ensemble_size"), 4 * 4 * _params(config)
    ),
    Part(
      "a training step's activations",
      ("dynamics.batch_size", "dynamics.hidden_sizes", "dynamics.ensemble_size"),
      4 * 3 * d.ensemble_size * d.batch_size * sum(d.hidden_sizes),
    ),
    Part(
      "D_RAND + D_RL",
      ("iterations", "data.random_episodes", "data.mpc_episodes", "env.episode_length"),
      dataset_bytes(config),
    ),
  ]
  return [q._replace(bytes=runs * q.bytes) for q in parts]


def over_memory(config: MBRLConfig, available: int, runs: int = 1) -> "Optional[tuple]":
  """(the largest Part, total bytes) when `runs` runs of `config` need more than `available`
  bytes; None when they fit."""
  parts = memory_parts(config, runs)
  total = sum(q.bytes for q in parts)
  if total <= available:
    return None
  return max(parts, key=lambda q: q.bytes), total


def device_memory() -> tuple:
  """(bytes, where) of the first device's memory: an accelerator's own, else this machine's."""
  import jax

  device = jax.devices()[0]
  stats = device.memory_stats() if device.platform != "cpu" else None
  if stats and stats.get("bytes_limit"):
    return int(stats["bytes_limit"]), f"{device.device_kind}'s memory"
  try:
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"), "this machine's memory"
  except (ValueError, OSError, AttributeError):
    return 1 << 62, "memory"


def check_memory(config: MBRLConfig, runs: int = 1) -> None:
  """OverMemory where `runs` packed runs of `config` cannot fit in the first device's memory."""
  available, where = device_memory()
  over = over_memory(config, available, runs)
  if over is not None:
    raise OverMemory(*over, available, where, runs)


WORK_FIELDS = (
  "planner.horizon",
  "planner.num_candidates",
  "planner.num_particles",
  "planner.iterations",
  "data.mpc_episodes",
  "dynamics.hidden_sizes",
)
MAX_EPISODE_S = 86_400.0  # an MPC episode estimated past a day is refused, not started
SIM_STEP_FLOPS = 5e6  # an oracle planner's simulator step, roughly (MJX HalfCheetah)


def planner_flops(config: MBRLConfig) -> float:
  """A rough count of the floating-point operations of one control step's planning: K x P
  sequences of H model calls per refinement iteration, over the batch of MPC envs."""
  d, p = config.dynamics, config.planner
  sequences = config.data.mpc_episodes * p.num_candidates * p.num_particles * p.horizon * getattr(p, "iterations", 1)
  if d.kind == "oracle":
    return sequences * SIM_STEP_FLOPS
  members = d.planning_members if d.propagation == "expectation" else 1
  return sequences * 2.0 * members * _params(config) / d.ensemble_size


def device_flops() -> tuple:
  """(a rough sustained float32 FLOP/s, what it is) of the first device: 1e13 for an accelerator,
  2e10 per core for a CPU."""
  import jax

  device = jax.devices()[0]
  if device.platform != "cpu":
    return 1e13, device.device_kind
  cores = os.cpu_count() or 1
  return 2e10 * cores, f"this machine's {cores} CPU cores"


class TooSlow(Oversize):
  """One MPC episode would take longer than MAX_EPISODE_S by a rough estimate."""

  def __init__(self, flops: float, seconds: float, where: str, episode_length: int):
    self.fields = WORK_FIELDS
    super().__init__(
      WORK_FIELDS[0],
      f"the planner's work, ~{flops:.1e} FLOPs per control step ({', '.join(WORK_FIELDS)}), would take "
      f"~{seconds / 86_400:.1f} days per MPC episode of {episode_length} steps on {where} (a rough estimate; "
      f"the bound is {MAX_EPISODE_S / 86_400:.0f} day)",
    )


def check_work(config: MBRLConfig) -> None:
  """TooSlow where one MPC episode's planning would take more than a day here (roughly)."""
  flops = planner_flops(config)
  rate, where = device_flops()
  seconds = flops / rate * config.env.episode_length
  if seconds > MAX_EPISODE_S:
    raise TooSlow(flops, seconds, where, config.env.episode_length)


def check_impl(config: MBRLConfig) -> None:
  """MuJoCo Warp only where its package imports (the env would refuse it later, after writing)."""
  from mbrl_jax.envs import core

  core.check_impl(config.env.impl)


def check_out(out: "Path | str", field: str = "out") -> Path:
  """`out` as a Path if it can be a directory to write into: not '', not a file, not under a file,
  writable where it exists."""
  if str(out) in ("", "."):
    raise ConfigError(field, "must name a directory", str(out))
  out = Path(out)
  for parent in [out, *out.parents]:
    if parent.exists() and not parent.is_dir():
      raise ConfigError(field, f"{parent} is a file, not a directory")
    if parent.exists():
      if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(field, f"{parent} is not writable")
      break
  return out


def check_run(config: MBRLConfig, runs: int = 1) -> None:
  """Everything about `config` that the env registry and the device decide: its env is registered,
  its MJX implementation imports, `runs` packed runs of it fit in memory, and an MPC episode's
  planning takes less than a day by a rough estimate."""
  envs.get_spec(config.env.name, config.env.module)
  check_impl(config)
  check_memory(config, runs)
  check_work(config)
