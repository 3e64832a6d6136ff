"""mbrl-jax: Nagabandi et al. 2017 (model-based RL with model-free fine-tuning) on MJX, in JAX."""
from mbrl_jax._gl import choose_gl_backend as setup_gl
from mbrl_jax.api import Result, run_mbmf, run_sweep, train
from mbrl_jax.configs import (CEMConfig, ConfigError, DataConfig, DistillConfig, DynamicsConfig, EnvConfig, ICEMConfig, MBMFConfig,
                              MBRLConfig, MPPIConfig, PPOConfig, PRESETS, RandomShootingConfig,
                              get_preset, replace)
from mbrl_jax.envs import action_bounds, halfcheetah_reward, make_env
from mbrl_jax.models import (DynamicsModel, DynamicsParams, ProbabilisticEnsemble, ProbabilisticParams,
                             make_dynamics_fn, make_model)
from mbrl_jax.planning import (PlanInfo, PlannerState, evaluate_sequences, init_planner_state, make_oracle,
                               make_planner, plan)

__all__ = [
    "train", "run_sweep", "run_mbmf", "Result", "replace", "ConfigError",
    "setup_gl",
    "DataConfig", "DynamicsConfig", "EnvConfig", "MBRLConfig", "PRESETS", "get_preset",
    "RandomShootingConfig", "CEMConfig", "ICEMConfig", "MPPIConfig",
    "DistillConfig", "MBMFConfig", "PPOConfig",
    "DynamicsModel", "DynamicsParams", "ProbabilisticEnsemble", "ProbabilisticParams", "make_dynamics_fn",
    "make_model",
    "action_bounds", "halfcheetah_reward", "make_env",
    "PlanInfo", "PlannerState", "evaluate_sequences", "init_planner_state", "make_oracle", "make_planner", "plan",
]
