"""Named presets of a run (`--preset`) and the packing of runs into programs."""

from __future__ import annotations

from types import MappingProxyType
from typing import Mapping

from mbrl_jax.configs._validate import ConfigError
from mbrl_jax.configs.overrides import replace
from mbrl_jax.configs.schemas import CEMConfig, DataConfig, DynamicsConfig, EnvConfig, MBRLConfig, RandomShootingConfig

# Sized so `make run-halfcheetah` finishes within ~15 minutes on a 2-core CPU (docs/RESULTS.md).
# float32, not 'auto': 'auto' times one plan() per dtype, so on a busy host its choice (and with it
# every metric after D_RAND) could differ between two runs of the same command.
CPU = MBRLConfig(
  env=EnvConfig(episode_length=1000),
  dynamics=DynamicsConfig(hidden_sizes=(256, 256), epochs=60, batch_size=256, predict_dtype="float32"),
  planner=RandomShootingConfig(horizon=10, num_candidates=500),
  data=DataConfig(random_episodes=20, mpc_episodes=2),
  iterations=8,
)

# The reference report's settings: lr 1e-3, 1000-step episodes, 15 iterations, H = 15, K = 1000.
PAPER = MBRLConfig(
  env=EnvConfig(episode_length=1000),
  dynamics=DynamicsConfig(hidden_sizes=(500, 500), epochs=60, batch_size=512, learning_rate=1e-3),
  planner=RandomShootingConfig(horizon=15, num_candidates=1000),
  data=DataConfig(random_episodes=20, mpc_episodes=10),
  iterations=15,
)

# PETS (Chua et al. 2018) from mbrl-lib's HalfCheetah settings: a 7-member probabilistic ensemble
# (4 x 200 SiLU, 5 elites), CEM 400 x 5 iterations over H = 30 with 20 TS-inf particles, one 1000-step
# episode per iteration after one random episode, the model retrained every episode: 50 k real steps
# in 49 iterations. Sized for a GPU.
PETS = MBRLConfig(
  env=EnvConfig(episode_length=1000),
  dynamics=DynamicsConfig(
    kind="pe",
    hidden_sizes=(200, 200, 200, 200),
    activation="silu",
    ensemble_size=7,
    num_elites=5,
    propagation="ts_inf",
    learning_rate=3e-4,
    weight_decay=5e-5,
    batch_size=256,
    epochs=20,
    val_fraction=0.1,
  ),
  planner=CEMConfig(horizon=30, num_candidates=400, num_particles=20, iterations=5, elite_fraction=0.16, alpha=0.1),
  data=DataConfig(random_episodes=1, mpc_episodes=1),
  iterations=49,
)

# PETS' ingredients sized for the 2-core CPU's <= 15 minutes (docs/RESULTS.md says what was tried):
# a 3-member probabilistic ensemble (3 x 200 SiLU) planned by its elites' mean prediction, CEM
# 150 x 3 iterations over H = 15, 20 random episodes first (cheap here, and the model needs them)
# and 60 epochs per iteration (20 left the model underfit: val loss 0.75 vs 0.25).
PETS_CPU = MBRLConfig(
  env=EnvConfig(episode_length=1000),
  dynamics=DynamicsConfig(
    kind="pe",
    hidden_sizes=(200, 200, 200),
    activation="silu",
    ensemble_size=3,
    num_elites=3,
    propagation="expectation",
    learning_rate=1e-3,
    weight_decay=5e-5,
    batch_size=256,
    epochs=60,
    val_fraction=0.1,
    predict_dtype="float32",
  ),
  planner=CEMConfig(horizon=15, num_candidates=150, num_particles=1, iterations=3, elite_fraction=0.1, alpha=0.1),
  data=DataConfig(random_episodes=20, mpc_episodes=1),
  iterations=12,
)

# pets-cpu run on to 50 k real steps (20 random episodes + 30 MPC episodes), PETS' budget, for the
# sample-efficiency curve on the 2-core CPU (docs/RESULTS.md).
PETS_CPU_50K = replace(PETS_CPU, iterations=30)

PRESETS = {"cpu": CPU, "paper": PAPER, "pets": PETS, "pets-cpu": PETS_CPU, "pets-cpu-50k": PETS_CPU_50K}

# The fields a run's program takes as data (marked `packed` in the schemas; mbrl.RunParams), with
# the value `program_config` gives them. Every other field shapes the program.
PACKED_FIELDS = MBRLConfig.packed_fields()


def program_config(config: MBRLConfig) -> MBRLConfig:
  """`config` with its packed fields at fixed values: runs with equal program configs share one
  compiled program (runner.py packs them on a run axis)."""
  return replace(config, **PACKED_FIELDS)


# What an env changes in every preset, where it needs it (mbrl-lib keeps such rows as per-env
# override files): applied by `get_preset(name, env)` before the user's own options, so a flag or
# `--set` still wins. An env without a row runs the presets as they are. The tables are read-only
# (no process-wide state to change): a user's own env takes its fields through the options,
# `--set` or `configs.replace`.
ENV_OVERRIDES: Mapping[str, dict] = MappingProxyType(
  {
    # The pole falls within a few random steps, so D_RAND needs more (short) episodes, and a short
    # horizon cannot tell a recoverable state from a lost one, even with the simulator as the model
    # (docs/RESULTS.md has the measurements; mbrl-lib plans 45 steps ahead here).
    "inverted_pendulum": {"planner.horizon": 30, "data.random_episodes": 200},
  }
)

# What an env changes in one preset, applied after its ENV_OVERRIDES row.
ENV_PRESET_OVERRIDES: Mapping[tuple, dict] = MappingProxyType(
  {
    # Random shooting did not hold the pole even with the simulator as the model; CEM at 100 x 3 did
    # (300 of 300 steps on the simulator; 1000 with the learned model and the planner's objective),
    # and one MPC episode per iteration retrains the model sooner (docs/RESULTS.md).
    ("inverted_pendulum", "cpu"): {
      "planner": "cem",
      "planner.num_candidates": 100,
      "planner.iterations": 3,
      "data.mpc_episodes": 1,
    },
  }
)


def get_preset(name: str, env: str | None = None) -> MBRLConfig:
  """The preset `name`; with `env`, for that env: `env.name` set, then the env's ENV_OVERRIDES row
  and its ENV_PRESET_OVERRIDES row for `name` applied."""
  if name not in PRESETS:
    raise ConfigError("preset", f"must be one of {sorted(PRESETS)}", name)
  if env is None:
    return PRESETS[name]
  config = replace(PRESETS[name], **{"env.name": env, **ENV_OVERRIDES.get(env, {})})
  return replace(config, **ENV_PRESET_OVERRIDES.get((env, name), {}))
