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

import json
import logging
import time
from pathlib import Path
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax import checkpoint, configs, envs, finetune, interrupts, mbrl, models, planning, reporting, rollout, rundir
from mbrl_jax import critic as critic_lib
from mbrl_jax import distill as distill_lib
from mbrl_jax.configs import MBMF_STAGES, MBMFConfig, MBRLConfig

logger = logging.getLogger(__name__)

STAGES = MBMF_STAGES  # the order they run in


class Expert:
  """A finished MB run: its config, stages, and one run's final state (`index` into the runs a
  directory of `run` or a sweep program holds; 0 = the first)."""

  def __init__(self, run_dir: Path, index: int = 0):
    from mbrl_jax.checkpoint import Checkpointer

    self.run_dir = Path(run_dir)
    if not (self.run_dir / "config.json").is_file():
      raise configs.ConfigError("run_dir", f"{self.run_dir} is not a run directory (no config.json)")
    self.config = MBRLConfig.from_json((self.run_dir / "config.json").read_text())
    ckpt = Checkpointer(self.run_dir / "checkpoints")
    try:
      step = ckpt.latest_step()
      if step is None or step < 1:
        raise configs.ConfigError(
          "run_dir", f"{self.run_dir} has no completed MPC iteration to distil (checkpoint {step})"
        )
      self.iteration = step
      self.mbrl = mbrl.make_mbrl(configs.program_config(self.config))
      (state, _), meta = checkpoint.restore_runs(ckpt, step, self.mbrl)
    finally:
      ckpt.close()
    if not 0 <= index < len(meta["seeds"]):
      raise configs.ConfigError("run_index", f"{index}: {self.run_dir} holds {len(meta['seeds'])} run(s)")
    if "runs" in meta:  # a sweep program: the chosen run's own config (its seed and packed fields)
      self.config = MBRLConfig.from_dict(meta["runs"][index])
    self.seed = meta["seeds"][index]
    self.history = meta["histories"][index]
    self.state = jax.tree.map(lambda x: x[index], state)

  @property
  def env_steps(self) -> int:
    """Real transitions the MB stage used (D_RAND and every MPC episode; an env that terminates
    counts the steps its episodes lasted, as metrics.csv's real_steps)."""
    row = self.history[self.iteration] if self.iteration < len(self.history) else {}
    return int(row.get("real_steps", configs.real_steps(self.config, self.iteration)))

  def latest_mpc_data(self, iterations: int):
    """(obs [M, O], actions [M, A], is_val [M]) of the last `iterations` iterations' MPC episodes."""
    d = self.state.d_rl
    per_iteration = self.config.data.mpc_episodes * self.config.env.episode_length
    n = min(int(d.size), iterations * per_iteration)
    idx = (int(d.cursor) - n + np.arange(n)) % d.capacity
    return d.obs[idx], d.action[idx], d.is_val[idx]

  def make_labeler(self, samples: int = 1, batch: int = 64):
    """labels(obs [M, O], key) -> MPC actions [M, A] from the run's final model, each the mean of
    `samples` plans with independent keys, every plan from the planner's initial state (cold: the
    states need not be consecutive; `distill.relabel` uses it)."""
    plan_fn = self.model_planner()
    pstate = self.initial_planner_state(())
    params = self.state.model.params

    def label(x):
      obs, keys = x  # [O], [samples, 2]
      return jnp.mean(jax.vmap(lambda k: plan_fn(params, obs, k, pstate)[0])(keys), axis=0)

    def labels(obs, key):
      keys = jax.random.split(key, (obs.shape[0], samples))
      return jax.lax.map(label, (obs, keys), batch_size=batch)

    return labels

  def make_dagger_rollout(
    self, networks, episodes: int, samples: int = 1, start: str = "policy", beta: float = 0.0, iterations=None
  ):
    """rollout(policy_params, key) -> (Evaluation, labels [T, E, A]): E = `episodes` episodes of the
    policy's mode actions, each visited state labelled by the run's planner with its final model (the
    mean of `samples` plans with independent keys).

    start (`distill.label_start`), where each label's plan starts: "warm" from the planner state
    its previous step left (CEM's shifted mean and elites), as in the MPC episodes that made the
    expert's data, the planner following the policy's states; "cold" from the initial state;
    "policy" from the policy's own H-step action sequence through the model, so a label is the
    planner's refinement of what the policy would do (one mode, not the average of several).
    docs/RESULTS.md measures each. beta: the share of steps (drawn per step and episode) that
    execute the planner's label instead of the policy's action (DAgger's mixture policy); the
    episodes' returns are then the mixture's. iterations: the planner's refinement rounds per
    label (None: the run's own)."""
    env = envs.make_env(self.config.env)
    plan_fn = self.model_planner(iterations)
    plan_all = jax.vmap(jax.vmap(plan_fn, in_axes=(None, None, 0, 0)), in_axes=(None, 0, 0, 0))  # [E], [E, S]
    act = distill_lib.mode_policy(networks)
    init = self.initial_planner_state((episodes, samples))
    model_params = self.state.model.params
    # Random shooting never reads the mean it starts from: no prior to compute.
    reads_mean = configs.planner_name(self.config.planner) != "rs"
    prior = self._policy_prior(networks) if start == "policy" and reads_mean else None

    def policy(params, obs, key, planner_state):
      action = act(params, obs, None, ())[0]
      keys = jax.random.split(key, (obs.shape[0], samples))
      if prior is not None:  # [E, H, A] -> every sample's mean
        planner_state = init._replace(mean=jnp.broadcast_to(prior(params, obs)[:, None], init.mean.shape))
      labels, next_state, _ = plan_all(model_params, obs, keys, planner_state)
      label = jnp.mean(labels, axis=1)
      if beta > 0:
        expert_acts = jax.random.uniform(jax.random.fold_in(key, 1), (obs.shape[0], 1)) < beta
        action = jnp.where(expert_acts, label, action)
      return action, next_state if start == "warm" else init, label

    run = rollout.make_rollout(env, policy, self.config.env.episode_length)

    def dagger_rollout(params, key):
      out = run(params, _eval_resets(env, key, episodes), init, jax.random.split(key)[1])
      return _evaluation(out), out.infos

    return dagger_rollout

  def _policy_prior(self, networks):
    """prior(policy_params, obs [E, O]) -> [E, H, A]: the policy's mode actions along its own
    H-step rollout through the run's model (the planner's mean dynamics)."""
    dynamics_fn = models.mean_dynamics_fn(self.mbrl.model)
    act, model_params = distill_lib.mode_policy(networks), self.state.model.params
    key = jax.random.PRNGKey(0)  # the mean dynamics ignore it

    def prior(params, obs):
      def step(o, _):
        a = act(params, o, None, ())[0]
        return dynamics_fn(model_params, o, a, key), a

      return jnp.swapaxes(jax.lax.scan(step, obs, None, length=self.config.planner.horizon)[1], 0, 1)

    return prior

  def make_mpc_evaluator(self, episodes: int):
    """evaluate(key) -> Evaluation: the expert itself (the run's planner with its final model, warm
    started as in its MPC episodes) over the E = `episodes` start states `make_evaluator` draws
    with `key`, so its return and a policy's compare on the same episodes."""
    c = self.config
    env = envs.make_env(c.env)
    oracle = c.dynamics.kind == "oracle"
    policy = rollout.batched_planner_policy(mbrl.make_model_planner(c, self.mbrl.model, env))
    run = rollout.make_rollout(env, policy, c.env.episode_length, observe=(lambda s: s) if oracle else None)
    init = self.initial_planner_state((episodes,))
    model_params = self.state.model.params

    def evaluate(key):
      return _evaluation(run(model_params, _eval_resets(env, key, episodes), init, jax.random.split(key)[1]))

    return evaluate

  def model_planner(self, iterations=None):
    """The run's planner over its final model; `iterations` replaces its refinement rounds (a
    CEM-family planner's; ConfigError('distill.label_iterations') for random shooting)."""
    config = self.config
    if iterations is not None:
      if not hasattr(config.planner, "iterations"):
        name = configs.planner_name(config.planner)
        raise configs.ConfigError(
          "distill.label_iterations", f"the run's planner ({name}) has no iterations", iterations
        )
      config = configs.replace(config, **{"planner.iterations": iterations})
    if config.dynamics.kind == "oracle":
      raise ValueError(
        f"{self.run_dir} is an oracle run: its expert plans on simulator states, which DAgger's "
        "observations do not give; use --dagger-rounds 0"
      )
    return mbrl.make_model_planner(config, self.mbrl.model)

  def initial_planner_state(self, batch: tuple = ()):
    """The planner's initial state broadcast to `batch` + its shapes."""
    low, high = envs.action_bounds(envs.make_env(self.config.env))
    state = planning.init_planner_state(self.config.planner, int(self.state.d_rl.action.shape[-1]), low, high)
    return jax.tree.map(lambda x: jnp.broadcast_to(x, batch + x.shape), state)


class Evaluation(NamedTuple):
  returns: jax.Array  # [E] undiscounted returns
  obs: jax.Array  # [T, E, O] the states visited (DAgger labels them)
  alive: jax.Array  # [T, E] the step counts (False after a terminating body's episode ended)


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
    return _evaluation(run(params, _eval_resets(env, key, episodes), (), jax.random.split(key)[1]))

  return evaluate


def _eval_resets(env, key, episodes: int):
  """The evaluator's start states: `episodes` resets drawn with `key`'s first split."""
  return envs.reset_batch(env, jax.random.split(key)[0], episodes)


def _evaluation(out: rollout.Rollout) -> Evaluation:
  t = out.transitions
  return Evaluation(rollout.episode_returns(t), t.obs, rollout.alive_mask(t))


def eval_key(config: MBMFConfig) -> jax.Array:
  """The evaluator's key: fixed by the seed, shared by every stage and every evaluation."""
  return jax.random.fold_in(jax.random.PRNGKey(config.seed), 0x5E)


def distill(
  expert: Expert,
  config: MBMFConfig,
  on_row: Callable[[dict], None] = lambda row: None,
  evaluate: Optional[Callable] = None,
):
  """Behaviour cloning (+ DAgger rounds) of the expert. Returns (PolicyParams, rows, dagger steps).

  `evaluate`: the jitted `make_evaluator` of the stages (run_stages passes its one, so that every
  stage shares one compiled evaluator); None builds it here.

  The params returned are those of the round whose policy scored best (PPO starts from them): a
  DAgger round can make the policy worse (docs/RESULTS.md: seed 0's rounds 458.4 -> 238.7), and
  fine-tuning the last round's policy then starts far below the best one.
  The rows mark the round chosen (`chosen` = 1). After each round `on_row(row)` gets its row and
  `interrupts.check()` is called (a safe point)."""
  dc = config.distill
  env = envs.make_env(expert.config.env)
  obs_dim, action_dim = envs.observation_size(env), env.action_size
  networks = distill_lib.make_networks(dc, obs_dim, action_dim)
  key = jax.random.PRNGKey(config.seed)
  init_key, key = jax.random.split(key)
  params = distill_lib.init_params(networks, obs_dim, init_key)
  fit = jax.jit(distill_lib.make_fit(dc, networks))
  T = expert.config.env.episode_length
  evaluate = evaluate or jax.jit(make_evaluator(env, networks, T, config.eval_episodes))
  rows = [_expert_row(expert, config)] if dc.evaluate_expert else []
  expert_return = rows[0]["return_mean"] if rows else None
  for row in rows:
    on_row(row)
  dagger = dc.dagger_rounds and jax.jit(
    expert.make_dagger_rollout(
      networks, dc.dagger_episodes, dc.label_samples, dc.label_start, dc.dagger_beta, dc.label_iterations
    )
  )
  obs, actions, is_val = expert.latest_mpc_data(dc.last_iterations)
  if dc.relabel:  # the expert's own states, labelled afresh with the mean of label_samples plans
    relabel_key, key = jax.random.split(key)
    actions = jax.jit(expert.make_labeler(dc.label_samples))(obs, relabel_key)
  dagger_steps, best = 0, None  # best: (return, round, params)
  for round_ in range(dc.dagger_rounds + 1):
    start = time.perf_counter()
    fit_key, roll_key, _, split_key, key = jax.random.split(key, 5)
    params, m = jax.block_until_ready(fit(params, obs, actions, is_val, fit_key))
    row = _round_row(round_, obs.shape[0], m, evaluate(params, eval_key(config)), expert.env_steps + dagger_steps)
    row["time_s"] = time.perf_counter() - start
    if expert_return is not None:
      row["expert_fraction"] = row["return_mean"] / expert_return if expert_return > 0 else float("nan")
    rows.append(row)
    if best is None or row["return_mean"] > best[0]:
      best = (row["return_mean"], round_, params)
    _log_round(row, dc.dagger_rounds, expert, expert_return)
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
    logger.info(
      f"[distill] PPO starts from round {best[1]} (policy return {best[0]:.1f}), the best of "
      f"{dc.dagger_rounds + 1} rounds"
    )
  return best[2], rows, dagger_steps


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
    f"return {row['return_mean']:.1f} [{row['return_min']:.1f}, {row['return_max']:.1f}] ({row['time_s']:.0f}s)"
  )
  return row


def _log_round(row: dict, rounds: int, expert: Expert, expert_return) -> None:
  versus = (
    f"{row['expert_fraction']:.0%} of the expert's {expert_return:.1f}"
    if expert_return is not None
    else f"the expert's last MPC episode: {expert.history[-1]['return_mean']:.1f}"
  )
  logger.info(
    f"[distill {row['round']}/{rounds}] {row['samples']} expert labels, NLL {row['loss_first']:.3f} -> "
    f"{row['loss_last']:.3f}, held-out action MSE {row['val_mse']:.4f}, policy return {row['return_mean']:.1f} "
    f"[{row['return_min']:.1f}, {row['return_max']:.1f}] ({versus}; {row['time_s']:.0f}s)"
  )


def _dagger_labels(expert: Expert, dagger, params, roll_key, split_key) -> tuple:
  """DAgger: the states the policy visits (of living episodes only) [M, O], the expert's labels
  [M, A], and which go to the held-out split [M]."""
  ev, labels = dagger(params, roll_key)
  alive = np.asarray(ev.alive)
  visited, labels = jnp.asarray(np.asarray(ev.obs)[alive]), jnp.asarray(np.asarray(labels)[alive])
  new_val = jax.random.uniform(split_key, (visited.shape[0],)) < expert.config.dynamics.val_fraction
  return visited, labels, new_val


def abstract_params(env_config, config: MBMFConfig):
  """The PolicyParams structure (shapes only) a stage's checkpoint holds."""
  env = envs.make_env(env_config)
  obs_dim = envs.observation_size(env)
  networks = distill_lib.make_networks(config.distill, obs_dim, env.action_size)
  return jax.eval_shape(lambda k: distill_lib.init_params(networks, obs_dim, k), jax.random.PRNGKey(0))


def load_policy(mbmf_dir: Path, stage: str):
  """(MBMFConfig, PolicyParams) of a finished stage in an MB-MF directory (RUN/mbmf)."""
  from mbrl_jax.checkpoint import Checkpointer

  mbmf_dir = Path(mbmf_dir)
  if stage not in STAGES:
    raise configs.ConfigError("policy", f"must be one of {STAGES}", stage)
  if not (mbmf_dir / "config.json").is_file() or not (mbmf_dir / stage).is_dir():
    raise configs.ConfigError(
      "policy", f"{mbmf_dir} holds no finished {stage} stage (run `python -m mbrl_jax mbmf` first)"
    )
  config = MBMFConfig.from_dict(json.loads((mbmf_dir / "config.json").read_text()))
  env_config = MBRLConfig.from_json((mbmf_dir.parent / "config.json").read_text()).env
  ckpt = Checkpointer(mbmf_dir / stage)
  try:
    step = ckpt.latest_step()
    if step is None:
      raise configs.ConfigError("policy", f"{mbmf_dir / stage} holds no checkpoint")
    params, _ = ckpt.restore(step, abstract_params(env_config, config))
  finally:
    ckpt.close()
  return config, params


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
  run_index: int = 0,
  progress_fn: Optional[Callable[[int, dict], None]] = None,
) -> list:
  """Runs the requested stages (a finished stage's checkpoint is reused, not rerun); returns every
  metrics row, also written to OUT/metrics.csv and drawn in OUT/mbmf.png (OUT = RUN/mbmf by default).

  Raises ConfigError if OUT already holds another MB-MF config, or a stage needs one not yet run.
  Inside an entered `interrupts.Watch`, a signal stops at the next distillation round or PPO
  evaluation (interrupts.Interrupted); finished stages stay committed. `progress_fn(env steps,
  row)` after each distillation round and PPO evaluation.
  """
  on_row = (lambda row: progress_fn(int(row["env_steps"]), dict(row))) if progress_fn else (lambda row: None)
  check_stages(stages)
  expert = Expert(run_dir, run_index)
  if config.distill.dagger_rounds and "distill" in stages:  # the labeller builds: its errors before any file
    expert.model_planner(config.distill.label_iterations)
  out = Path(out) if out is not None else expert.run_dir / "mbmf"
  _prepare_out(out, config, expert, run_index, stages)
  env = envs.make_env(expert.config.env)
  T = expert.config.env.episode_length
  like = abstract_params(expert.config.env, config)
  # One compiled evaluator scores every stage (make_evaluator).
  networks = distill_lib.make_networks(config.distill, envs.observation_size(env), env.action_size)
  evaluate = jax.jit(make_evaluator(env, networks, T, config.eval_episodes))
  results: dict = {}

  def run_distill():
    params, rows, dagger_steps = distill(expert, config, on_row, evaluate)
    return params, {"rows": rows, "dagger_steps": dagger_steps}

  if "distill" in stages or "ppo" in stages:
    results["distill"] = _stage(out, "distill", config, like, run_distill)
  if "ppo" in stages:
    init, meta = results["distill"]
    offset = expert.env_steps + int(meta["dagger_steps"])
    results["ppo"] = _stage(
      out, "ppo", config, like, lambda: ppo_stage(env, config, T, init, offset, "ppo", on_row, evaluate)
    )
  if "mf" in stages:
    results["mf"] = _stage(out, "mf", config, like, lambda: ppo_stage(env, config, T, None, 0, "mf", on_row, evaluate))
  rows = _mb_rows(expert) + [r for name in STAGES if name in results for r in results[name][1]["rows"]]
  reporting.write_metrics_csv(out / "metrics.csv", rows)
  reporting.plot_mbmf(out / "mbmf.png", rows, f"{expert.config.env.name}: MB, MB-MF and MF")
  return rows


def _prepare_out(out: Path, config: MBMFConfig, expert: Expert, run_index: int, stages) -> None:
  """Checks, before anything is written, that `out` is new or holds this config's stages of this
  expert (ConfigError 'out') and that the stages asked can run ('stages'); then records both."""
  if "ppo" in stages and "distill" not in stages and not (out / "distill").exists():
    raise configs.ConfigError("stages", "ppo fine-tunes the distilled policy: run stage distill first")
  saved_config, saved_expert = out / "config.json", out / "expert.json"
  expert_id = {"run": expert.config.to_dict(), "run_index": run_index, "iteration": int(expert.iteration)}
  expert_id = json.loads(json.dumps(expert_id, sort_keys=True))  # as read back (tuples become lists)
  if saved_config.is_file():
    try:
      saved = MBMFConfig.from_dict(json.loads(saved_config.read_text()))
    except (ValueError, TypeError) as e:  # ConfigError and JSON errors are ValueErrors
      raise configs.ConfigError("out", f"{saved_config} is not an MB-MF config ({e}); use another --out") from None
    if saved != config:
      raise configs.ConfigError("out", f"{out} holds another MB-MF config ({saved_config}); use another --out")
    if not saved_expert.is_file() or json.loads(saved_expert.read_text()) != expert_id:
      raise configs.ConfigError(
        "out",
        f"{out} holds MB-MF stages of another expert (not run {run_index} of {expert.run_dir} at iteration "
        f"{expert.iteration}); use another --out",
      )
  elif out.is_dir() and any(p.name != rundir.LOCK_NAME for p in out.iterdir()):
    raise configs.ConfigError("out", f"{out} is not empty and holds no MB-MF config; use another --out")
  else:
    out.mkdir(parents=True, exist_ok=True)
    rundir.write_text(saved_expert, json.dumps(expert_id, sort_keys=True) + "\n")
    rundir.write_text(saved_config, config.to_json() + "\n")


def _stage(out: Path, name: str, config: MBMFConfig, like, fn) -> tuple:
  """(params, metrics) of stage `name`: its checkpoint in out/name where one committed, else fn()'s, saved."""
  from mbrl_jax.checkpoint import Checkpointer

  ckpt = Checkpointer(out / name)
  try:
    step = ckpt.latest_step()
    if step is not None:
      params, metrics = ckpt.restore(step, like)
      logger.info(f"[{name}] reusing {ckpt.directory} (step {step})")
    else:
      params, metrics = fn()
      ckpt.save(0 if name == "distill" else config.ppo.num_timesteps, params, config, metrics)
  finally:
    ckpt.close()
  return params, metrics


def _mb_rows(expert: Expert) -> list:
  """The MB stage's rows: the expert run's returns against its real steps."""
  return [
    {
      "stage": "mb",
      "iteration": h["iteration"],
      "env_steps": int(h.get("real_steps", configs.real_steps(expert.config, h["iteration"]))),
      "return_mean": h["return_mean"],
      "return_min": h["return_min"],
      "return_max": h["return_max"],
    }
    for h in expert.history
  ]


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
