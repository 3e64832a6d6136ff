"""Step counts a config implies (the memory estimates, which need env dimensions, are in mbrl_jax.preflight)."""

from __future__ import annotations

from mbrl_jax.configs.schemas import MBRLConfig


def real_steps(config: MBRLConfig, iteration: int) -> int:
  """Real env steps Algorithm 1 has taken by the end of `iteration` (0 = D_RAND)."""
  return config.env.episode_length * (config.data.random_episodes + iteration * config.data.mpc_episodes)


def dataset_slots(config: MBRLConfig) -> int:
  """Transitions D_RAND + D_RL hold (D_RL keeps every iteration, aggregated or not: mbrl.d_rl_capacity)."""
  return real_steps(config, config.iterations)
