"""The one evaluator of MB-MF: every stage's policy (the expert's MPC, each distillation round, each
PPO and MF evaluation) scored on the same start states, and the start states that choose among a
distillation's fits, drawn from a key of their own."""

from __future__ import annotations

import jax
import numpy as np

from mbrl_jax import distill as distill_lib
from mbrl_jax import expert as expert_lib
from mbrl_jax import reporting, rollout
from mbrl_jax.configs import MBMFConfig
from mbrl_jax.expert import Evaluation


def evaluation_columns(ev: Evaluation) -> dict:
  """An evaluation's row columns: the return's (reporting.return_columns) and the mean episode length."""
  return {**reporting.return_columns(ev.returns), "length_mean": float(np.mean(np.sum(np.asarray(ev.alive), axis=0)))}


def make_evaluator(env, networks, episode_length: int, episodes: int):
  """Returns evaluate(params: PolicyParams, key) -> Evaluation: E = `episodes` episodes of the
  policy's mode actions from resets drawn with `key`.

  Every MB-MF stage (the expert's MPC, each distillation round, each PPO and MF evaluation) is
  scored on the start states this function draws with the same key (`eval_key`), so two stages'
  figures differ only by their policies, never by the evaluator or the start states it drew."""
  run = rollout.make_rollout(env, distill_lib.mode_policy(networks), episode_length)

  def evaluate(params, key):
    return expert_lib.evaluation(run(params, expert_lib.eval_resets(env, key, episodes), (), jax.random.split(key)[1]))

  return evaluate


def eval_key(config: MBMFConfig) -> jax.Array:
  """The evaluator's key: fixed by the seed, shared by every stage and every evaluation."""
  return jax.random.fold_in(jax.random.PRNGKey(config.seed), 0x5E)


def select_key(config: MBMFConfig) -> jax.Array:
  """The key of the start states that choose among a distillation's fits (`distill.fits`): fixed
  by the seed, and never the evaluator's."""
  return jax.random.fold_in(jax.random.PRNGKey(config.seed), 0x5E1EC7)
