"""Sizes a config implies, known before anything is allocated (the CLI refuses what cannot fit)."""

from __future__ import annotations

from typing import NamedTuple, Optional

from mbrl_jax.configs.schemas import MBRLConfig


def env_dims(name: str) -> tuple:
  """(observation, action) sizes of a registered env, without building it."""
  from mbrl_jax import envs

  spec = envs.REGISTRY[name]
  return spec.observation_size, spec.action_size


def real_steps(config: MBRLConfig, iteration: int) -> int:
  """Real env steps Algorithm 1 has taken by the end of `iteration` (0 = D_RAND)."""
  return config.env.episode_length * (config.data.random_episodes + iteration * config.data.mpc_episodes)


def dataset_slots(config: MBRLConfig) -> int:
  """Transitions D_RAND + D_RL hold (D_RL keeps every iteration, aggregated or not: mbrl.d_rl_capacity)."""
  return real_steps(config, config.iterations)


def dataset_bytes(config: MBRLConfig, seeds: int = 1) -> int:
  """Bytes of D_RAND + D_RL (obs, action, next obs as float32, a flag per slot) for `seeds` seeds."""
  obs_dim, action_dim = env_dims(config.env.name)
  return seeds * dataset_slots(config) * (4 * (2 * obs_dim + action_dim) + 1)


def _params(config: MBRLConfig) -> int:
  """Weights of the whole ensemble (a 'pe' member has a mean and a log-variance head)."""
  obs_dim, action_dim = env_dims(config.env.name)
  d = config.dynamics
  widths = [obs_dim + action_dim, *d.hidden_sizes, obs_dim * (2 if d.kind == "pe" else 1)]
  return d.ensemble_size * sum(a * b + b for a, b in zip(widths[:-1], widths[1:]))


class Part(NamedTuple):
  """One buffer of `memory_parts`: what it is, the fields that size it, its bytes."""

  what: str
  fields: tuple
  bytes: int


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
  obs_dim, action_dim = env_dims(config.env.name)
  d, p = config.dynamics, config.planner
  members = d.planning_members if d.propagation == "expectation" else 1
  envs = config.data.mpc_episodes
  if d.kind == "oracle":
    rollout = envs * p.num_candidates * p.num_particles * 16_384
  else:
    rollout = 4 * envs * p.num_candidates * p.num_particles * (members * max(d.hidden_sizes) * 2 + 4 * obs_dim)
  parts = [
    Part(
      "the planner's imagined rollouts",
      (
        "planner.num_candidates",
        "planner.num_particles",
        "dynamics.ensemble_size",
        "dynamics.hidden_sizes",
        "data.mpc_episodes",
      ),
      rollout,
    ),
    Part(
      "the planner's candidate sequences",
      ("planner.horizon", "planner.num_candidates", "data.mpc_episodes"),
      4 * 3 * envs * p.num_candidates * p.horizon * action_dim,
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
