"""Frozen, validated configs by job: the schemas of a run (`schemas`), dotted-field changes
(`overrides`), named presets and program packing (`presets`), sizes known before allocation
(`sizes`: step counts) and MB-MF's configs (`mbmf`). Every rule raises `ConfigError` naming its dotted field.

Everything is re-exported here: `from mbrl_jax import configs; configs.replace(configs.CPU, ...)`.
"""

from mbrl_jax.configs._validate import ConfigError
from mbrl_jax.configs.mbmf import (
  LR_SCHEDULES,
  MBMF_PRESETS,
  MBMF_STAGES,
  CriticConfig,
  DistillConfig,
  MBMFConfig,
  PPOConfig,
  get_mbmf_preset,
)
from mbrl_jax.configs.overrides import build, flat, parse_overrides, parse_value, replace
from mbrl_jax.configs.presets import (
  CPU,
  ENV_OVERRIDES,
  ENV_PRESET_OVERRIDES,
  PACKED_FIELDS,
  PAPER,
  PETS,
  PETS_CPU,
  PETS_CPU_50K,
  PRESETS,
  get_preset,
  program_config,
)
from mbrl_jax.configs.schemas import (
  ACTIVATIONS,
  ENV_IMPLS,
  MODEL_KINDS,
  PLANNER_CONFIGS,
  PLANNER_NAMES,
  PREDICT_DTYPES,
  PROPAGATIONS,
  CEMConfig,
  DataConfig,
  DynamicsConfig,
  EnvConfig,
  ICEMConfig,
  MBRLConfig,
  MPPIConfig,
  RandomShootingConfig,
  planner_name,
  with_planner,
)
from mbrl_jax.configs.sizes import dataset_slots, real_steps

__all__ = [
  "ConfigError",
  "MBMF_PRESETS",
  "get_mbmf_preset",
  "MBMF_STAGES",
  "LR_SCHEDULES",
  "CriticConfig",
  "DistillConfig",
  "MBMFConfig",
  "PPOConfig",
  "build",
  "flat",
  "parse_overrides",
  "parse_value",
  "replace",
  "CPU",
  "ENV_OVERRIDES",
  "ENV_PRESET_OVERRIDES",
  "PACKED_FIELDS",
  "PAPER",
  "PETS",
  "PETS_CPU",
  "PETS_CPU_50K",
  "PRESETS",
  "get_preset",
  "program_config",
  "ACTIVATIONS",
  "ENV_IMPLS",
  "MODEL_KINDS",
  "PLANNER_CONFIGS",
  "PLANNER_NAMES",
  "PREDICT_DTYPES",
  "PROPAGATIONS",
  "CEMConfig",
  "DataConfig",
  "DynamicsConfig",
  "EnvConfig",
  "ICEMConfig",
  "MBRLConfig",
  "MPPIConfig",
  "RandomShootingConfig",
  "planner_name",
  "with_planner",
  "dataset_slots",
  "real_steps",
]
