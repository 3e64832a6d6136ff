"""The one table of options: each flag of `python -m mbrl_jax` and the config field it sets.

The command line builds its parser from these rows and hands the values to `configs.replace`, which
checks them; a ConfigError names a field, and `ARGUMENTS` plus the rows give the option to blame.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from mbrl_jax.configs.overrides import parse_value
from mbrl_jax.configs.schemas import MODEL_KINDS, PLANNER_NAMES, PREDICT_DTYPES, PROPAGATIONS


class Option(NamedTuple):
  """A flag that sets one config field. Its text becomes a value by `choices` (a dict: words ->
  values; a tuple: the word) or else by `parse_value`; `const` makes it a flag without a value."""

  flag: str
  field: str
  help: str
  choices: Any = None
  const: Any = None

  @property
  def dest(self) -> str:
    return self.flag.lstrip("-").replace("-", "_")

  def value(self, text: Any) -> Any:
    if self.const is not None:
      return text
    return self.choices[text] if isinstance(self.choices, dict) else text if self.choices else parse_value(text)


O = Option
# `run`'s options; --set FIELD=VALUE and the sweep's --vary take the same dotted fields.
RUN_OPTIONS = (
  O("--iterations", "iterations", "Algorithm-1 iterations"),
  O("--horizon", "planner.horizon", "H, planning horizon"),
  O("--candidates", "planner.num_candidates", "K, candidate action sequences"),
  O("--particles", "planner.num_particles", "P, trajectory-sampling particles per candidate"),
  O("--unroll", "planner.unroll", "planner horizon steps per loop iteration"),
  O("--planner", "planner", "rs (the paper), cem (PETS), icem or mppi", PLANNER_NAMES),
  O("--episode-length", "env.episode_length", "control steps per episode"),
  O("--ls-iterations", "env.ls_iterations", "cap on MJX line-search iterations (default 8)"),
  O("--solver-iterations", "env.solver_iterations", "cap on MJX solver iterations (default: the model's)"),
  O("--solver-tolerance", "env.solver_tolerance", "MJX solver's early-exit tolerance (default 1e-8)"),
  O("--seed", "seed", "PRNG seed"),
  O("--random-episodes", "data.random_episodes", "episodes of random actions in D_RAND"),
  O("--mpc-episodes", "data.mpc_episodes", "MPC episodes (batched envs) per iteration"),
  O("--rl-fraction", "data.rl_fraction", "share of each minibatch from D_RL"),
  O("--no-aggregation", "data.aggregate", "train on D_RAND and the latest iteration's D_RL only", const=False),
  O("--model", "dynamics.kind", "det (the paper), pe (PETS) or oracle (the simulator)", MODEL_KINDS),
  O("--propagation", "dynamics.propagation", "expectation, ts_inf or ts1 (PETS' TS)", PROPAGATIONS),
  O("--epochs", "dynamics.epochs", "model training epochs per iteration"),
  O("--batch-size", "dynamics.batch_size", "model minibatch size"),
  O("--lr", "dynamics.learning_rate", "model learning rate"),
  O("--hidden", "dynamics.hidden_sizes", "hidden layer widths, e.g. 500,500"),
  O("--ensemble-size", "dynamics.ensemble_size", "ensemble members E"),
  O("--predict-dtype", "dynamics.predict_dtype", "matmul dtype of the planner's model", PREDICT_DTYPES),
  O("--predict", "dynamics.predict_delta", "model target: s'-s or s'", {"delta": True, "next": False}),
)
SWEEP_OPTIONS = RUN_OPTIONS[:1]  # --iterations; the rest of a sweep's fields come through --vary
MBMF_OPTIONS = (
  O("--timesteps", "ppo.num_timesteps", "PPO env steps per PPO stage"),
  O("--num-envs", "ppo.num_envs", "PPO parallel envs"),
  O("--num-evals", "ppo.num_evals", "PPO evaluations (the first before training)"),
  O("--dagger-rounds", "distill.dagger_rounds", "DAgger rounds after behaviour cloning"),
  O("--epochs", "distill.epochs", "behaviour-cloning epochs"),
  O("--eval-episodes", "eval_episodes", "episodes behind every stage's evaluation (the same starts)"),
  O("--seed", "seed", "PRNG seed of the MB-MF stages"),
)
MBPO_OPTIONS = (
  O("--steps", "steps", "real env steps of the run, the random ones included"),
  O("--init-steps", "init_steps", "real steps of random actions first"),
  O("--updates-per-step", "sac.updates_per_step", "G, SAC updates per real step"),
  O("--rollouts", "rollout.rollouts_per_step", "M, model rollouts branched per real step"),
  O("--real-ratio", "sac.real_ratio", "share of each SAC batch from real data"),
  O("--model-train-freq", "rollout.model_train_freq", "real steps between model refits"),
  O("--eval-episodes", "eval_episodes", "episodes behind each evaluation"),
  O("--seed", "seed", "PRNG seed (--seeds packs several)"),
)
# The argument behind each field that the library names in a ConfigError but is no config field.
_ARGS = "out preset seeds studies vary devices stages run_index steps iteration policy width height time_limit episodes"
ARGUMENTS = {
  "env.name": "env",
  "env.module": "--env-module",
  "dirs": "MBMF_DIR",
  "run_dir": "run_dir",
  "plan": "--distributed",
  **{f: "--" + f.replace("_", "-") for f in (_ARGS + " coordinator num_processes process_id").split()},
}
