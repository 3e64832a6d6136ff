"""mbrl-jax: Nagabandi et al. 2017 (model-based RL with model-free fine-tuning) on MJX, in JAX."""
from mbrl_jax._gl import choose_gl_backend

choose_gl_backend()  # before brax imports mujoco

from mbrl_jax.configs import (DataConfig, DistillConfig, DynamicsConfig, EnvConfig, MBMFConfig, MBRLConfig,
                              PlannerConfig, PPOConfig, PRESETS, get_preset)
from mbrl_jax.dynamics import DynamicsModel, DynamicsParams, make_dynamics
from mbrl_jax.envs import halfcheetah_reward, make_env
from mbrl_jax.planning import PlanInfo, PlannerState, init_planner_state, make_planner, plan

__all__ = [
    "DataConfig", "DynamicsConfig", "EnvConfig", "MBRLConfig", "PlannerConfig", "PRESETS", "get_preset",
    "DistillConfig", "MBMFConfig", "PPOConfig",
    "DynamicsModel", "DynamicsParams", "make_dynamics",
    "halfcheetah_reward", "make_env",
    "PlanInfo", "PlannerState", "init_planner_state", "make_planner", "plan",
]
