"""MB-MF's distillation stage (the paper's policy initialization): the data it starts from (the
expert's MPC episodes, an earlier distillation's labels, or the label planner's own episodes),
relabelling, DAgger rounds labelled by the run's planner and model, and the policy kept from each
round's fits. The policy and its behaviour-cloning fit are `mbrl_jax.distill`'s."""

from __future__ import annotations

import functools
import hashlib
import logging
import time
from pathlib import Path
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax import distill as distill_lib
from mbrl_jax import envs, interrupts, mbmf_dir, reporting
from mbrl_jax.configs import MBMFConfig
from mbrl_jax.evaluator import eval_key, evaluation_columns, make_evaluator, select_key
from mbrl_jax.expert import Evaluation, Expert

logger = logging.getLogger(__name__)


def make_round_fit(dc, networks, env, episode_length: int):
  """Returns fit_round(params, obs [M, O], actions [M, A], is_val [M], key, starts_key) ->
  (PolicyParams, DistillMetrics, selection returns [F] or None, selection's real steps), F = `dc.fits`.

  F = 1: `distill.make_fit` alone, `params` one PolicyParams. F > 1: `params` holds F stacked
  PolicyParams (leading axis F); the F fits run as one vmapped program from their own keys, each
  is scored on `dc.select_episodes` episodes from `starts_key`'s starts (`evaluator.select_key`), and the best comes back
  with its metrics, every fit's mean return there and the real steps those episodes took (they
  choose the policy, so they count as the distillation's real steps)."""
  fit = distill_lib.make_fit(dc, networks)
  if dc.fits == 1:
    return lambda params, obs, actions, is_val, key, starts_key: (*fit(params, obs, actions, is_val, key), None, 0)
  select = make_evaluator(env, networks, episode_length, dc.select_episodes)

  def fit_round(params, obs, actions, is_val, key, starts_key):
    keys = jax.random.split(key, dc.fits)
    fitted, metrics = jax.vmap(fit, in_axes=(0, None, None, None, 0))(params, obs, actions, is_val, keys)
    ev = jax.vmap(select, in_axes=(0, None))(fitted, starts_key)
    returns = jnp.mean(ev.returns, axis=-1)
    best = jnp.argmax(jnp.where(jnp.isnan(returns), -jnp.inf, returns))  # a diverged fit never wins
    take = functools.partial(jax.tree.map, lambda x: x[best])
    return take(fitted), take(metrics), returns, jnp.sum(ev.alive)

  return fit_round


def _fit_starts(networks, obs_dim: int, fits: int, key: jax.Array):
  """The first round's `fits` initial PolicyParams, stacked, from their own keys."""
  return jax.vmap(lambda k: distill_lib.init_params(networks, obs_dim, k))(jax.random.split(key, fits))


def _tile(params, fits: int):
  """`fits` copies of one PolicyParams along a new leading axis (later rounds' starts); 1: as it is."""
  return params if fits == 1 else jax.tree.map(lambda x: jnp.broadcast_to(x, (fits, *x.shape)), params)


def label_pitch(dc):
  """The label planner's (limit, penalty) on the torso's pitch (`distill.label_pitch_limit`), or None."""
  return None if dc.label_pitch_limit is None else (dc.label_pitch_limit, dc.label_pitch_penalty)


RELABEL_CHUNK = 512  # states per relabelling call: a progress line and a safe point between calls


def relabel(expert: Expert, dc, obs, key, out: Optional[Path] = None) -> jax.Array:
  """The expert's recorded states obs [M, O] labelled afresh ([M, A]): each label the mean of
  `dc.label_samples` cold plans of `dc.label_iterations` rounds of `dc.label_candidates` sequences
  (`Expert.make_labeler`).

  A label of many CEM rounds costs seconds on a CPU, so the states go in chunks of RELABEL_CHUNK,
  each logged and followed by `interrupts.check()`. The last chunk is padded to the chunk's size
  (one compiled program), and chunk i's key is `fold_in(key, i)`. With `out`, the labels made so
  far are kept after every chunk (`mbmf_dir.save_relabelled`), and a call for the same states, key,
  planner and expert goes on after the last kept chunk: an interruption loses one chunk at most,
  and the labels are those of an uninterrupted call."""
  labels = jax.jit(
    expert.make_labeler(
      dc.label_samples, iterations=dc.label_iterations, candidates=dc.label_candidates, pitch=label_pitch(dc)
    )
  )
  m, out_labels, start = obs.shape[0], [], time.perf_counter()
  meta = {
    "expert": mbmf_dir.expert_identity(expert),
    "states": hashlib.sha256(np.asarray(obs).tobytes()).hexdigest(),
    "key": np.asarray(jax.random.key_data(key)).tolist(),
    "chunk": RELABEL_CHUNK,
    "label_samples": dc.label_samples,
    "label_iterations": dc.label_iterations,
    "label_candidates": dc.label_candidates,
    "label_pitch_limit": dc.label_pitch_limit,
    "label_pitch_penalty": dc.label_pitch_penalty,
  }
  kept = None if out is None else mbmf_dir.load_relabelled(out, meta)
  first = 0
  if kept is not None and kept.shape[0] <= m:
    out_labels, first = [jnp.asarray(kept)], -(-kept.shape[0] // RELABEL_CHUNK)  # whole chunks, or all
    logger.info(
      f"[distill] relabelling goes on from {kept.shape[0]}/{m} states kept in {mbmf_dir.relabelled_path(out)}"
    )
  for i, lo in enumerate(range(0, m, RELABEL_CHUNK)):
    if i < first:
      continue
    chunk = obs[lo : lo + RELABEL_CHUNK]
    n = chunk.shape[0]
    chunk = jnp.pad(chunk, ((0, RELABEL_CHUNK - n), (0, 0)), mode="edge")  # the last state repeated
    out_labels.append(jax.block_until_ready(labels(chunk, jax.random.fold_in(key, i)))[:n])
    if out is not None:
      mbmf_dir.save_relabelled(out, jnp.concatenate(out_labels), meta)
    logger.info(f"[distill] relabelled {lo + n}/{m} states ({time.perf_counter() - start:.0f} s)")
    interrupts.check()
  return jnp.concatenate(out_labels)


def distill(
  expert: Expert,
  config: MBMFConfig,
  on_row: Callable[[dict], None] = lambda row: None,
  evaluate: Optional[Callable] = None,
  data: Optional[tuple] = None,
  out: Optional[Path] = None,
):
  """Behaviour cloning (+ DAgger rounds) of the expert. Returns (PolicyParams, rows, real steps):
  the real steps of its DAgger episodes and of its selection episodes (`distill.fits` > 1).

  `evaluate`: the jitted `make_evaluator` of the stages (run_stages passes its one, so that every
  stage shares one compiled evaluator); None builds it here.
  `data`: an earlier distillation's (`mbmf_dir.load_labels`) to start from instead of the expert's
  MPC episodes; its DAgger rounds' real steps count as this one's. None reads `distill.labels_from`
  where it is set. `out`: where each round's data goes before its fit (`mbmf_dir.save_labels`), so
  that relabelled and DAgger labels, once made, outlive an interrupted call (relabelling keeps its
  finished chunks there too, and goes on from them).

  The params returned are those of the round whose policy scored best (PPO starts from them): a
  DAgger round can make the policy worse (docs/RESULTS.md: seed 0's rounds 458.4 -> 238.7), and
  fine-tuning the last round's policy then starts far below the best one. With `distill.fits` > 1
  each round keeps the best of its fits and the rounds are compared, on the selection episodes
  (`select_key`), not on the evaluator's.
  The rows mark the round chosen (`chosen` = 1). After each round `on_row(row)` gets its row and
  `interrupts.check()` is called (a safe point)."""
  dc = config.distill
  env = expert.env
  obs_dim, action_dim = envs.observation_size(env), env.action_size
  networks = distill_lib.make_networks(dc, obs_dim, action_dim)
  key = jax.random.PRNGKey(config.seed)
  init_key, key = jax.random.split(key)
  T = expert.config.env.episode_length
  # fits = 1's start; the teacher's episodes (beta = 1) never act on it
  params = distill_lib.init_params(networks, obs_dim, init_key)
  starts = params if dc.fits == 1 else _fit_starts(networks, obs_dim, dc.fits, init_key)
  fit = jax.jit(make_round_fit(dc, networks, env, T))
  evaluate = evaluate or jax.jit(make_evaluator(env, networks, T, config.eval_episodes))
  rows = [_expert_row(expert, config)] if dc.evaluate_expert else []
  expert_return = rows[0]["return_mean"] if rows else None
  for row in rows:
    on_row(row)
  dagger = dc.dagger_rounds and jax.jit(_label_rollout(expert, networks, dc, dc.dagger_episodes, dc.dagger_beta))
  (obs, actions, is_val), (dagger_steps, select_steps), key = _first_data(expert, networks, dc, params, data, key, out)
  best = None  # (score, round, params)
  for round_ in range(dc.dagger_rounds + 1):
    start = time.perf_counter()
    if out is not None:
      meta = _labels_meta(expert, dc, round_, dagger_steps, select_steps)
      mbmf_dir.save_labels(out, round_, obs, actions, is_val, meta)
    fit_key, roll_key, _, split_key, key = jax.random.split(key, 5)
    fitted = fit(starts if round_ == 0 else _tile(params, dc.fits), obs, actions, is_val, fit_key, select_key(config))
    params, m, selection, steps = jax.block_until_ready(fitted)
    select_steps += int(steps)
    real_steps = expert.env_steps + dagger_steps + select_steps
    row = _round_row(round_, obs.shape[0], m, evaluate(params, eval_key(config)), real_steps)
    row["time_s"] = time.perf_counter() - start
    if expert_return is not None:
      row["expert_fraction"] = row["return_mean"] / expert_return if expert_return > 0 else float("nan")
    if selection is not None:  # the kept fit's, on the selection episodes: what chooses the round too
      row["select_return"] = float(jnp.nanmax(selection))
    rows.append(row)
    score = row.get("select_return", row["return_mean"])
    if best is None or score > best[0]:
      best = (score, round_, params)
    _log_round(row, dc.dagger_rounds, expert, expert_return, selection)
    on_row(row)
    interrupts.check()
    if round_ == dc.dagger_rounds:
      break
    visited, new_actions, new_val = _dagger_labels(expert, dagger, params, roll_key, split_key)
    dagger_steps += int(visited.shape[0])
    obs, actions = jnp.concatenate([obs, visited]), jnp.concatenate([actions, new_actions])
    is_val = jnp.concatenate([is_val, new_val])
  for row in rows:
    if row["stage"] == "distill":
      row["chosen"] = int(row["round"] == best[1])
  if dc.dagger_rounds:
    on = "selection return" if dc.fits > 1 else "policy return"
    logger.info(
      f"[distill] PPO starts from round {best[1]} ({on} {best[0]:.1f}), the best of {dc.dagger_rounds + 1} rounds"
    )
  return best[2], rows, dagger_steps + select_steps


# the distill fields that say how a labels file's labels were made, and where its data started
_LABEL_FIELDS = (
  "relabel",
  "label_start",
  "label_iterations",
  "label_candidates",
  "label_samples",
  "teacher_episodes",
  "labels_from",
  "action_noise",
  "label_pitch_limit",
  "label_pitch_penalty",
)


def _first_data(expert: Expert, networks, dc, params, data, key, out) -> tuple:
  """Round 0's data: ((obs [M, O], actions [M, A], is_val [M]), (DAgger's real steps, the
  selections' real steps) behind it, the key left). From `data` or `distill.labels_from` (an
  earlier distillation's, with the steps it records), the label planner's own episodes
  (`teacher_episodes`), or the expert's MPC episodes (relabelled with `relabel`)."""
  if data is None and dc.labels_from is not None:
    data = mbmf_dir.load_labels(dc.labels_from, expert)
  if data is not None:  # an earlier distillation's states and labels (distill.labels_from), as they are
    obs, actions, is_val, meta = data
    return (obs, actions, is_val), (int(meta["dagger_steps"]), int(meta.get("select_steps", 0))), key
  if dc.teacher_episodes:  # the label planner's own episodes: its states, the labels it executed
    teacher_key, split_key, key = jax.random.split(key, 3)
    obs, actions, is_val = _teacher_data(expert, networks, dc, params, teacher_key, split_key)
    return (obs, actions, is_val), (int(obs.shape[0]), 0), key
  obs, actions, is_val = expert.latest_mpc_data(dc.last_iterations)
  if dc.relabel:  # the expert's own states, labelled afresh with the mean of label_samples plans
    relabel_key, key = jax.random.split(key)
    actions = relabel(expert, dc, obs, relabel_key, out)
  return (obs, actions, is_val), (0, 0), key


def _labels_meta(expert: Expert, dc, round_: int, dagger_steps: int, select_steps: int) -> dict:
  """What a labels file records of its data: the body, the expert that labelled it and how."""
  labels = {k: getattr(dc, k) for k in _LABEL_FIELDS}
  return {
    "env": expert.config.env.name,
    "expert": mbmf_dir.expert_identity(expert),
    "expert_dir": str(expert.run_dir),  # where it was, for the reader: the identity is "expert"
    "round": round_,
    "dagger_steps": dagger_steps,
    "select_steps": select_steps,  # the selections that chose the policies which gathered the data
    **labels,
  }


def _round_row(round_: int, samples: int, m, ev: Evaluation, env_steps: int) -> dict:
  return {
    "stage": "distill",
    "round": round_,
    "samples": int(samples),
    "loss_first": float(m.loss[0]),
    "loss_last": float(m.loss[-1]),
    "val_mse": float(m.val_mse),
    **evaluation_columns(ev),
    "env_steps": env_steps,
  }


def _expert_row(expert: Expert, config: MBMFConfig) -> dict:
  """The MPC expert scored on the evaluator's episodes (`Expert.make_mpc_evaluator`)."""
  start = time.perf_counter()
  ev = jax.jit(expert.make_mpc_evaluator(config.eval_episodes))(eval_key(config))
  row = {"stage": "expert", **evaluation_columns(ev), "env_steps": expert.env_steps}
  row["time_s"] = time.perf_counter() - start
  logger.info(
    f"[expert] the MPC expert (iteration {expert.iteration}) on the evaluator's {config.eval_episodes} episodes: "
    f"return {row['return_mean']:.1f} [{row['return_min']:.1f}, {row['return_max']:.1f}], "
    f"quartiles {row['return_q25']:.1f} / {row['return_median']:.1f} / {row['return_q75']:.1f} ({row['time_s']:.0f}s)"
  )
  return row


def _log_round(row: dict, rounds: int, expert: Expert, expert_return, selection=None) -> None:
  if expert_return is None:
    versus = f"the expert's last MPC episode: {expert.history[-1]['return_mean']:.1f}"
  elif expert_return > 0:
    versus = f"{row['expert_fraction']:.0%} of the expert's {expert_return:.1f}"
  else:  # a share of a return <= 0 means nothing
    versus = f"the expert's {expert_return:.1f}"
  logger.info(
    f"[distill {row['round']}/{rounds}] {row['samples']} expert labels, NLL {row['loss_first']:.3f} -> "
    f"{row['loss_last']:.3f}, held-out action MSE {row['val_mse']:.4f}, policy return {row['return_mean']:.1f} "
    f"[{row['return_min']:.1f}, {row['return_max']:.1f}] ({versus}; {row['time_s']:.0f}s)"
  )
  if selection is not None:
    fits = ", ".join(f"{r:.1f}" for r in np.asarray(selection))
    logger.info(f"[distill {row['round']}/{rounds}] the fits on the selection episodes: {fits} (the best kept)")


def _label_rollout(expert: Expert, networks, dc, episodes: int, beta: float):
  """`Expert.make_dagger_rollout` with the distill config's label fields."""
  how = {"iterations": dc.label_iterations, "candidates": dc.label_candidates, "noise": dc.action_noise}
  how["pitch"] = label_pitch(dc)
  return expert.make_dagger_rollout(networks, episodes, dc.label_samples, dc.label_start, beta, **how)


def _teacher_data(expert: Expert, networks, dc, params, key, split_key) -> tuple:
  """`distill.teacher_episodes` episodes of the label planner acting alone (beta = 1, so the policy
  params are never acted on): their states [M, O], the labels executed there [M, A] and the held-out
  split [M], as `_dagger_labels` gives them. Logs the planner's return over those episodes."""
  start = time.perf_counter()
  ev, labels = jax.jit(_label_rollout(expert, networks, dc, dc.teacher_episodes, 1.0))(params, key)
  r = reporting.return_columns(np.asarray(ev.returns))
  logger.info(
    f"[distill] the label planner's own {dc.teacher_episodes} episodes: return {r['return_mean']:.1f} "
    f"[{r['return_min']:.1f}, {r['return_max']:.1f}] ({time.perf_counter() - start:.0f}s)"
  )
  return _alive_labels(expert, ev, labels, split_key)


def _dagger_labels(expert: Expert, dagger, params, roll_key, split_key) -> tuple:
  """DAgger: the states the policy visits (of living episodes only) [M, O], the expert's labels
  [M, A], and which go to the held-out split [M]."""
  ev, labels = dagger(params, roll_key)
  return _alive_labels(expert, ev, labels, split_key)


def _alive_labels(expert: Expert, ev, labels, split_key) -> tuple:
  """The living steps' states [M, O] and labels [M, A] of a labelled rollout, and the held-out split [M]."""
  alive = np.asarray(ev.alive)
  visited, labels = jnp.asarray(np.asarray(ev.obs)[alive]), jnp.asarray(np.asarray(labels)[alive])
  new_val = jax.random.uniform(split_key, (visited.shape[0],)) < expert.config.dynamics.val_fraction
  return visited, labels, new_val
