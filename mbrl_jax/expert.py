"""A finished Algorithm-1 run as MB-MF's expert: its final state, its MPC episodes, and its planner
with the final model as the labeller of DAgger's states and as a controller scored on the
evaluator's episodes (`mbrl_jax.mbmf` runs the stages)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax import checkpoint, configs, envs, mbrl, models, planning, rollout, rundir
from mbrl_jax import distill as distill_lib
from mbrl_jax.configs import MBRLConfig


class Evaluation(NamedTuple):
  returns: jax.Array  # [E] undiscounted returns
  obs: jax.Array  # [T, E, O] the states visited (DAgger labels them)
  alive: jax.Array  # [T, E] the step counts (False after a terminating body's episode ended)


def eval_resets(env, key, episodes: int):
  """The evaluator's start states: `episodes` resets drawn with `key`'s first split."""
  return envs.reset_batch(env, jax.random.split(key)[0], episodes)


def evaluation(out: rollout.Rollout) -> Evaluation:
  t = out.transitions
  return Evaluation(rollout.episode_returns(t), t.obs, rollout.alive_mask(t))


def refines(planner) -> bool:
  """Whether the planner refines a sampling distribution over rounds from a mean that a caller can
  set (CEM, iCEM, MPPI); random shooting samples afresh at every step and reads no mean."""
  return hasattr(planner, "iterations")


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
    self.config = MBRLConfig.from_dict(meta["runs"][index])  # its seed and packed fields
    self.index = index
    self.seed = meta["seeds"][index]
    self.history = meta["histories"][index]
    self.state = jax.tree.map(lambda x: x[index], state)

  @property
  def env(self) -> envs.Env:
    """The run's env: the one its stages were built with."""
    return self.mbrl.env

  @property
  def env_steps(self) -> int:
    """Real transitions the MB stage used (D_RAND and every MPC episode; an env that terminates
    counts the steps its episodes lasted, as metrics.csv's real_steps)."""
    row = self.history[self.iteration] if self.iteration < len(self.history) else {}
    return int(row.get("real_steps", configs.real_steps(self.config, self.iteration)))

  def mb_rows(self) -> list:
    """The MB stage's metrics rows: the run's returns against its real steps."""
    return [
      {
        "stage": "mb",
        "iteration": h["iteration"],
        "env_steps": int(h.get("real_steps", configs.real_steps(self.config, h["iteration"]))),
        "return_mean": h["return_mean"],
        "return_min": h["return_min"],
        "return_max": h["return_max"],
      }
      for h in self.history
    ]

  def record(self, run_index: int) -> dict:
    """What an MB-MF directory's expert.json records of it: which expert it is (its run's config,
    index and iteration), its MB returns (6 digits as text, as metrics.csv has them, so that a NaN
    equals itself), and what the stages after distillation read of it (real steps, MB rows)."""
    record = {"run": self.config.to_dict(), "run_index": run_index, "iteration": int(self.iteration)}
    record["returns"] = [f"{float(h['return_mean']):.6g}" for h in self.history]
    record.update(env_steps=self.env_steps, mb_rows=self.mb_rows())
    return json.loads(json.dumps(record, sort_keys=True))  # as read back (tuples become lists)

  def latest_mpc_data(self, iterations: int):
    """(obs [M, O], actions [M, A], is_val [M]) of the last `iterations` iterations' MPC episodes.

    D_RL stores only the steps that an episode lived, so a terminating body's iteration adds fewer
    rows than `mpc_episodes * episode_length`: the history's real steps say how many."""
    d = self.state.d_rl
    steps = [row.get("real_steps") for row in self.history[: self.iteration + 1]]
    if None not in steps and len(steps) == self.iteration + 1:
      n = steps[-1] - steps[max(0, self.iteration - iterations)]
    else:  # a history without real steps: every episode lasted its full length
      n = iterations * self.config.data.mpc_episodes * self.config.env.episode_length
    n = min(int(d.size), int(n))
    idx = (int(d.cursor) - n + np.arange(n)) % d.capacity
    return d.obs[idx], d.action[idx], d.is_val[idx]

  def make_labeler(self, samples: int = 1, batch: int = 64, iterations=None, candidates=None, pitch=None):
    """labels(obs [M, O], key) -> MPC actions [M, A] from the run's final model, each the mean of
    `samples` plans with independent keys, every plan from the planner's initial state (cold: the
    states need not be consecutive; `distill.relabel` uses it), with `iterations` refinement
    rounds per plan, `candidates` sequences per round (None: the run's own) and the objective's
    `pitch` (limit, penalty) (`model_planner`)."""
    plan_fn = self.model_planner(iterations, candidates, pitch)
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
    self,
    networks,
    episodes: int,
    samples: int = 1,
    start: str = "policy",
    beta: float = 0.0,
    iterations=None,
    candidates=None,
    noise: float = 0.0,
    pitch=None,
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
    episodes' returns are then the mixture's. iterations, candidates: the planner's refinement
    rounds per label and candidate sequences per round (None: the run's own). noise
    (`distill.action_noise`): the std of Gaussian noise added to each executed action, clipped to
    the action box (the labels stay noiseless). pitch: the label planner's (limit, penalty) on the
    torso's pitch (`model_planner`)."""
    env = self.env
    low, high = envs.action_bounds(env)
    plan_fn = self.model_planner(iterations, candidates, pitch)
    plan_all = jax.vmap(jax.vmap(plan_fn, in_axes=(None, None, 0, 0)), in_axes=(None, 0, 0, 0))  # [E], [E, S]
    act = distill_lib.mode_policy(networks)
    init = self.initial_planner_state((episodes, samples))
    model_params = self.state.model.params
    prior = self._policy_prior(networks) if start == "policy" and refines(self.config.planner) else None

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
      if noise > 0:
        action = jnp.clip(action + noise * jax.random.normal(jax.random.fold_in(key, 2), action.shape), low, high)
      return action, next_state if start == "warm" else init, label

    run = rollout.make_rollout(env, policy, self.config.env.episode_length)

    def dagger_rollout(params, key):
      out = run(params, eval_resets(env, key, episodes), init, jax.random.split(key)[1])
      return evaluation(out), out.infos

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
    env = self.env
    run = mbrl.make_mpc_rollout(self.config, self.mbrl.model, env)
    init = self.initial_planner_state((episodes,))
    model_params = self.state.model.params

    def evaluate(key):
      return evaluation(run(model_params, eval_resets(env, key, episodes), init, jax.random.split(key)[1]))

    return evaluate

  def model_planner(self, iterations=None, candidates=None, pitch=None):
    """The run's planner over its final model; `iterations` replaces its refinement rounds (a
    CEM-family planner's; ConfigError('distill.label_iterations') for random shooting),
    `candidates` its candidate sequences per round (ConfigError('distill.label_candidates') where
    the planner refuses the number), and `pitch` = (limit, penalty) makes its objective lose
    `penalty` per radian of torso pitch past `limit` on each imagined step
    (`distill.label_pitch_limit`; ConfigError for a body without `EnvSpec.pitch_index`)."""
    config = self.config
    if iterations is not None:
      if not refines(config.planner):
        name = configs.planner_name(config.planner)
        raise configs.ConfigError(
          "distill.label_iterations", f"the run's planner ({name}) has no iterations", iterations
        )
      config = configs.replace(config, **{"planner.iterations": iterations})
    if candidates is not None:
      try:
        config = configs.replace(config, **{"planner.num_candidates": candidates})
      except configs.ConfigError as e:  # the planner's own rule (CEM's elites), under the field set
        raise configs.ConfigError("distill.label_candidates", e.message, candidates) from None
    if config.dynamics.kind == "oracle":
      raise ValueError(
        f"{self.run_dir} is an oracle run: its expert plans on simulator states, which DAgger's "
        "observations do not give; use --dagger-rounds 0"
      )
    return mbrl.make_model_planner(config, self.mbrl.model, objective_fn=self._objective(pitch))

  def _objective(self, pitch):
    """The run's objective, less `penalty` per radian of |next_obs[pitch_index]| past `limit`
    (pitch = (limit, penalty)); None for pitch None (the run's own objective)."""
    if pitch is None:
      return None
    limit, penalty = pitch
    index = envs.get_pitch_index(self.config.env)
    if index is None:
      raise configs.ConfigError(
        "distill.label_pitch_limit", f"{self.config.env.name} has no pitch entry (EnvSpec.pitch_index)", limit
      )
    base = envs.get_objective_fn(self.config.env)

    def objective(obs, action, next_obs):
      tilt = jnp.maximum(jnp.abs(next_obs[..., index]) - limit, 0.0)
      return base(obs, action, next_obs) - penalty * tilt

    return objective

  def initial_planner_state(self, batch: tuple = ()):
    """The planner's initial state broadcast to `batch` + its shapes."""
    low, high = envs.action_bounds(self.env)
    state = planning.init_planner_state(self.config.planner, int(self.state.d_rl.action.shape[-1]), low, high)
    return jax.tree.map(lambda x: jnp.broadcast_to(x, batch + x.shape), state)


class RecordedExpert:
  """The expert as an MB-MF directory recorded it (`Expert.record`): what the stages after
  distillation read of it (its config, its env, and in `record()` its real steps and MB rows),
  without its run's checkpoints.
  A directory whose distillation has committed goes on from it where the MB run is not at hand (a
  fresh machine before its MB sweep ran again, gpu.sh's mbmf task); distillation itself reads the
  run, so it is refused here (`mbmf.run_stages`)."""

  def __init__(self, mbmf_dir: Path, index: "int | None" = None):
    self.run_dir = Path(mbmf_dir)
    path = self.run_dir / rundir.EXPERT_RECORD
    try:
      self.saved = json.loads(path.read_text())
      self.config = MBRLConfig.from_dict(self.saved["run"])
      self.index, self.iteration = int(self.saved["run_index"]), int(self.saved["iteration"])
      missing = [k for k in ("returns", "env_steps", "mb_rows") if k not in self.saved]
    except (OSError, ValueError, TypeError, KeyError) as e:  # ConfigError and JSON errors are ValueErrors
      raise configs.ConfigError("run_dir", f"{path} is not an expert record ({e!r})") from None
    if missing:
      raise configs.ConfigError("run_dir", f"{path} is of an older form without {missing}: give the MB run instead")
    if index is not None and index != self.index:
      raise configs.ConfigError("run_index", f"{index}: {path} records run {self.index}")
    self.env = envs.make_env(self.config.env)

  def record(self, run_index: "int | None" = None) -> dict:
    return dict(self.saved)
