"""Dynamics models: the paper's deterministic ensemble and PETS' probabilistic ensemble.

Both share one interface: `init(key) -> params`, the training hooks `sample_loss`, `penalty` and
`finish_training` (training.py), `predict(params, obs, action)` (the members' mean) and
`member_predictions` for trajectory sampling; `make_dynamics_fn(model)` turns either into the keyed
dynamics function the planners take.
"""

from __future__ import annotations

from mbrl_jax.configs import DynamicsConfig
from mbrl_jax.models.deterministic import MLP, DynamicsModel, DynamicsNormalizer, DynamicsParams
from mbrl_jax.models.probabilistic import GaussianMLP, ProbabilisticEnsemble, ProbabilisticParams
from mbrl_jax.models.propagation import make_dynamics_fn, mean_dynamics_fn, member_of_rows


def make_model(config: DynamicsConfig, obs_dim: int, action_dim: int) -> DynamicsModel:
  """The config's model: 'pe' a ProbabilisticEnsemble, else (also for the oracle, whose learned
  model only fills the metrics) the deterministic ensemble."""
  klass = ProbabilisticEnsemble if config.kind == "pe" else DynamicsModel
  return klass(config=config, obs_dim=obs_dim, action_dim=action_dim)


__all__ = [
  "MLP",
  "DynamicsModel",
  "DynamicsNormalizer",
  "DynamicsParams",
  "GaussianMLP",
  "ProbabilisticEnsemble",
  "ProbabilisticParams",
  "make_dynamics_fn",
  "mean_dynamics_fn",
  "make_model",
  "member_of_rows",
]
