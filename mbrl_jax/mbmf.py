"""Model-based -> model-free (the paper's MB-MF), from a finished Algorithm-1 run directory.

    RUN/checkpoints (model, D_RL)  --distill-->  RUN/mbmf/distill (policy, normalizer, value init)
                                   --PPO----->   RUN/mbmf/ppo     (fine-tuned policy)
    (baseline)                     --PPO----->   RUN/mbmf/mf      (the same PPO from scratch)

Each arrow reads the previous stage's Orbax checkpoint and writes its own (params, config JSON,
metrics JSON); running the command again reuses every finished stage and runs the missing ones. RUN/mbmf/metrics.csv
holds every evaluation (return against env steps, the MB steps counted for MB-MF as in the
paper's figures) and RUN/mbmf/mbmf.png draws them.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Callable, Optional

import jax
import numpy as np

from mbrl_jax import configs, dagger, envs, finetune, mbmf_dir, reporting, rollout, rundir
from mbrl_jax import critic as critic_lib
from mbrl_jax import distill as distill_lib
from mbrl_jax.configs import MBMF_STAGES, MBMFConfig
from mbrl_jax.evaluator import eval_key, evaluation_columns, make_evaluator
from mbrl_jax.expert import Expert, RecordedExpert

logger = logging.getLogger(__name__)

STAGES = MBMF_STAGES  # the order they run in


def policy_episode(env_config, config: MBMFConfig, params, key: jax.Array):
  """One episode of the policy's mode actions: (return, qpos [T + 1, nq])."""
  env = envs.make_env(env_config)
  networks = distill_lib.make_networks(config.distill, envs.observation_size(env), env.action_size)
  run = rollout.make_rollout(env, distill_lib.mode_policy(networks), env_config.episode_length)

  @jax.jit
  def episode(params, key):
    reset_key, key = jax.random.split(key)
    out = run(params, envs.reset_batch(env, reset_key, 1), (), key)
    return rollout.episode_returns(out.transitions)[0], out.qpos[:, 0]

  return episode(params, key)


def check_stages(stages) -> None:
  """ConfigError('stages') for a stage that is not one of STAGES."""
  unknown = [s for s in stages if s not in STAGES]
  if unknown:
    raise configs.ConfigError("stages", f"must be among {STAGES}", unknown)


def run_stages(
  run_dir: Path,
  config: MBMFConfig,
  stages=STAGES,
  out: Optional[Path] = None,
  run_index: Optional[int] = None,
  progress_fn: Optional[Callable[[int, dict], None]] = None,
) -> list:
  """Runs the requested stages (a finished stage's checkpoint is reused, not rerun); returns the
  metrics rows of the MB stage and of every committed MB-MF stage (also those an earlier call ran),
  also written to OUT/metrics.csv and drawn in OUT/mbmf.png (OUT = RUN/mbmf by default).

  RUN is an MB run (`run_index`: which of its runs, default 0), or an MB-MF directory whose
  expert.json records its expert (`RecordedExpert`): that one goes on in place (OUT = RUN) with the
  stages that do not read the MB run, all but an uncommitted distillation.

  Raises ConfigError if OUT already holds another MB-MF config, or a stage needs one not yet run.
  Inside an entered `interrupts.Watch`, a signal stops at the next distillation round or PPO
  evaluation (interrupts.Interrupted); finished stages stay committed. `progress_fn(env steps,
  row)` after each distillation round and PPO evaluation.
  """
  on_row = (lambda row: progress_fn(int(row["env_steps"]), dict(row))) if progress_fn else (lambda row: None)
  check_stages(stages)
  if rundir.is_mbmf_dir(run_dir):
    expert = RecordedExpert(run_dir, run_index)
    out = mbmf_dir.in_place_out(expert.run_dir, out)
    if {"distill", "ppo"} & set(stages) and "distill" not in mbmf_dir.committed_stages(out):  # ppo would distil first
      raise configs.ConfigError(
        "stages", f"{run_dir} is an MB-MF directory: distill reads the MB run's checkpoints, so give that run"
      )
  else:
    expert = Expert(run_dir, run_index or 0)
    labels = config.distill.dagger_rounds or config.distill.relabel or config.distill.teacher_episodes
    if labels and "distill" in stages:  # the labeller builds: its errors before any file
      expert.model_planner(
        config.distill.label_iterations, config.distill.label_candidates, dagger.label_pitch(config.distill)
      )
    out = Path(out) if out is not None else expert.run_dir / "mbmf"
  data = None
  if config.distill.labels_from is not None and {"distill", "ppo"} & set(stages):
    if "distill" not in mbmf_dir.committed_stages(out):  # read before any file: its errors first
      data = mbmf_dir.load_labels(config.distill.labels_from, expert)
  record = mbmf_dir.prepare(out, config, expert, expert.index, stages)
  env = expert.env
  T = expert.config.env.episode_length
  like = mbmf_dir.abstract_params(expert.config.env, config)
  # One compiled evaluator scores every stage (make_evaluator).
  networks = distill_lib.make_networks(config.distill, envs.observation_size(env), env.action_size)
  evaluate = jax.jit(make_evaluator(env, networks, T, config.eval_episodes))
  results: dict = {}

  def run_distill():
    params, rows, real_steps = dagger.distill(expert, config, on_row, evaluate, data, out)
    # the key's name predates distill.fits: DAgger's real steps and the selections' (PPO's offset)
    return params, {"rows": rows, "dagger_steps": real_steps}

  if "distill" in stages or "ppo" in stages:
    results["distill"] = mbmf_dir.stage(out, "distill", config, like, run_distill)
    mbmf_dir.relabelled_path(out).unlink(missing_ok=True)  # committed: no rerun relabels again
  if "ppo" in stages:
    init, meta = results["distill"]
    offset = record["env_steps"] + int(meta["dagger_steps"])
    results["ppo"] = mbmf_dir.stage(
      out, "ppo", config, like, lambda: ppo_stage(env, config, T, init, offset, "ppo", on_row, evaluate)
    )
  if "mf" in stages:
    results["mf"] = mbmf_dir.stage(
      out, "mf", config, like, lambda: ppo_stage(env, config, T, None, 0, "mf", on_row, evaluate)
    )
  for name in mbmf_dir.committed_stages(out):  # those an earlier call ran: metrics.csv holds every committed stage
    if name not in results:
      results[name] = mbmf_dir.stage(out, name, config, like, None)
  rows = record["mb_rows"] + [r for name in STAGES if name in results for r in results[name][1]["rows"]]
  reporting.write_metrics_csv(out / "metrics.csv", rows)
  reporting.plot_mbmf(out / "mbmf.png", rows, f"{expert.config.env.name}: MB, MB-MF and MF")
  return rows


def fit_critic(env, config: MBMFConfig, episode_length: int, init):
  """PPO's value network fitted to the distilled policy's λ-returns (`mbrl_jax.critic`).

  Returns (PolicyParams with the fitted value, its row, the real env steps its rollouts took)."""
  start = time.perf_counter()
  networks = distill_lib.make_networks(config.distill, envs.observation_size(env), env.action_size)
  fit = jax.jit(critic_lib.make_fit(config.critic, config.ppo, networks, env, episode_length))
  key = jax.random.fold_in(jax.random.PRNGKey(config.seed), 0xC1)
  params, m = jax.block_until_ready(fit(init, key))
  steps = int(np.sum(m.lengths))
  row = {
    "stage": "critic",
    "rounds": config.critic.rounds,
    "samples": steps,
    "loss_first": float(m.loss[0]),
    "loss_last": float(m.loss[-1]),
    "explained_variance": float(m.explained_variance[-1]),
    "sampled_return_mean": float(np.mean(m.returns)),
    "time_s": time.perf_counter() - start,
  }
  logger.info(
    f"[critic] value fitted to {steps} steps of the policy's own sampled episodes (return "
    f"{row['sampled_return_mean']:.1f}): {config.critic.rounds} rounds, MSE {row['loss_first']:.3f} -> "
    f"{row['loss_last']:.3f}, explained variance on held-out episodes {row['explained_variance']:.3f} "
    f"({row['time_s']:.0f}s)"
  )
  return params, row, steps


def ppo_stage(env, config: MBMFConfig, episode_length, init, offset, name, on_row, evaluate):
  """One PPO stage: from `init` (MB-MF: its std set to `ppo.init_std`, then its critic fitted) or
  from scratch (None, MF). Returns (PolicyParams, {"rows": the critic's row, if any, then PPO's})."""
  critic_rows = []
  if init is not None and config.ppo.init_std is not None:
    init = distill_lib.with_std(init, config.ppo.init_std)
  if init is not None and config.critic.rounds:
    init, row, steps = fit_critic(env, config, episode_length, init)
    offset += steps
    row["env_steps"] = offset
    critic_rows.append(row)
  params, rows = finetune.train_ppo(
    env,
    config.ppo,
    config.distill,
    episode_length,
    config.seed,
    lambda params: evaluation_columns(evaluate(params, eval_key(config))),
    init=init,
    env_steps_offset=offset,
    stage=name,
    on_row=on_row,
  )
  return params, {"rows": critic_rows + rows}
