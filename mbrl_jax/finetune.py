"""The model-free stage: brax PPO, from the distilled policy (MB-MF) or from scratch (MF).

brax's `ppo.train` runs the whole PPO loop on device; it takes initial parameters through
`restore_params` = (normalizer, policy, value) and builds its networks with the distillation's
`network_factory`, so the fine-tuned policy is the distilled one, parameter for parameter.
"""

from __future__ import annotations

import contextlib
import logging
import math
import time
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np
from brax.training.agents.ppo import train as ppo

from mbrl_jax import distill as distill_lib
from mbrl_jax import interrupts
from mbrl_jax.configs import DistillConfig, PPOConfig
from mbrl_jax.envs import brax_env

logger = logging.getLogger(__name__)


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


# PPOConfig's fields that are brax ppo.train's keyword arguments of the same name.
_SAME_NAME = (
  "num_envs",
  "batch_size",
  "num_minibatches",
  "unroll_length",
  "num_updates_per_batch",
  "learning_rate",
  "entropy_cost",
  "discounting",
  "reward_scaling",
  "gae_lambda",
  "clipping_epsilon",
  "desired_kl",
  "max_grad_norm",
)


def brax_ppo_kwargs(config: PPOConfig) -> dict:
  """brax `ppo.train`'s keyword arguments that the config sets (its schedule as brax names it)."""
  schedule = None if config.learning_rate_schedule == "none" else config.learning_rate_schedule.upper()
  return {**{name: getattr(config, name) for name in _SAME_NAME}, "learning_rate_schedule": schedule}


def brax_steps(config: PPOConfig) -> int:
  """The env steps brax's ppo.train runs for `num_timesteps`: whole training steps of batch_size x
  unroll_length x num_minibatches env steps per evaluation interval (brax rounds up)."""
  per_step = config.batch_size * config.unroll_length * config.num_minibatches
  intervals = max(config.num_evals - 1, 1)
  return intervals * math.ceil(config.num_timesteps / (intervals * per_step)) * per_step


def train_ppo(
  env,
  config: PPOConfig,
  networks_config: DistillConfig,
  episode_length: int,
  seed: int,
  evaluate: Callable[[distill_lib.PolicyParams], dict],
  init: Optional[distill_lib.PolicyParams] = None,
  env_steps_offset: int = 0,
  stage: str = "ppo",
  on_row: Callable[[dict], None] = lambda row: None,
):
  """Runs brax PPO; returns (PolicyParams, one row per evaluation).

  Args:
    env: the unwrapped env (`envs.make_env`; PPO gets it through `brax_env.BraxEnv` and adds its
      episode, auto-reset and vmap wrappers).
    evaluate: PolicyParams -> the row's evaluation columns (return_mean, ...); scores the initial parameters and the policy after each
      of PPO's `num_evals - 1` training epochs (evaluator.make_evaluator, the evaluator of every MB-MF
      stage; brax's own evaluator is switched off so that no stage is scored differently).
    init: start from these parameters (the value network too unless None is passed there); None
      starts from brax's initialization.
    env_steps_offset: real env steps spent before this stage (the MB stage for MB-MF), added to
      each row's `env_steps` so curves line up as in the paper's figures.
    on_row: gets each evaluation's row as it comes.
  """
  rows = []
  start = time.perf_counter()
  if brax_steps(config) != config.num_timesteps:
    logger.info(
      f"[{stage}] brax's PPO runs {brax_steps(config)} env steps for ppo.num_timesteps {config.num_timesteps} "
      f"(whole training steps of {config.batch_size * config.unroll_length * config.num_minibatches})"
    )

  def on_params(num_steps, make_policy, params):
    del make_policy
    columns = evaluate(distill_lib.PolicyParams(*params))
    rows.append(
      {
        "stage": stage,
        "ppo_steps": int(num_steps),
        "env_steps": env_steps_offset + int(num_steps),
        **columns,
        "time_s": time.perf_counter() - start,
      }
    )
    r = rows[-1]
    logger.info(
      f"[{stage}] {int(num_steps):>10d} PPO steps  eval return {r['return_mean']:8.1f} "
      f"[{r['return_min']:.1f}, {r['return_max']:.1f}] ({r['time_s']:.0f}s"
      f"{', includes compilation' if len(rows) <= 2 else ''})"
    )
    on_row(r)
    interrupts.check()  # a safe point after each evaluation

  restore = None
  if init is not None:
    restore = (init.normalizer, init.policy, init.value)
  with _brax_jax_compat():
    _, params, _ = ppo.train(
      environment=brax_env.as_brax_env(env),
      num_timesteps=config.num_timesteps,
      episode_length=episode_length,
      **brax_ppo_kwargs(config),
      normalize_observations=True,
      network_factory=distill_lib.network_factory(networks_config),
      seed=seed,
      num_evals=config.num_evals,
      run_evals=False,
      restore_params=restore,
      restore_value_fn=init is not None and init.value is not None,
      policy_params_fn=on_params,
    )
  params = jax.device_get(params)
  return distill_lib.PolicyParams(normalizer=params[0], policy=params[1], value=params[2]), rows
