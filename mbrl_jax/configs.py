"""Frozen, validated configs and named presets.

Every field that fixes a shape or a trip count (K, H, ensemble size, widths, episode length, epochs)
lives here, so that a config closed over by a `make_*` factory determines one XLA program.
Values derived from a config come from functions, never written back into it.
"""
from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, Optional

ENV_NAMES = ("halfcheetah",)
PREDICT_DTYPES = ("float32", "bfloat16")


def _check(cond: bool, field: str, msg: str, value: Any) -> None:
  if not cond:
    raise ValueError(f"{field}: {msg} (got {value!r})")


def _check_int(obj: Any, field: str, low: int, high: Optional[int] = None) -> None:
  value = getattr(obj, field)
  ok = isinstance(value, int) and not isinstance(value, bool) and value >= low
  if high is not None:
    ok = ok and value <= high
  rng = f">= {low}" if high is None else f"in [{low}, {high}]"
  _check(ok, field, f"must be an integer {rng}", value)


def _check_float(obj: Any, field: str, low: float, high: float, low_open: bool = False) -> None:
  value = getattr(obj, field)
  ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
  ok = ok and (value > low if low_open else value >= low) and value <= high
  bracket = "(" if low_open else "["
  _check(ok, field, f"must be a number in {bracket}{low}, {high}]", value)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  """The simulated task.

  Attributes:
    name: environment name (only 'halfcheetah').
    episode_length: control steps per episode; episodes never reset mid-way.
    backend: brax physics backend; 'mjx' is the design's choice.
    solver_iterations: cap on MJX constraint-solver iterations; None keeps the model's own (4).
      Fewer are faster on a GPU but change the dynamics (experiments/solver_fidelity.py), and 1
      gave NaN states in MPC episodes on an H100 (docs/BENCHMARKS.md).
    ls_iterations: cap on MJX line-search iterations per solver iteration, default 8; None keeps
      the model's own (50). Both caps apply to the 'mjx' backend only. Batched MJX runs every
      line-search step as a sequential step even after the search has converged, so the cap
      sets the simulator's latency: 8 makes an MPC step ~3x faster on an H100 and leaves 12 of
      16 random 1000-step episodes bit-identical to 50 (the others first differ after 193-759
      steps; docs/BENCHMARKS.md). MuJoCo Playground caps it likewise.
    solver_tolerance: MJX solver's early-exit tolerance; None keeps MuJoCo's 1e-8.
    small_linalg: run MJX's Cholesky factor/solve of the 9x9 mass matrix and Newton Hessian as
      unrolled element-wise ops (mbrl_jax/small_linalg.py) instead of library calls.
  """
  name: str = "halfcheetah"
  episode_length: int = 1000
  backend: str = "mjx"
  solver_iterations: Optional[int] = None
  ls_iterations: Optional[int] = 8
  solver_tolerance: Optional[float] = None
  small_linalg: bool = False

  def __post_init__(self):
    _check(self.name in ENV_NAMES, "env.name", f"must be one of {ENV_NAMES}", self.name)
    _check_int(self, "episode_length", 1)
    _check(self.backend in ("mjx", "generalized", "positional", "spring"), "env.backend",
           "must be a brax backend name", self.backend)
    for field in ("solver_iterations", "ls_iterations"):
      if getattr(self, field) is not None:
        _check_int(self, field, 1)
    if self.solver_tolerance is not None:
      _check_float(self, "solver_tolerance", 0.0, 1.0, low_open=True)
    _check(isinstance(self.small_linalg, bool), "small_linalg", "must be true or false", self.small_linalg)


@dataclasses.dataclass(frozen=True)
class DynamicsConfig:
  """Ensemble of MLPs predicting normalized state deltas (or next states).

  Attributes:
    hidden_sizes: widths of the hidden layers (ReLU).
    ensemble_size: members E; E = 1 is the paper's single network.
    predict_delta: True predicts s' - s (the paper); False predicts s' (the report's Fig 4.1 ablation).
    learning_rate: Adam step size.
    batch_size: minibatch size per member.
    epochs: passes over the training set per Algorithm-1 iteration.
    val_fraction: share of each collected batch held out for validation.
    norm_eps: standard deviations below this are replaced by 1 when normalizing.
    predict_dtype: 'float32' or 'bfloat16': the matmul dtype of predictions (the planner's
      imagined rollouts); training is always float32. docs/BENCHMARKS.md measures what bfloat16
      changes in the chosen actions.
  """
  hidden_sizes: tuple = (500, 500)
  ensemble_size: int = 1
  predict_delta: bool = True
  learning_rate: float = 1e-3
  batch_size: int = 512
  epochs: int = 60
  val_fraction: float = 0.1
  norm_eps: float = 1e-4
  predict_dtype: str = "float32"

  def __post_init__(self):
    object.__setattr__(self, "hidden_sizes", tuple(self.hidden_sizes))
    _check(len(self.hidden_sizes) >= 1 and all(isinstance(h, int) and h >= 1 for h in self.hidden_sizes),
           "hidden_sizes", "must be one or more positive integers", self.hidden_sizes)
    _check_int(self, "ensemble_size", 1)
    _check(isinstance(self.predict_delta, bool), "predict_delta", "must be a bool", self.predict_delta)
    _check_float(self, "learning_rate", 0.0, 1.0, low_open=True)
    _check_int(self, "batch_size", 1)
    _check_int(self, "epochs", 1)
    _check_float(self, "val_fraction", 0.0, 0.5)
    _check_float(self, "norm_eps", 0.0, 1.0, low_open=True)
    _check(self.predict_dtype in PREDICT_DTYPES, "predict_dtype", f"must be one of {PREDICT_DTYPES}",
           self.predict_dtype)


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
  """Random-shooting MPC.

  Attributes:
    horizon: H, actions per candidate sequence.
    num_candidates: K, candidate sequences per control step.
    action_low, action_high: bounds of the uniform proposal (the env's action box).
    unroll: horizon steps per iteration of the imagined-rollout loop (`lax.scan(unroll=...)`);
      unrolling trades compile time for fewer loop round trips on an accelerator.
  """
  horizon: int = 15
  num_candidates: int = 1000
  action_low: float = -1.0
  action_high: float = 1.0
  unroll: int = 1

  def __post_init__(self):
    _check_int(self, "horizon", 1)
    _check_int(self, "num_candidates", 1)
    _check_int(self, "unroll", 1)
    _check(self.action_low < self.action_high, "action_low", "must be below action_high",
           (self.action_low, self.action_high))


@dataclasses.dataclass(frozen=True)
class DataConfig:
  """What Algorithm 1 collects and how it is mixed.

  Attributes:
    random_episodes: episodes of uniform random actions in D_RAND (collected as a batch of envs).
    mpc_episodes: MPC episodes per iteration (a batch of envs stepped together).
    aggregate: True keeps every iteration's D_RL; False trains on D_RAND plus the latest D_RL only.
    rl_fraction: if set, the share of each minibatch drawn from D_RL (once D_RL holds data);
      None samples uniformly from the union.
  """
  random_episodes: int = 10
  mpc_episodes: int = 1
  aggregate: bool = True
  rl_fraction: Optional[float] = None

  def __post_init__(self):
    _check_int(self, "random_episodes", 1)
    _check_int(self, "mpc_episodes", 1)
    _check(isinstance(self.aggregate, bool), "aggregate", "must be a bool", self.aggregate)
    if self.rl_fraction is not None:
      _check_float(self, "rl_fraction", 0.0, 1.0)


class _Json:
  """to_dict / to_json for the top-level configs (their from_dict rebuilds the sub-configs)."""

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)

  def to_json(self) -> str:
    return json.dumps(self.to_dict(), indent=2, sort_keys=True)


def _check_seed(obj: Any) -> None:
  _check(isinstance(obj.seed, int) and not isinstance(obj.seed, bool) and 0 <= obj.seed < 2**31,
         "seed", "must be an integer in [0, 2**31)", obj.seed)


@dataclasses.dataclass(frozen=True)
class MBRLConfig(_Json):
  """Algorithm 1 end to end.

  Attributes:
    iterations: train -> MPC -> aggregate rounds.
    seed: root of every PRNG key of the run.
    eval_horizons: open-loop prediction-error horizons reported per iteration.
    eval_stride: spacing of the open-loop evaluation start states along each episode.
  """
  env: EnvConfig = EnvConfig()
  dynamics: DynamicsConfig = DynamicsConfig()
  planner: PlannerConfig = PlannerConfig()
  data: DataConfig = DataConfig()
  iterations: int = 15
  seed: int = 0
  eval_horizons: tuple = (1, 5, 10, 15)
  eval_stride: int = 10

  def __post_init__(self):
    object.__setattr__(self, "eval_horizons", tuple(self.eval_horizons))
    _check_int(self, "iterations", 1)
    _check_seed(self)
    _check(len(self.eval_horizons) >= 1 and all(isinstance(h, int) and h >= 1 for h in self.eval_horizons),
           "eval_horizons", "must be positive integers", self.eval_horizons)
    _check_int(self, "eval_stride", 1)
    _check(max(self.eval_horizons) < self.env.episode_length, "eval_horizons",
           f"must be shorter than env.episode_length={self.env.episode_length}", self.eval_horizons)

  @classmethod
  def from_dict(cls, d: dict) -> "MBRLConfig":
    d = dict(d)
    if "env" in d and "ls_iterations" not in d["env"]:  # written before the cap existed: brax's own 50
      d["env"] = dict(d["env"], ls_iterations=None)
    sub = {"env": EnvConfig, "dynamics": DynamicsConfig, "planner": PlannerConfig, "data": DataConfig}
    for name, klass in sub.items():
      if name in d:
        d[name] = klass(**d[name])
    return cls(**d)

  @classmethod
  def from_json(cls, text: str) -> "MBRLConfig":
    return cls.from_dict(json.loads(text))


def parse_overrides(items) -> dict:
  """["planner.horizon=5", "dynamics.predict_dtype=bfloat16"] -> {"planner.horizon": 5, ...}.

  Values are JSON (5, 0.1, true, [64,64], null); a bare word that is not JSON is a string, so
  `dynamics.predict_dtype=bfloat16` needs no quotes. Types are checked when the config is built.
  """
  out = {}
  for item in items:
    field, sep, value = item.partition("=")
    _check(bool(sep and field), "override", "must be FIELD=VALUE, e.g. planner.horizon=5", item)
    try:
      out[field] = json.loads(value)
    except json.JSONDecodeError:
      _check(value.isidentifier(), field, "must be JSON (5, 0.1, true, [64,64]) or a bare word", value)
      out[field] = value
  return out


def replace(config: MBRLConfig, **overrides: Any) -> MBRLConfig:
  """Returns a copy with dotted overrides, e.g. replace(c, **{"planner.horizon": 5, "seed": 1})."""
  groups: dict = {}
  top: dict = {}
  for key, value in overrides.items():
    if "." in key:
      group, field = key.split(".", 1)
      groups.setdefault(group, {})[field] = value
    else:
      top[key] = value
  for group, fields in groups.items():
    top[group] = dataclasses.replace(getattr(config, group), **fields)
  return dataclasses.replace(config, **top)


# Sized so `make run-halfcheetah` finishes within ~15 minutes on a 2-core CPU (docs/RESULTS.md).
CPU = MBRLConfig(
    env=EnvConfig(episode_length=1000),
    dynamics=DynamicsConfig(hidden_sizes=(256, 256), epochs=60, batch_size=256),
    planner=PlannerConfig(horizon=10, num_candidates=500),
    data=DataConfig(random_episodes=20, mpc_episodes=2),
    iterations=8,
)

# The reference report's settings: lr 1e-3, 1000-step episodes, 15 iterations, H = 15, K = 1000.
PAPER = MBRLConfig(
    env=EnvConfig(episode_length=1000),
    dynamics=DynamicsConfig(hidden_sizes=(500, 500), epochs=60, batch_size=512, learning_rate=1e-3),
    planner=PlannerConfig(horizon=15, num_candidates=1000),
    data=DataConfig(random_episodes=20, mpc_episodes=10),
    iterations=15,
)

PRESETS = {"cpu": CPU, "paper": PAPER}


def get_preset(name: str) -> MBRLConfig:
  if name not in PRESETS:
    raise ValueError(f"preset: must be one of {sorted(PRESETS)} (got {name!r})")
  return PRESETS[name]


@dataclasses.dataclass(frozen=True)
class DistillConfig:
  """Imitating the MPC expert with a Gaussian policy (the paper's policy initialization).

  The policy and value networks are brax PPO's (`make_ppo_networks`, tanh-Gaussian policy), so the
  PPO stage fine-tunes exactly these parameters.

  Attributes:
    hidden_sizes: policy MLP widths. MPC actions are noisy (random shooting's best first action);
      on the CPU preset's run a 2x256 policy cloned for 200 epochs outscored its expert (516-598
      vs 426) where a 2x64 one stayed near 0 (docs/RESULTS.md).
    value_hidden_sizes: value MLP widths (initialized here, trained by PPO).
    last_iterations: imitate the MPC episodes of the run's last this-many iterations (earlier
      iterations are a weaker expert).
    epochs: passes over the imitation data.
    batch_size: minibatch size.
    learning_rate: Adam step size.
    dagger_rounds: DAgger rounds after behaviour cloning: run the policy, label the states it
      visits with the MPC expert (`plan()` with the run's final model), add them, refit.
    dagger_episodes: policy episodes per DAgger round (a batch of envs).
    eval_episodes: episodes that measure the distilled policy (mode actions).
  """
  hidden_sizes: tuple = (256, 256)
  value_hidden_sizes: tuple = (256, 256)
  last_iterations: int = 3
  epochs: int = 200
  batch_size: int = 256
  learning_rate: float = 1e-3
  dagger_rounds: int = 0
  dagger_episodes: int = 2
  eval_episodes: int = 4

  def __post_init__(self):
    for field in ("hidden_sizes", "value_hidden_sizes"):
      object.__setattr__(self, field, tuple(getattr(self, field)))
      widths = getattr(self, field)
      _check(len(widths) >= 1 and all(isinstance(h, int) and h >= 1 for h in widths), field,
             "must be one or more positive integers", widths)
    for field in ("last_iterations", "epochs", "batch_size", "dagger_episodes", "eval_episodes"):
      _check_int(self, field, 1)
    _check_int(self, "dagger_rounds", 0)
    _check_float(self, "learning_rate", 0.0, 1.0, low_open=True)


@dataclasses.dataclass(frozen=True)
class PPOConfig:
  """brax PPO's settings for the model-free stage (arguments of `brax.training.agents.ppo.train`).

  Env steps per PPO update: batch_size * num_minibatches * unroll_length; batch_size *
  num_minibatches must be a multiple of num_envs (brax's requirement).
  """
  num_timesteps: int = 500_000
  num_envs: int = 32
  batch_size: int = 32
  num_minibatches: int = 8
  unroll_length: int = 20
  num_updates_per_batch: int = 4
  learning_rate: float = 3e-4
  entropy_cost: float = 1e-3
  discounting: float = 0.95
  reward_scaling: float = 1.0
  num_evals: int = 6
  num_eval_envs: int = 4

  def __post_init__(self):
    _check_int(self, "num_timesteps", 0)  # 0: no training, the initial parameters come back
    for field in ("num_envs", "batch_size", "num_minibatches", "unroll_length", "num_updates_per_batch",
                  "num_evals", "num_eval_envs"):
      _check_int(self, field, 1)
    per_update = self.batch_size * self.num_minibatches
    _check(per_update % self.num_envs == 0, "num_envs",
           f"must divide batch_size * num_minibatches = {per_update} (brax PPO)", self.num_envs)
    _check_float(self, "learning_rate", 0.0, 1.0, low_open=True)
    _check_float(self, "entropy_cost", 0.0, 1.0)
    _check_float(self, "discounting", 0.0, 1.0)
    _check_float(self, "reward_scaling", 0.0, 1e6, low_open=True)

  @property
  def steps_per_update(self) -> int:
    return self.batch_size * self.num_minibatches * self.unroll_length


@dataclasses.dataclass(frozen=True)
class MBMFConfig(_Json):
  """Model-based -> model-free: distil the MPC expert of a finished run, fine-tune it with PPO, and
  train the same PPO from scratch (the MF baseline)."""
  distill: DistillConfig = DistillConfig()
  ppo: PPOConfig = PPOConfig()
  seed: int = 0

  def __post_init__(self):
    _check_seed(self)

  @classmethod
  def from_dict(cls, d: dict) -> "MBMFConfig":
    d = dict(d)
    if "distill" in d:
      d["distill"] = DistillConfig(**d["distill"])
    if "ppo" in d:
      d["ppo"] = PPOConfig(**d["ppo"])
    return cls(**d)


# CPU: minutes on 2 cores. GPU: brax's HalfCheetah PPO settings (2048 envs, 50 M steps).
MBMF_PRESETS = {
    "cpu": MBMFConfig(),
    "paper": MBMFConfig(
        distill=DistillConfig(dagger_rounds=2, dagger_episodes=10, eval_episodes=10),
        ppo=PPOConfig(num_timesteps=50_000_000, num_envs=2048, batch_size=512, num_minibatches=32,
                      unroll_length=20, num_updates_per_batch=8, num_evals=20, num_eval_envs=128)),
}
