"""The model-free stage: brax PPO, from the distilled policy (MB-MF) or from scratch (MF).

brax's `ppo.train` runs the whole PPO loop on device; it takes initial parameters through
`restore_params` = (normalizer, policy, value) and builds its networks with the distillation's
`network_factory`, so the fine-tuned policy is the distilled one, parameter for parameter.
"""

from __future__ import annotations

import contextlib
import time
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
from brax.training.agents.ppo import train as ppo

from mbrl_jax import distill as distill_lib
from mbrl_jax.configs import DistillConfig, PPOConfig
from mbrl_jax.envs import brax_env


def _device_put_replicated(x, devices):
  """jax.device_put_replicated, removed in jax 0.10, from public APIs (a leading device axis)."""
  sharding = jax.sharding.NamedSharding(
    jax.sharding.Mesh(np.array(devices), ("devices",)), jax.sharding.PartitionSpec("devices")
  )
  return jax.tree.map(lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * len(devices)), sharding), x)


@contextlib.contextmanager
def _brax_jax_compat():
  """brax 0.14.2's PPO still calls jax.device_put_replicated (google/brax#671); lend it while PPO
  runs, leaving jax as it was afterwards."""
  missing = "device_put_replicated" not in vars(jax)
  if missing:
    jax.device_put_replicated = _device_put_replicated
  try:
    yield
  finally:
    if missing:
      del jax.device_put_replicated


def train_ppo(
  env,
  config: PPOConfig,
  networks_config: DistillConfig,
  episode_length: int,
  seed: int,
  init: Optional[distill_lib.PolicyParams] = None,
  env_steps_offset: int = 0,
  stage: str = "ppo",
  log: Callable[[str], None] = print,
  check: Callable[[], None] = lambda: None,
  on_row: Callable[[dict], None] = lambda row: None,
):
  """Runs brax PPO; returns (PolicyParams, one row per evaluation).

  Args:
    env: the unwrapped env (`envs.make_env`; PPO gets it through `brax_env.BraxEnv` and adds its
      episode, auto-reset and vmap wrappers).
    init: start from these parameters (the value network too unless None is passed there); None
      starts from brax's initialization.
    env_steps_offset: real env steps spent before this stage (the MB stage for MB-MF), added to
      each row's `env_steps` so curves line up as in the paper's figures.
    check: called after each evaluation; it raises to stop the stage (interrupts.Watch.check).
    on_row: gets each evaluation's row as it comes.
  """
  rows = []
  start = time.perf_counter()

  def progress(num_steps, metrics):
    reward = float(metrics["eval/episode_reward"])
    rows.append(
      {
        "stage": stage,
        "ppo_steps": int(num_steps),
        "env_steps": env_steps_offset + int(num_steps),
        "return_mean": reward,
        "return_std": float(metrics.get("eval/episode_reward_std", np.nan)),
        "time_s": time.perf_counter() - start,
      }
    )
    log(
      f"[{stage}] {int(num_steps):>10d} PPO steps  eval return {reward:8.1f}  "
      f"({rows[-1]['time_s']:.0f}s{', includes compilation' if len(rows) <= 2 else ''})"
    )
    on_row(rows[-1])
    check()

  restore = None
  if init is not None:
    restore = (init.normalizer, init.policy, init.value)
  with _brax_jax_compat():
    _, params, _ = ppo.train(
      environment=brax_env.as_brax_env(env),
      num_timesteps=config.num_timesteps,
      episode_length=episode_length,
      num_envs=config.num_envs,
      batch_size=config.batch_size,
      num_minibatches=config.num_minibatches,
      unroll_length=config.unroll_length,
      num_updates_per_batch=config.num_updates_per_batch,
      learning_rate=config.learning_rate,
      entropy_cost=config.entropy_cost,
      discounting=config.discounting,
      reward_scaling=config.reward_scaling,
      normalize_observations=True,
      network_factory=distill_lib.network_factory(networks_config),
      seed=seed,
      num_evals=config.num_evals,
      num_eval_envs=config.num_eval_envs,
      deterministic_eval=True,
      restore_params=restore,
      restore_value_fn=init is not None and init.value is not None,
      progress_fn=progress,
    )
  params = jax.device_get(params)
  return distill_lib.PolicyParams(normalizer=params[0], policy=params[1], value=params[2]), rows
