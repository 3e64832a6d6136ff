"""A trained agent in Gymnasium's own MuJoCo task of its body, so that its return sets against the
published tables (SimbaV2, MR.Q, ... report Gymnasium's tasks).

The agent is an MPC run's planner with its last model, an MB-MF stage's policy (mode actions) or an
MBPO run's policy (deterministic); it acts on Gymnasium's observations, one step at a time, and its
actions are mapped linearly from the body's action box onto Gymnasium's (InvertedPendulum's [-1, 1]
onto [-3, 3]; the others are equal). The observations of the bodies below have the same size,
order and meaning in both; Ant's are Gymnasium's without the contact forces
(`include_cfrc_ext_in_observation=False`). The dynamics differ slightly: MJX and MuJoCo step the
same model with different solvers' settings, and brax's XML files are not Gymnasium's.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mbrl_jax import configs, envs
from mbrl_jax.configs import ConfigError

# body -> (Gymnasium task, its make() arguments)
TASKS = {
  "halfcheetah": ("HalfCheetah-v5", {}),
  "hopper": ("Hopper-v5", {}),
  "walker2d": ("Walker2d-v5", {}),
  "swimmer": ("Swimmer-v5", {}),
  "ant": ("Ant-v5", {"include_cfrc_ext_in_observation": False}),
  "inverted_pendulum": ("InvertedPendulum-v5", {}),
}


class Agent(NamedTuple):
  env: configs.EnvConfig
  kind: str  # 'mpc', 'mbpo' or an MB-MF stage
  act: Callable  # (obs [O] numpy, key, carry) -> (action [A] in the body's box, carry)
  carry: object  # what act threads between steps (the planner's warm start)


def _mbpo_agent(run_dir: Path, run_index: int) -> Agent:
  from mbrl_jax.mbpo import run as mbpo_run
  from mbrl_jax.mbpo import stages

  config, runs = mbpo_run.saved(run_dir)
  if not 0 <= run_index < len(runs):
    raise ConfigError("run_index", f"{run_dir} holds {len(runs)} packed run(s)", run_index)
  state = jax.tree.map(lambda x: x[run_index], mbpo_run.restore_latest(run_dir, config, runs))
  mbpo = stages.make_mbpo(config)
  env = envs.make_env(config.env)
  low, high = (jnp.asarray(b) for b in envs.action_bounds(env))
  act = jax.jit(lambda obs, key: low + (mbpo.sac.act(state.sac, obs, key, True) + 1.0) * 0.5 * (high - low))
  return Agent(config.env, "mbpo", lambda obs, key, carry: (act(obs, key), carry), None)


def _mpc_agent(run_dir: Path, run_index: int) -> Agent:
  from mbrl_jax import mbmf, mbrl, planning

  expert = mbmf.Expert(run_dir, run_index)
  env = envs.make_env(expert.config.env)
  plan_fn = jax.jit(mbrl.make_model_planner(expert.config, expert.mbrl.model, env))
  low, high = envs.action_bounds(env)
  params = expert.state.model.params

  def act(obs, key, carry):
    action, carry, _ = plan_fn(params, jnp.asarray(obs, jnp.float32), key, carry)
    return action, carry

  return Agent(
    expert.config.env, "mpc", act, planning.init_planner_state(expert.config.planner, env.action_size, low, high)
  )


def _mbmf_agent(run_dir: Path, stage: str) -> Agent:
  from mbrl_jax import distill, mbmf_dir

  config, params = mbmf_dir.load_policy(run_dir / "mbmf", stage)
  env_config = configs.MBRLConfig.from_json((run_dir / "config.json").read_text()).env
  env = envs.make_env(env_config)
  policy = distill.mode_policy(distill.make_networks(config.distill, envs.observation_size(env), env.action_size))
  act = jax.jit(lambda obs, key: policy(params, obs[None], key, ())[0][0])
  return Agent(env_config, stage, lambda obs, key, carry: (act(obs, key), carry), None)


def load_agent(run_dir: "Path | str", policy: str = "auto", run_index: int = 0) -> Agent:
  """The agent of a run directory: `policy` 'auto' (an MBPO run's policy, else the MPC planner),
  'mpc', 'mbpo' or an MB-MF stage (distill, ppo, mf) of RUN/mbmf."""
  run_dir = Path(run_dir)
  if not (run_dir / "config.json").is_file():
    raise ConfigError("run_dir", f"{run_dir} is not a run directory (no config.json)")
  is_mbpo = "sac" in json.loads((run_dir / "config.json").read_text())
  kind = ("mbpo" if is_mbpo else "mpc") if policy == "auto" else policy
  if kind == "mbpo" or is_mbpo:
    if kind != "mbpo":
      raise ConfigError("policy", f"{run_dir} is an MBPO run: its policy is 'mbpo'", policy)
    return _mbpo_agent(run_dir, run_index)
  if kind == "mpc":
    return _mpc_agent(run_dir, run_index)
  if kind in configs.MBMF_STAGES:
    return _mbmf_agent(run_dir, kind)
  raise ConfigError("policy", f"must be auto, mpc, mbpo or one of {configs.MBMF_STAGES}", policy)


def _saved_env(run_dir: Path) -> configs.EnvConfig:
  if not (run_dir / "config.json").is_file():
    raise ConfigError("run_dir", f"{run_dir} is not a run directory (no config.json)")
  return configs.build(configs.EnvConfig, json.loads((run_dir / "config.json").read_text()).get("env", {}), "env")


def make_task(env_config: configs.EnvConfig):
  """Gymnasium's task of the body, its sizes checked against the body's (ConfigError 'env.name')."""
  import gymnasium

  if env_config.name not in TASKS:
    raise ConfigError("env.name", f"has no Gymnasium task here (bodies: {', '.join(TASKS)})", env_config.name)
  name, kwargs = TASKS[env_config.name]
  task = gymnasium.make(name, max_episode_steps=env_config.episode_length, **kwargs)
  spec = envs.get_spec(env_config.name)
  sizes = (task.observation_space.shape[0], task.action_space.shape[0])
  if sizes != (spec.observation_size, spec.action_size):
    raise ConfigError("env.name", f"{name} has observations and actions of sizes {sizes}, the body {(spec.observation_size, spec.action_size)}")  # fmt: skip
  return task


def evaluate(run_dir: "Path | str", *, policy: str = "auto", episodes: int = 10, seed: int = 0, run_index: int = 0) -> dict:  # fmt: skip
  """`episodes` episodes of the run's agent in Gymnasium's task (reset seeds seed, seed + 1, ...).

  Returns:
    {'task', 'policy', 'returns' [episodes], 'lengths' [episodes], 'return_mean', 'return_std'}.
  """
  if not isinstance(episodes, int) or episodes < 1:
    raise ConfigError("episodes", "must be an integer >= 1", episodes)
  task = make_task(_saved_env(Path(run_dir)))  # first: a body without a task is refused before any loading
  agent = load_agent(run_dir, policy, run_index)
  body = envs.make_env(agent.env)
  low, high = envs.action_bounds(body)
  g_low, g_high = task.action_space.low, task.action_space.high
  returns, lengths, key = [], [], jax.random.PRNGKey(seed)
  for episode in range(episodes):
    obs, _ = task.reset(seed=seed + episode)
    carry, total, steps, done = agent.carry, 0.0, 0, False
    while not done:
      key, step_key = jax.random.split(key)
      action, carry = agent.act(np.asarray(obs, np.float32), step_key, carry)
      g_action = g_low + (np.asarray(action, np.float64) - low) / (high - low) * (g_high - g_low)
      obs, reward, terminated, truncated, _ = task.step(np.clip(g_action, g_low, g_high))
      total, steps, done = total + float(reward), steps + 1, terminated or truncated
    returns.append(total)
    lengths.append(steps)
  task.close()
  r = np.asarray(returns)
  return {"task": TASKS[agent.env.name][0], "policy": agent.kind, "returns": returns, "lengths": lengths,
          "return_mean": float(r.mean()), "return_std": float(r.std())}  # fmt: skip


def describe(result: dict, run_dir: "Path | str") -> str:
  """`evaluate`'s result as one line: task, agent, mean return and spread, episode lengths."""
  r, lengths = result, f"episode lengths {min(result['lengths'])}-{max(result['lengths'])}"
  return f"{r['task']}, {r['policy']} of {run_dir}: return {r['return_mean']:.1f} +- {r['return_std']:.1f} over {len(r['returns'])} episodes ({lengths})"  # fmt: skip
