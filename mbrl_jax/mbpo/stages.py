"""MBPO's stages as pure functions of one run's state (vmap them over packed runs, jit at the call
site): `init` (the random steps), `epoch` (epoch_length real steps of SAC on branched model
rollouts) and `evaluate` (the deterministic policy's episodes).

An epoch is a `lax.scan` over its model refits; between two refits, one `lax.scan` over
`model_train_freq` real steps, each: the real env steps with the SAC policy (auto-reset at a
termination or the time limit), M rollouts of length k branch from real states under the policy
through the model (an elite per row, its Gaussian sampled; the env's termination_fn ends them), and
G SAC updates draw batches of real and model data at `real_ratio`. The model sees env actions;
SAC's actions live in [-1, 1] and are mapped onto the env's action box.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mbrl_jax import data, envs, models, rollout
from mbrl_jax.configs.mbpo import MBPOConfig
from mbrl_jax.mbpo import buffer
from mbrl_jax.mbpo.buffer import Buffer
from mbrl_jax.mbpo.sac import Batch, SACParams, SACState, make_sac
from mbrl_jax.training import ModelState, make_trainer

# A run's settings that its program takes as data: the MBPOConfig fields marked `packed` (but the
# seed, which only makes the root key), named with '_' for '.': scalars, [R] for R packed runs.
PACKED = tuple(f for f in MBPOConfig.packed_fields() if f != "seed")
MBPOParams = NamedTuple("MBPOParams", [(f.replace(".", "_"), jax.Array) for f in PACKED])


def mbpo_params(config: MBPOConfig) -> MBPOParams:
  """The config's MBPOParams (NumPy scalars: bool where the field is, else float32)."""
  values = []
  for field in PACKED:
    group, leaf = field.split(".")
    value = getattr(getattr(config, group), leaf)
    values.append(np.asarray(value, bool if isinstance(value, bool) else np.float32))
  return MBPOParams(*values)


def _sac_params(hp: MBPOParams) -> SACParams:
  return SACParams(*(getattr(hp, "sac_" + f) for f in SACParams._fields))


@struct.dataclass
class MBPOState:
  """Everything a run carries between epochs (and what a checkpoint holds)."""

  sac: SACState
  model: ModelState
  real: data.Dataset  # every real transition, for the model (with its holdout split)
  replay: Buffer  # every real transition, for SAC
  imagined: Buffer  # the model's rollouts (SAC draws those of the last `retain_epochs` epochs)
  env_state: Any  # the real env (envs.State, unbatched)
  episode_step: jax.Array  # steps into the real episode
  episode_return: jax.Array  # its return so far
  epoch: jax.Array  # completed epochs (0 after the random steps)
  key: jax.Array
  hparams: MBPOParams  # this run's packed settings


class MBPO(NamedTuple):
  config: MBPOConfig
  sac: Any  # mbpo.sac.SAC
  init: Callable  # (key, MBPOParams) -> (MBPOState, {'train_return', 'train_episodes'})
  epoch: Callable  # MBPOState -> (MBPOState, metrics dict)
  evaluate: Callable  # (MBPOState, key) -> {'return': [V], 'episode_length': [V]}
  branch: Callable  # (MBPOState, k, key) -> the model buffer with M more rollouts of up to k steps


def rollout_length(schedule: tuple, epoch: jax.Array) -> jax.Array:
  """MBPO's `rollout_schedule` [epoch_a, epoch_b, k_a, k_b]: k linear in the epoch between a and b."""
  a, b, ka, kb = schedule
  frac = jnp.clip((epoch - a) / max(b - a, 1), 0.0, 1.0) if b > a else (epoch > a).astype(jnp.float32)
  return (ka + frac * (kb - ka)).astype(jnp.int32)


class _Parts(NamedTuple):
  """What the stages of one config share: the env and its functions, the agent, the model."""

  config: MBPOConfig
  env: Any
  to_env: Callable  # SAC's [-1, 1] actions -> the env's box
  reward_fn: Callable
  termination_fn: Callable
  sac: Any  # mbpo.sac.SAC
  trainer: Any  # training.Trainer
  dynamics_fn: Callable


def make_mbpo(config: MBPOConfig) -> MBPO:
  env = envs.make_env(config.env)
  obs_size, act_size = env.observation_size, env.action_size
  low, high = (jnp.asarray(b) for b in envs.action_bounds(env))
  model = models.make_model(config.dynamics, obs_size, act_size)
  p = _Parts(
    config=config, env=env, to_env=lambda a: low + (a + 1.0) * 0.5 * (high - low),
    reward_fn=envs.get_reward_fn(config.env), termination_fn=envs.get_termination_fn(config.env) or envs.never_terminates,
    sac=make_sac(config.sac, obs_size, act_size), trainer=make_trainer(model), dynamics_fn=models.make_dynamics_fn(model),
  )  # fmt: skip
  r, freq, sac, trainer = config.rollout, config.rollout.model_train_freq, p.sac, p.trainer
  imagined_capacity = r.retain_epochs * config.epoch_length * r.rollouts_per_step * r.max_length

  def init(key: jax.Array, hparams: MBPOParams):
    keys = jax.random.split(key, 5)
    hparams = jax.tree.map(jnp.asarray, hparams)
    s = MBPOState(
      sac=sac.init(keys[0], _sac_params(hparams)), model=trainer.init(keys[1], hparams.dynamics_predict_delta),
      real=data.empty(config.steps, obs_size, act_size), replay=buffer.empty(config.steps, obs_size, act_size),
      imagined=buffer.empty(imagined_capacity, obs_size, act_size), env_state=env.reset(keys[2]),
      episode_step=jnp.zeros((), jnp.int32), episode_return=jnp.zeros(()), epoch=jnp.zeros((), jnp.int32), key=keys[4],
      hparams=hparams,
    )  # fmt: skip

    def step(s, key):
      action_key, step_key = jax.random.split(key)
      s, ended, ret = _real_step(p, s, jax.random.uniform(action_key, (act_size,), minval=-1.0, maxval=1.0), step_key)
      return s, (ended, ret)

    s, (ended, ret) = jax.lax.scan(step, s, jax.random.split(keys[3], config.init_steps))
    return s, _episodes(ended, ret)

  def env_step(s: MBPOState, k: jax.Array):
    key, act_key, step_key, branch_key, update_key = jax.random.split(s.key, 5)
    s, ended, ret = _real_step(p, s.replace(key=key), sac.act(s.sac, s.env_state.obs, act_key), step_key)
    s = s.replace(imagined=_branch(p, s, k, branch_key))
    s, metrics = _updates(p, s, k, update_key)
    return s, (metrics, ended, ret)

  def refit_and_steps(s: MBPOState, k: jax.Array):
    key, train_key = jax.random.split(s.key)
    valid = s.real.valid
    view = data.TrainingView(
      s.real.obs, s.real.action, s.real.next_obs, (valid & ~s.real.is_val).astype(jnp.float32), valid & s.real.is_val
    )
    model_state, tm = trainer.train(s.model, view, train_key, s.hparams.dynamics_learning_rate)
    s, (sac_metrics, ended, ret) = jax.lax.scan(lambda s, _: env_step(s, k), s.replace(model=model_state, key=key), None, length=freq)  # fmt: skip
    model_metrics = {"model_train_loss": tm.train_loss, "model_val_loss": tm.val_loss, "model_steps": tm.steps}
    return s, (model_metrics, sac_metrics, ended, ret)

  def epoch(s: MBPOState):
    k = rollout_length(r.schedule, s.epoch)
    s, (model_m, sac_m, ended, ret) = jax.lax.scan(lambda s, _: refit_and_steps(s, k), s, None, length=config.epoch_length // freq)  # fmt: skip
    metrics = {
      **{name: jnp.mean(v) for name, v in {**model_m, **sac_m}.items()}, **_episodes(ended.ravel(), ret.ravel()),
      "rollout_length": k, "imagined_size": s.imagined.size,
    }  # fmt: skip
    return s.replace(epoch=s.epoch + 1), metrics

  policy = lambda params, obs, key, st: (p.to_env(sac.act(params, obs, key, True)), st, ())  # noqa: E731
  run_eval = rollout.make_rollout(env, policy, config.env.episode_length)

  def evaluate(s: MBPOState, key: jax.Array) -> dict:
    reset_key, key = jax.random.split(key)
    out = run_eval(s.sac, envs.reset_batch(env, reset_key, config.eval_episodes), (), key)
    return {
      "return": rollout.episode_returns(out.transitions),
      "episode_length": rollout.episode_lengths(out.transitions),
    }

  branch = lambda s, k, key: _branch(p, s, k, key)  # noqa: E731
  return MBPO(config=config, sac=sac, init=init, epoch=epoch, evaluate=evaluate, branch=branch)


def _real_step(p: _Parts, s: MBPOState, action: jax.Array, key: jax.Array):
  """One real step (SAC action in [-1, 1]) with auto-reset -> (state, ended, the episode's return)."""
  env, to_env = p.env, p.to_env
  nxt = env.step(s.env_state, to_env(action))
  term = nxt.done > 0
  trunc = (s.episode_step + 1 >= p.config.env.episode_length) & ~term
  t = Batch(s.env_state.obs, action, nxt.reward, 1.0 - term, nxt.obs, trunc.astype(jnp.float32))
  one = lambda x: x[None]  # noqa: E731
  real = data.add(s.real, data.Transitions(s.env_state.obs[None], to_env(action)[None], nxt.obs[None], nxt.reward[None]), key, p.config.dynamics.val_fraction)  # fmt: skip
  ended = term | trunc
  fresh = env.reset(jax.random.fold_in(key, 1))
  env_state = jax.tree.map(lambda f, n: jnp.where(ended, f, n), fresh, nxt)
  ret = s.episode_return + nxt.reward
  s = s.replace(
    real=real, replay=buffer.add(s.replay, jax.tree.map(one, t), jnp.ones((1,), bool)), env_state=env_state,
    episode_step=jnp.where(ended, 0, s.episode_step + 1), episode_return=jnp.where(ended, 0.0, ret),
    sac=p.sac.observe(s.sac, s.env_state.obs[None]),
  )  # fmt: skip
  return s, ended, ret


def _branch(p: _Parts, s: MBPOState, k: jax.Array, key: jax.Array) -> Buffer:
  """M rollouts of up to k steps from real states into the model buffer."""
  r, to_env = p.config.rollout, p.to_env
  start_key, key = jax.random.split(key)
  obs = buffer.sample(s.replay, start_key, (r.rollouts_per_step,)).obs

  def step(i, c):
    obs, alive, imagined, key = c
    key, act_key, model_key = jax.random.split(key, 3)
    action = p.sac.act(s.sac, obs, act_key)
    nxt = p.dynamics_fn(s.model.params, obs, to_env(action), model_key)
    reward = p.reward_fn(obs, to_env(action), nxt)
    done = p.termination_fn(obs, to_env(action), nxt)
    zeros = jnp.zeros_like(reward)
    t = Batch(obs, action, reward, 1.0 - done.astype(jnp.float32), nxt, zeros)
    live = alive & jnp.all(jnp.isfinite(nxt), axis=-1)  # a diverged prediction ends its rollout unstored
    return nxt, live & ~done, buffer.add(imagined, t, live), key

  alive = jnp.ones((r.rollouts_per_step,), bool)
  # k model steps (a traced count: the schedule's k, not its largest).
  return jax.lax.fori_loop(0, jnp.minimum(k, r.max_length), step, (obs, alive, s.imagined, key))[2]


def _updates(p: _Parts, s: MBPOState, k: jax.Array, key: jax.Array):
  """G SAC updates on batches of real and model transitions: the first round(B * real_ratio) rows
  real, the rest the model's (real too while no rollout is stored, as when all diverged)."""
  c, r, hp = p.config, p.config.rollout, s.hparams
  rows = jnp.arange(c.sac.batch_size)
  is_real = (rows < jnp.round(c.sac.batch_size * hp.sac_real_ratio)) | (s.imagined.size == 0)  # [B]
  # The rollouts of the last `retain_epochs` epochs at the current k: the buffer is sized for the
  # largest k, so at a smaller one it also holds older rollouts, which are not drawn.
  retained = r.retain_epochs * c.epoch_length * r.rollouts_per_step * k

  def update(sac_state, key):
    real_key, model_key, update_key = jax.random.split(key, 3)
    real = buffer.sample(s.replay, real_key, (c.sac.batch_size,))
    fake = buffer.sample(s.imagined, model_key, (c.sac.batch_size,), newest=retained)
    pick = lambda a, b: jnp.where(is_real.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)  # noqa: E731
    return p.sac.update(sac_state, jax.tree.map(pick, real, fake), update_key, _sac_params(hp))

  sac_state, metrics = jax.lax.scan(update, s.sac, jax.random.split(key, c.sac.updates_per_step))
  return s.replace(sac=sac_state), jax.tree.map(jnp.mean, metrics)


def _episodes(ended: jax.Array, ret: jax.Array) -> dict:
  """The real training episodes that ended: their count and mean return (NaN where none did)."""
  n = jnp.sum(ended)
  return {"train_episodes": n, "train_return": jnp.where(n > 0, jnp.sum(jnp.where(ended, ret, 0.0)) / jnp.maximum(n, 1), jnp.nan)}  # fmt: skip
