"""The paper's deterministic dynamics: an ensemble of Flax MLPs, s' = s + f(s, a) (Sec. IV-A).

Members are stacked on a leading axis (`jax.vmap(mlp.init)`), so an ensemble of E networks is one
set of batched matmuls. Inputs are normalized (s, a); the target is the normalized delta s' - s, or
the normalized next state s' when `predict_delta=False` (the report's Fig 4.1 ablation).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, NamedTuple, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from flax import struct

from mbrl_jax import normalization
from mbrl_jax.configs import DynamicsConfig
from mbrl_jax.normalization import Normalizer

ACTIVATIONS = {"relu": nn.relu, "silu": nn.silu}


class MLP(nn.Module):
  hidden_sizes: Sequence[int]
  out_dim: int
  activation: str = "relu"

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    act = ACTIVATIONS[self.activation]
    for width in self.hidden_sizes:
      x = act(nn.Dense(width)(x))
    return nn.Dense(self.out_dim)(x)


class DynamicsNormalizer(NamedTuple):
  obs: Normalizer  # [O]
  action: Normalizer  # [A]
  target: Normalizer  # [O]: of s' - s (delta) or of s'


@struct.dataclass
class DynamicsParams:
  """What a prediction needs: stacked network weights (leading axis E) and the normalizer.

  `delta` (scalar bool) says whether the net predicts s' - s or s'. It is an array, not read from
  the config, so that runs of both kinds (the report's Fig 4.1) pack into one program; None falls
  back to the config's `predict_delta`.
  """

  net: Any
  normalizer: DynamicsNormalizer
  delta: Any = None


@functools.lru_cache(maxsize=64)
def _member_init(net: MLP) -> Callable:
  # One jitted init per network shape (linen modules hash by their fields): called eagerly,
  # flax's init would dispatch (and compile) every op of every layer.
  return jax.jit(jax.vmap(net.init, in_axes=(0, None)))


@dataclasses.dataclass(frozen=True)
class DynamicsModel:
  """Hashable description of the ensemble; its methods are pure functions of `DynamicsParams`."""

  config: DynamicsConfig
  obs_dim: int
  action_dim: int

  @property
  def net(self) -> MLP:
    return MLP(hidden_sizes=self.config.hidden_sizes, out_dim=self.obs_dim, activation=self.config.activation)

  def init(self, key: jax.Array, delta: Any = None) -> DynamicsParams:
    """Independent initializations for the E members; identity normalizer until fitted.

    delta: scalar bool (array or Python), whether targets are s' - s; None takes the config's."""
    keys = jax.random.split(key, self.config.ensemble_size)
    dummy = jnp.zeros((self.obs_dim + self.action_dim,), jnp.float32)
    net = _member_init(self.net)(keys, dummy)
    norm = DynamicsNormalizer(
      obs=normalization.identity(self.obs_dim),
      action=normalization.identity(self.action_dim),
      target=normalization.identity(self.obs_dim),
    )
    delta = jnp.asarray(self.config.predict_delta if delta is None else delta, bool)
    return DynamicsParams(net=net, normalizer=norm, delta=delta)

  def target(self, obs: jax.Array, next_obs: jax.Array, delta: Any = None) -> jax.Array:
    """The unnormalized regression target: [..., O]; delta as in `DynamicsParams`."""
    delta = self.config.predict_delta if delta is None else delta
    if isinstance(delta, bool):
      return next_obs - obs if delta else next_obs
    return jnp.where(delta, next_obs - obs, next_obs)

  def next_obs(self, delta: Any, obs: jax.Array, out: jax.Array) -> jax.Array:
    """The prediction's next observation from its raw target `out`: s + out (delta) or out."""
    delta = self.config.predict_delta if delta is None else delta
    if isinstance(delta, bool):
      return obs + out if delta else out
    return jnp.where(delta, obs + out, out)

  def inputs(self, norm: DynamicsNormalizer, obs: jax.Array, action: jax.Array) -> jax.Array:
    """[..., O], [..., A] -> normalized network input [..., O + A]."""
    return jnp.concatenate(
      [normalization.normalize(norm.obs, obs), normalization.normalize(norm.action, action)], axis=-1
    )

  def apply_members(self, params: DynamicsParams, x: jax.Array) -> jax.Array:
    """Normalized network outputs of every member: x [..., O + A] -> [E, ..., O]."""
    return jax.vmap(self.net.apply, in_axes=(0, None))(params.net, x)

  def folded_net(self, params: DynamicsParams) -> Any:
    """The stacked weights with the normalizer folded in: the input normalization into the first
    layer (W / std_in, b - (mean_in / std_in) W) and the target denormalization into the last
    (W std_t, b std_t + mean_t). The folded net maps raw [obs, action] to the raw target, saving
    the planner's per-horizon-step normalize / denormalize passes over all K candidates."""
    norm = params.normalizer
    mean_in = jnp.concatenate([norm.obs.mean, norm.action.mean])
    std_in = jnp.concatenate([norm.obs.std, norm.action.std])

    def fold(net):
      layers = dict(net["params"])
      order = sorted(layers, key=lambda name: int(name.rsplit("_", 1)[-1]))  # Dense_0 ... Dense_L
      first, last = order[0], order[-1]
      w = layers[first]["kernel"]
      layers[first] = {"kernel": w / std_in[:, None], "bias": layers[first]["bias"] - (mean_in / std_in) @ w}
      w, b = layers[last]["kernel"], layers[last]["bias"]
      layers[last] = {"kernel": w * norm.target.std, "bias": b * norm.target.std + norm.target.mean}
      return {**net, "params": layers}

    return jax.vmap(fold)(params.net)

  def predict_members(self, params: DynamicsParams, obs: jax.Array, action: jax.Array) -> jax.Array:
    """Next observation per member: [..., O], [..., A] -> [E, ..., O]."""
    x = jnp.concatenate([obs, action], axis=-1)
    net = self.folded_net(params)
    dtype = jnp.dtype(self.config.predict_dtype)
    if dtype != x.dtype:  # matmuls in `dtype`; the state update stays in the observation's dtype
      net, x = jax.tree.map(lambda w: w.astype(dtype), net), x.astype(dtype)
    out = jax.vmap(self.net.apply, in_axes=(0, None))(net, x).astype(obs.dtype)
    return self.next_obs(params.delta, obs, out)

  def predict(self, params: DynamicsParams, obs: jax.Array, action: jax.Array) -> jax.Array:
    """Ensemble-mean next observation: [..., O], [..., A] -> [..., O].

    With E = 1 this is the paper's single model; the signature is what `plan()` expects of any
    dynamics function.
    """
    return jnp.mean(self.predict_members(params, obs, action), axis=0)

  # The training interface shared with the probabilistic ensemble (training.py).

  def sample_loss(self, net: Any, x: jax.Array, y: jax.Array) -> jax.Array:
    """Per-sample Eqn.-1 error 0.5 ||y - f(x)||^2 of each member on its own rows.

    x: [E, B, O + A], y: [E, B, O] normalized -> [E, B].
    """
    pred = jax.vmap(self.net.apply)(net, x)
    return 0.5 * jnp.sum(jnp.square(pred - y), axis=-1)

  penalty = None  # no regularizer beyond the optimizer's weight decay

  def finish_training(
    self, params: DynamicsParams, x: jax.Array, y: jax.Array, val_mask: jax.Array, train_mask: jax.Array
  ):
    """Nothing to choose: every member predicts. Returns (params, per-member val score [E])."""
    del x, y, val_mask, train_mask
    return params, jnp.zeros((self.config.ensemble_size,), jnp.float32)

  def member_predictions(self, params: DynamicsParams, obs: jax.Array, action: jax.Array, members: int) -> tuple:
    """Block-wise predictions for trajectory sampling: member e predicts rows [e * N/E', ...).

    obs: [N, O], action: [N, A] with N a multiple of `members` (= E here) ->
    (next obs mean [N, O], None: no predicted std).
    """
    net = self.folded_net(params)
    return _blockwise(self, net, params.delta, obs, action, members), None


def _blockwise(
  model: DynamicsModel, net: Any, delta: Any, obs: jax.Array, action: jax.Array, members: int
) -> jax.Array:
  n = obs.shape[0]
  x = jnp.concatenate([obs, action], axis=-1).reshape(members, n // members, -1)
  dtype = jnp.dtype(model.config.predict_dtype)
  if dtype != x.dtype:
    net, x = jax.tree.map(lambda w: w.astype(dtype), net), x.astype(dtype)
  out = jax.vmap(model.net.apply)(net, x).astype(obs.dtype).reshape(n, -1)
  return model.next_obs(delta, obs, out)
