"""PETS' probabilistic ensemble (Chua et al. 2018): Gaussian heads, NLL, soft variance bounds, elites.

Each member maps normalized (s, a) to the mean and log-variance of the normalized target
(s' - s, or s'). The log-variance is soft-bounded by learned per-dimension bounds as PETS does,
logvar = max - softplus(max - raw), then min + softplus(logvar - min), and the loss is the
Gaussian NLL plus `logvar_penalty` * (sum(max) - sum(min)), which keeps the bounds tight. After
training, the `num_elites` members with the lowest validation NLL are the ones the planner uses.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from mbrl_jax import normalization
from mbrl_jax.models.deterministic import ACTIVATIONS, DynamicsModel, DynamicsNormalizer


class GaussianMLP(nn.Module):
  hidden_sizes: Sequence[int]
  out_dim: int
  activation: str = "silu"

  @nn.compact
  def __call__(self, x: jax.Array):
    """x [..., D] -> (mean [..., O], bounded log-variance [..., O]), both of the normalized target."""
    act = ACTIVATIONS[self.activation]
    for width in self.hidden_sizes:
      x = act(nn.Dense(width)(x))
    out = nn.Dense(2 * self.out_dim)(x)
    mean, logvar = out[..., : self.out_dim], out[..., self.out_dim :]
    max_logvar = self.param("max_logvar", lambda _, s: jnp.full(s, 0.5, jnp.float32), (self.out_dim,))
    min_logvar = self.param("min_logvar", lambda _, s: jnp.full(s, -10.0, jnp.float32), (self.out_dim,))
    logvar = max_logvar - jax.nn.softplus(max_logvar - logvar)
    logvar = min_logvar + jax.nn.softplus(logvar - min_logvar)
    return mean, logvar


@struct.dataclass
class ProbabilisticParams:
  """Stacked member weights (leading axis E), the normalizer and the elite members' indices."""

  net: Any
  normalizer: DynamicsNormalizer
  elites: jax.Array  # [num_elites] int32, best validation NLL first
  delta: Any = None  # scalar bool: targets are s' - s (see DynamicsParams)


@dataclasses.dataclass(frozen=True)
class ProbabilisticEnsemble(DynamicsModel):
  """Hashable description of the ensemble; its methods are pure functions of `ProbabilisticParams`."""

  @property
  def net(self) -> GaussianMLP:
    return GaussianMLP(hidden_sizes=self.config.hidden_sizes, out_dim=self.obs_dim, activation=self.config.activation)

  @property
  def num_elites(self) -> int:
    return self.config.planning_members

  def init(self, key: jax.Array, delta: Any = None) -> ProbabilisticParams:
    det = super().init(key, delta)
    return ProbabilisticParams(
      net=det.net, normalizer=det.normalizer, delta=det.delta, elites=jnp.arange(self.num_elites, dtype=jnp.int32)
    )

  def apply_members(self, params: ProbabilisticParams, x: jax.Array) -> jax.Array:
    """Normalized mean of every member: x [..., O + A] -> [E, ..., O]."""
    return jax.vmap(self.net.apply, in_axes=(0, None))(params.net, x)[0]

  def sample_loss(self, net: Any, x: jax.Array, y: jax.Array) -> jax.Array:
    """Gaussian NLL (up to a constant) per sample: x [E, B, D], y [E, B, O] -> [E, B]."""
    mean, logvar = jax.vmap(self.net.apply)(net, x)
    return 0.5 * jnp.sum(jnp.square(mean - y) * jnp.exp(-logvar) + logvar, axis=-1)

  def penalty(self, net: Any) -> jax.Array:
    """[E]: the bound term that keeps the learned log-variance bounds tight."""
    p = net["params"]
    return self.config.logvar_penalty * (jnp.sum(p["max_logvar"], axis=-1) - jnp.sum(p["min_logvar"], axis=-1))

  def finish_training(
    self, params: ProbabilisticParams, x: jax.Array, y: jax.Array, val_mask: jax.Array, train_mask: jax.Array
  ):
    """Picks the elites on validation NLL (on the training rows if nothing is held out).

    x: [C, D], y: [C, O] normalized, val_mask / train_mask: [C] (empty slots are in neither) ->
    (params with elites, per-member score [E]).
    """
    e = self.config.ensemble_size
    nll = self.sample_loss(params.net, jnp.broadcast_to(x, (e,) + x.shape), jnp.broadcast_to(y, (e,) + y.shape))
    mask = jnp.where(jnp.any(val_mask), val_mask, train_mask)
    score = jnp.sum(jnp.where(mask, nll, 0.0), axis=-1) / jnp.maximum(jnp.sum(mask), 1)
    score = jnp.where(jnp.isnan(score), jnp.inf, score)  # a diverged member is never an elite
    elites = jnp.argsort(score)[: self.num_elites].astype(jnp.int32)
    return params.replace(elites=elites), score

  def _elite_net(self, params: ProbabilisticParams) -> Any:
    net = jax.tree.map(lambda w: w[params.elites], params.net)
    dtype = jnp.dtype(self.config.predict_dtype)
    return jax.tree.map(lambda w: w.astype(dtype), net) if dtype != jnp.float32 else net

  def _raw(self, params: ProbabilisticParams, obs: jax.Array, mean_n: jax.Array, logvar: jax.Array):
    """Normalized target mean / log-variance -> (next-obs mean, target std) in raw units."""
    t = params.normalizer.target
    mean = normalization.denormalize(t, mean_n.astype(obs.dtype))
    std = jnp.exp(0.5 * logvar.astype(obs.dtype)) * t.std
    return self.next_obs(params.delta, obs, mean), std

  def predict_members(self, params: ProbabilisticParams, obs: jax.Array, action: jax.Array) -> jax.Array:
    """Mean next observation per elite member: [..., O], [..., A] -> [E', ..., O]."""
    x = self.inputs(params.normalizer, obs, action)
    net = self._elite_net(params)
    mean_n, logvar = jax.vmap(self.net.apply, in_axes=(0, None))(net, x.astype(jax.tree.leaves(net)[0].dtype))
    return self._raw(params, obs, mean_n, logvar)[0]

  def member_predictions(self, params: ProbabilisticParams, obs: jax.Array, action: jax.Array, members: int) -> tuple:
    """Elite member e predicts the e-th block of N / E' rows (trajectory sampling).

    obs: [N, O], action: [N, A] -> (next-obs mean [N, O], its std [N, O]).
    """
    del members  # always the elites
    n = obs.shape[0]
    net = self._elite_net(params)
    x = self.inputs(params.normalizer, obs, action).reshape(self.num_elites, n // self.num_elites, -1)
    mean_n, logvar = jax.vmap(self.net.apply)(net, x.astype(jax.tree.leaves(net)[0].dtype))
    return self._raw(params, obs, mean_n.reshape(n, -1), logvar.reshape(n, -1))
