"""mbrl-jax: Nagabandi et al. 2017 (model-based RL with model-free fine-tuning) on MJX, in JAX.

The names below load their module on first use (PEP 562), so `import mbrl_jax.configs` stays a leaf
that imports no body."""

from __future__ import annotations

import importlib

_EXPORTS = {
  "mbrl_jax.api": (
    "train",
    "sweep_mbpo",
    "train_mbpo",
    "run_sweep",
    "saved_config",
    "run_mbmf",
    "evaluate",
    "render_video",
    "compare_mbmf",
    "Result",
  ),
  "mbrl_jax.configs": (
    "replace",
    "ConfigError",
    "DataConfig",
    "DynamicsConfig",
    "EnvConfig",
    "MBRLConfig",
    "PRESETS",
    "get_preset",
    "RandomShootingConfig",
    "CEMConfig",
    "ICEMConfig",
    "MPPIConfig",
    "DistillConfig",
    "MBMFConfig",
    "MBPOConfig",
    "PPOConfig",
  ),
  "mbrl_jax.process": ("setup_gl",),
  "mbrl_jax.models": (
    "DynamicsModel",
    "DynamicsParams",
    "ProbabilisticEnsemble",
    "ProbabilisticParams",
    "make_dynamics_fn",
    "make_model",
  ),
  "mbrl_jax.envs": ("action_bounds", "make_env"),
  "mbrl_jax.planning": (
    "PlanInfo",
    "PlannerState",
    "evaluate_sequences",
    "init_planner_state",
    "make_oracle",
    "make_planner",
    "plan",
  ),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}
_ALIASES = {"setup_gl": "choose_gl_backend"}
__all__ = list(_MODULE_OF)


def __getattr__(name: str):
  if name not in _MODULE_OF:
    raise AttributeError(f"module 'mbrl_jax' has no attribute {name!r}")
  value = getattr(importlib.import_module(_MODULE_OF[name]), _ALIASES.get(name, name))
  globals()[name] = value  # looked up once
  return value


def __dir__() -> list:
  return sorted(set(globals()) | set(__all__))
