"""Fitting a dynamics ensemble: Eqn. 1 of the paper (or PETS' NLL), Adam, epochs of minibatches on device.

The loss per sample, any regularizer and what happens after the epochs (a probabilistic
ensemble picks its elites) come from the model (`sample_loss`, `penalty`, `finish_training`).

Each member draws its own minibatches (with replacement, by the view's sampling weights), which
decorrelates ensemble members the way bootstrapping does. The number of minibatches per epoch follows
the current amount of data, so the inner loop is a `fori_loop` with a traced trip count: one
compilation serves every iteration of Algorithm 1 while the dataset grows.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from mbrl_jax import normalization
from mbrl_jax.data import TrainingView
from mbrl_jax.models import DynamicsModel, DynamicsNormalizer


@struct.dataclass
class ModelState:
  params: Any  # DynamicsParams or ProbabilisticParams
  opt_state: Any


class TrainMetrics(NamedTuple):
  train_loss: jax.Array  # scalar: Eqn.-1 loss on the training slots (normalized targets), member mean
  val_loss: jax.Array  # scalar: same on the held-out slots (NaN if there are none)
  epoch_loss: jax.Array  # [epochs]: mean minibatch loss of each epoch
  steps: jax.Array  # scalar int: gradient steps taken
  member_score: jax.Array  # [E]: validation NLL per member for a probabilistic ensemble (elites), else 0


class Trainer(NamedTuple):
  init: Any  # (key, delta=None) -> ModelState
  train: Any  # (ModelState, TrainingView, key, learning_rate=None) -> (ModelState, TrainMetrics)


VAL_SAMPLE = 2048  # held-out transitions behind each early-stopping check


def _searchsorted_method() -> str:
  """jnp.searchsorted's 'scan' is a log2(C)-step loop: cheapest on CPU, but on an accelerator each
  step is a kernel launch per minibatch, where the unrolled form fuses into one."""
  return "scan" if jax.default_backend() == "cpu" else "scan_unrolled"


class _StepCarry(NamedTuple):
  net: Any
  opt_state: Any
  key: jax.Array
  loss_sum: jax.Array


class _EpochCarry(NamedTuple):
  net: Any
  opt_state: Any
  key: jax.Array


def fit_normalizer(model: DynamicsModel, view: TrainingView, eps: float, delta=None) -> DynamicsNormalizer:
  """Mean / std of inputs and targets over the training slots (delta: as in DynamicsParams)."""
  w = (view.train_weight > 0).astype(jnp.float32)
  return DynamicsNormalizer(
    obs=normalization.fit(view.obs, w, eps),
    action=normalization.fit(view.action, w, eps),
    target=normalization.fit(model.target(view.obs, view.next_obs, delta), w, eps),
  )


def make_optimizer(cfg) -> optax.GradientTransformation:
  """Adam's direction, without its step size (`train` scales by -learning_rate, an array so that
  runs with different rates pack into one program); with weight decay, L2 added to the gradients
  first (torch Adam's weight_decay, mbrl-lib). Scaled, this is `optax.adam(lr)` exactly."""
  if cfg.weight_decay == 0:
    return optax.scale_by_adam()
  return optax.chain(optax.add_decayed_weights(cfg.weight_decay), optax.scale_by_adam())


def make_trainer(model: DynamicsModel) -> Trainer:
  """Returns pure `init` and `train` functions for `model`'s config (jit them at the call site)."""
  cfg = model.config
  optimizer = make_optimizer(cfg)
  num_members = cfg.ensemble_size

  def init(key: jax.Array, delta=None) -> ModelState:
    params = model.init(key, delta)
    return ModelState(params=params, opt_state=optimizer.init(params.net))

  def train(state: ModelState, view: TrainingView, key: jax.Array, learning_rate=None):
    """Refits the normalizer on the view, then runs `cfg.epochs` epochs of Adam.

    Args:
      state: current weights and optimizer state (training continues from them).
      view: [C]-slot training view of D_RAND and D_RL.
      key: PRNG key for minibatch sampling.
      learning_rate: Adam's step size, a scalar (array or float); None takes the config's.
    """
    lr = cfg.learning_rate if learning_rate is None else learning_rate
    delta = state.params.delta
    norm = fit_normalizer(model, view, cfg.norm_eps, delta)
    x = model.inputs(norm, view.obs, view.action)  # [C, O + A]
    y = normalization.normalize(norm.target, model.target(view.obs, view.next_obs, delta))  # [C, O]
    cdf = jnp.cumsum(view.train_weight)
    total = cdf[-1]
    n_train = jnp.sum(view.train_weight > 0)
    steps_per_epoch = (n_train + cfg.batch_size - 1) // cfg.batch_size

    search = _searchsorted_method()

    def loss_fn(net, xb, yb):
      per_member = jnp.mean(model.sample_loss(net, xb, yb), axis=-1)  # [E]
      if model.penalty is not None:
        per_member = per_member + model.penalty(net)
      return jnp.sum(per_member)

    def step(_, c: _StepCarry) -> _StepCarry:
      key, sample_key = jax.random.split(c.key)
      u = jax.random.uniform(sample_key, (num_members, cfg.batch_size)) * total
      idx = jnp.clip(jnp.searchsorted(cdf, u, side="right", method=search), 0, cdf.shape[0] - 1)  # [E, B]
      loss, grads = jax.value_and_grad(loss_fn)(c.net, x[idx], y[idx])
      updates, opt_state = optimizer.update(grads, c.opt_state, c.net)
      net = optax.apply_updates(c.net, jax.tree.map(lambda u: -lr * u, updates))
      return _StepCarry(net=net, opt_state=opt_state, key=key, loss_sum=c.loss_sum + loss / num_members)

    def epoch(c: _EpochCarry, _):
      out = jax.lax.fori_loop(
        0, steps_per_epoch, step, _StepCarry(c.net, c.opt_state, c.key, jnp.zeros((), jnp.float32))
      )
      mean_loss = out.loss_sum / jnp.maximum(steps_per_epoch, 1)
      return _EpochCarry(out.net, out.opt_state, out.key), mean_loss

    if cfg.patience is None:
      final, epoch_loss = jax.lax.scan(
        epoch, _EpochCarry(state.params.net, state.opt_state, key), None, length=cfg.epochs
      )
      epochs_run = cfg.epochs
    else:
      final, epoch_loss, epochs_run = _early_stopped(model, epoch, state, key, x, y, view.val_mask)

    new_params, member_score = model.finish_training(
      state.params.replace(net=final.net, normalizer=norm), x, y, view.val_mask, view.train_weight > 0
    )
    metrics = _metrics(model, new_params, x, y, view, epoch_loss, steps_per_epoch * epochs_run, member_score)
    return ModelState(params=new_params, opt_state=final.opt_state), metrics

  return Trainer(init=init, train=train)


def _early_stopped(model: DynamicsModel, epoch, state: ModelState, key: jax.Array, x: jax.Array, y: jax.Array, val_mask: jax.Array):  # fmt: skip
  """Epochs until no member's loss on a held-out sample improved by 1 % for `patience` epochs
  (MBPO's early stopping: each member keeps its best epoch's weights; the Adam state is the last
  epoch's). -> (_EpochCarry, [epochs] losses (NaN after the stop), epochs run)."""
  val_key, key = jax.random.split(key)
  cfg, num_members = model.config, model.config.ensemble_size
  cdf = jnp.cumsum(val_mask.astype(jnp.float32))
  u = jax.random.uniform(val_key, (VAL_SAMPLE,)) * cdf[-1]  # a fixed-size sample: shapes stay static
  idx = jnp.clip(jnp.searchsorted(cdf, u, side="right", method=_searchsorted_method()), 0, cdf.shape[0] - 1)
  xv, yv = (jnp.broadcast_to(a[idx], (num_members,) + a[idx].shape) for a in (x, y))
  has_val = cdf[-1] > 0  # nothing held out: every epoch counts as better

  def score(net):  # [E] mean held-out loss per member
    return jnp.mean(model.sample_loss(net, xv, yv), axis=-1)

  def run(c):
    inner, best, best_score, i, since, losses = c
    inner, loss = epoch(inner, None)
    new = score(inner.net)
    better = ~has_val | ((best_score - new) / jnp.abs(best_score) > 0.01)  # MBPO's improvement threshold
    keep = lambda b, n: jnp.where(better.reshape((-1,) + (1,) * (n.ndim - 1)), n, b)  # noqa: E731
    since = jnp.where(jnp.any(better), 0, since + 1)
    best = jax.tree.map(keep, best, inner.net)
    return inner, best, jnp.where(better, new, best_score), i + 1, since, losses.at[i].set(loss)

  # A while loop, not a cond per epoch: under vmap (packed runs) a cond runs both branches, and
  # the epochs after the stop would cost as much as those before.
  running = lambda c: (c[3] < cfg.epochs) & (c[4] < cfg.patience)  # noqa: E731
  net, zero = state.params.net, jnp.zeros((), jnp.int32)
  losses = jnp.full((cfg.epochs,), jnp.nan, jnp.float32)
  start = (_EpochCarry(net, state.opt_state, key), net, score(net), zero, zero, losses)
  inner, best, _, epochs_run, _, epoch_loss = jax.lax.while_loop(running, run, start)
  return inner._replace(net=best), epoch_loss, epochs_run


def _metrics(model: DynamicsModel, params, x, y, view: TrainingView, epoch_loss, steps, member_score) -> TrainMetrics:
  """The fitted model's losses on the training and the held-out slots (of its elites, if any)."""
  pred = model.apply_members(params, x)  # [E, C, O]
  if model.config.kind == "pe":  # the losses of the members the planner uses (its elites)
    pred = pred[params.elites]
  err = jnp.mean(0.5 * jnp.sum(jnp.square(pred - y), axis=-1), axis=0)  # [C]
  train_mask = view.train_weight > 0
  return TrainMetrics(
    train_loss=jnp.sum(jnp.where(train_mask, err, 0.0)) / jnp.maximum(jnp.sum(train_mask), 1),
    val_loss=jnp.sum(jnp.where(view.val_mask, err, 0.0)) / jnp.sum(view.val_mask),
    epoch_loss=epoch_loss,
    steps=steps,
    member_score=member_score,
  )
