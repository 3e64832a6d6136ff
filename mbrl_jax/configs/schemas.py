"""The config schemas of a model-based run: env, dynamics model, data, and MBRLConfig (the
planners' configs live in `planners`).

Frozen dataclasses validated on construction. Every field that fixes a shape or a trip count (K,
H, ensemble size, widths, episode length, epochs) lives here, so that a config closed over by a
`make_*` factory determines one XLA program. Values derived from a config come from functions,
never written back into it.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, Optional

from mbrl_jax.configs._validate import ConfigError, as_tuple, check_bool, group
from mbrl_jax.configs._validate import check as _check
from mbrl_jax.configs._validate import check_float as _check_float
from mbrl_jax.configs._validate import check_int as _check_int
from mbrl_jax.configs.planners import (  # noqa: F401  (re-exported: the schemas of a run)
  PLANNER_CONFIGS,
  PLANNER_NAMES,
  CEMConfig,
  ICEMConfig,
  MPPIConfig,
  RandomShootingConfig,
  planner_name,
)


def packed(default: Any, program_value: Any = None) -> Any:
  """A field that a run's program takes as data (mbrl.RunParams), not as a shape: runs that differ
  only in packed fields share one compiled program, on a run axis. `program_value` is the value
  `program_config` gives it (the field's default unless said; the seed's is 0)."""
  value = default if program_value is None else program_value
  return dataclasses.field(default=default, metadata={"packed": value})


def packed_fields(cls) -> dict:
  """{dotted field: its program value} of the fields of the config class `cls` marked `packed`
  (its own and its groups')."""
  out = {}
  for f in dataclasses.fields(cls):
    if "packed" in f.metadata:
      out[f.name] = f.metadata["packed"]
    elif dataclasses.is_dataclass(f.default):
      out.update({f"{f.name}.{g.name}": g.metadata["packed"] for g in dataclasses.fields(f.default) if "packed" in g.metadata})  # fmt: skip
  return out


ENV_IMPLS = ("jax", "warp")  # MJX implementations (mujoco.mjx.put_model's impl)
PREDICT_DTYPES = ("float32", "bfloat16", "auto")
MODEL_KINDS = ("det", "pe", "oracle")
ACTIVATIONS = ("relu", "silu")
PROPAGATIONS = ("expectation", "ts_inf", "ts1")


@group("env")
@dataclasses.dataclass(frozen=True)
class EnvConfig:
  """The simulated task.

  Attributes:
    name: a registered env (`mbrl_jax.envs.REGISTRY`).
    module: the Python module whose import registers `name` (an env of the user's own; None for a
      built-in body or an installed package's `mbrl_jax.envs` entry point). It is imported where
      the name is looked up and not yet registered, so that a saved config finds its env.
    episode_length: control steps per episode; episodes never reset mid-way.
    impl: MJX implementation: 'jax' (any device) or 'warp' (NVIDIA GPUs, needs the warp package).
    solver_iterations: cap on MJX constraint-solver iterations; None keeps the model's own (4).
      Fewer are faster on a GPU but change the dynamics (experiments/solver_fidelity.py; what 1 did
      on a GPU is in docs/BENCHMARKS.md).
    ls_iterations: cap on MJX line-search iterations per solver iteration, default 8; None keeps
      the model's own (50). Batched MJX runs every line-search step as a sequential step even
      after the search has converged, so the cap sets the simulator's latency (docs/BENCHMARKS.md
      measures its speed and how far it moves the episodes). MuJoCo Playground caps it likewise.
    solver_tolerance: MJX solver's early-exit tolerance; None keeps MuJoCo's 1e-8.
  """

  name: str = "halfcheetah"
  module: Optional[str] = None
  episode_length: int = 1000
  impl: str = "jax"
  solver_iterations: Optional[int] = None
  ls_iterations: Optional[int] = 8
  solver_tolerance: Optional[float] = None

  def __post_init__(self):
    # A registered name: checked where the registry is looked up (envs.get_spec), so that configs
    # imports nothing of the package and an env registered later is accepted.
    _check(isinstance(self.name, str) and bool(self.name), "name", "must be an env's registered name", self.name)
    _check(
      self.module is None or (isinstance(self.module, str) and bool(self.module)),
      "module",
      "must be a module name or None",
      self.module,
    )
    _check_int(self, "episode_length", 1)
    _check(self.impl in ENV_IMPLS, "impl", f"must be one of {ENV_IMPLS}", self.impl)
    for field in ("solver_iterations", "ls_iterations"):
      if getattr(self, field) is not None:
        _check_int(self, field, 1)
    if self.solver_tolerance is not None:
      _check_float(self, "solver_tolerance", 0.0, 1.0, low_open=True)


@group("dynamics")
@dataclasses.dataclass(frozen=True)
class DynamicsConfig:
  """Ensemble of MLPs predicting normalized state deltas (or next states).

  Attributes:
    kind: 'det' (the paper's regression ensemble, Eqn. 1), 'pe' (PETS' probabilistic ensemble:
      Gaussian heads, NLL loss, elites) or 'oracle' (no learned model: the planner scores its
      candidates on copies of the true simulator; the upper bound).
    hidden_sizes: widths of the hidden layers.
    activation: 'relu' (the paper) or 'silu' (PETS / mbrl-lib's swish).
    ensemble_size: members E; E = 1 is the paper's single network.
    num_elites: members the planner uses, the best on validation NLL ('pe' only; None: all E).
    propagation: how imagined particles use the members (trajectory sampling, PETS):
      'expectation' (the members' mean prediction, the paper's ensemble), 'ts_inf' (a particle
      keeps one member for the whole horizon), 'ts1' (a fresh member every step). With 'pe' the
      TS modes also sample the predicted Gaussian.
    predict_delta: True predicts s' - s (the paper); False predicts s' (the report's Fig 4.1 ablation).
    learning_rate: Adam step size.
    weight_decay: L2 decay added to the gradients (torch Adam's weight_decay, as mbrl-lib).
    logvar_penalty: weight of the soft log-variance bounds' term, sum(max) - sum(min) ('pe').
    batch_size: minibatch size per member.
    epochs: passes over the training set per Algorithm-1 iteration (with `patience`, the most).
    patience: None trains `epochs` epochs; an int stops once no member's loss (the model's own:
      NLL for 'pe') on a held-out sample improved by 1 % for this many epochs, each member keeping
      its best epoch's weights (MBPO's holdout early stopping).
    val_fraction: share of each collected batch held out for validation.
    norm_eps: standard deviations below this are replaced by 1 when normalizing.
    predict_dtype: 'float32', 'bfloat16' or 'auto': the matmul dtype of predictions (the planner's
      imagined rollouts); training is always float32. 'auto' is decided when a run starts
      (precision.py: bfloat16 where it is faster here and plans alike) and config.json records the
      choice. The choice is a timing, so two runs of one config may choose differently (and then
      differ in every metric after D_RAND): the presets plan in float32, and a run is repeated
      exactly with the dtype its config.json records. docs/BENCHMARKS.md measures what bfloat16
      changes in the chosen actions.
  """

  kind: str = "det"
  hidden_sizes: tuple = (500, 500)
  activation: str = "relu"
  ensemble_size: int = 1
  num_elites: Optional[int] = None
  propagation: str = "expectation"
  predict_delta: bool = packed(True)
  learning_rate: float = packed(1e-3)
  weight_decay: float = 0.0
  logvar_penalty: float = 0.01
  batch_size: int = 512
  epochs: int = 60
  patience: Optional[int] = None
  val_fraction: float = 0.1
  norm_eps: float = 1e-4
  predict_dtype: str = "float32"

  def __post_init__(self):
    object.__setattr__(self, "hidden_sizes", as_tuple(self.hidden_sizes))
    _check(self.kind in MODEL_KINDS, "kind", f"must be one of {MODEL_KINDS}", self.kind)
    _check(
      isinstance(self.hidden_sizes, tuple)
      and len(self.hidden_sizes) >= 1
      and all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in self.hidden_sizes),
      "hidden_sizes",
      "must be one or more positive integers",
      self.hidden_sizes,
    )
    _check(self.activation in ACTIVATIONS, "activation", f"must be one of {ACTIVATIONS}", self.activation)
    _check_int(self, "ensemble_size", 1)
    if self.num_elites is not None:
      _check_int(self, "num_elites", 1, self.ensemble_size)
      _check(
        self.kind == "pe" or self.num_elites == self.ensemble_size,
        "num_elites",
        "is for the probabilistic ensemble (kind 'pe'); the deterministic one uses all members",
        self.num_elites,
      )
    _check(self.propagation in PROPAGATIONS, "propagation", f"must be one of {PROPAGATIONS}", self.propagation)
    check_bool(self, "predict_delta")
    _check_float(self, "learning_rate", 0.0, 1.0, low_open=True)
    _check_float(self, "weight_decay", 0.0, 1.0)
    _check_float(self, "logvar_penalty", 0.0, 1e3)
    _check_int(self, "batch_size", 1)
    _check_int(self, "epochs", 1)
    if self.patience is not None:
      _check_int(self, "patience", 1)
    _check_float(self, "val_fraction", 0.0, 0.5)
    _check_float(self, "norm_eps", 0.0, 1.0, low_open=True)
    _check(
      self.predict_dtype in PREDICT_DTYPES, "predict_dtype", f"must be one of {PREDICT_DTYPES}", self.predict_dtype
    )

  @property
  def planning_members(self) -> int:
    """Members a prediction for the planner uses (the elites of a 'pe' model, else all)."""
    return self.num_elites or self.ensemble_size


def with_planner(config: "MBRLConfig", name: str) -> "MBRLConfig":
  """The same run with another planner type; horizon, K, particles and unroll carry over."""
  _check(name in PLANNER_CONFIGS, "planner", f"must be one of {PLANNER_NAMES}", name)
  if planner_name(config.planner) == name:
    return config
  shared = {f.name: getattr(config.planner, f.name) for f in dataclasses.fields(RandomShootingConfig)}
  return dataclasses.replace(config, planner=PLANNER_CONFIGS[name](**shared))


@group("data")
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
  aggregate: bool = packed(True)
  rl_fraction: Optional[float] = packed(None)

  def __post_init__(self):
    _check_int(self, "random_episodes", 1)
    _check_int(self, "mpc_episodes", 1)
    check_bool(self, "aggregate")
    if self.rl_fraction is not None:
      _check_float(self, "rl_fraction", 0.0, 1.0)


class Json:
  """to_dict / to_json for the top-level configs (their from_dict rebuilds the sub-configs)."""

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)

  def to_json(self) -> str:
    return json.dumps(self.to_dict(), indent=2, sort_keys=True)


def check_seed(obj: Any) -> None:
  _check(
    isinstance(obj.seed, int) and not isinstance(obj.seed, bool) and 0 <= obj.seed < 2**31,
    "seed",
    "must be an integer in [0, 2**31)",
    obj.seed,
  )


@dataclasses.dataclass(frozen=True)
class MBRLConfig(Json):
  """Algorithm 1 end to end.

  Attributes:
    iterations: train -> MPC -> aggregate rounds.
    seed: root of every PRNG key of the run.
    eval_horizons: open-loop prediction-error horizons reported per iteration.
    eval_stride: spacing of the open-loop evaluation start states along each episode.
  """

  env: EnvConfig = EnvConfig()
  dynamics: DynamicsConfig = DynamicsConfig()
  planner: RandomShootingConfig = RandomShootingConfig()  # or CEMConfig, ICEMConfig, MPPIConfig
  data: DataConfig = DataConfig()
  iterations: int = 15
  seed: int = packed(0)  # it only makes the root key
  eval_horizons: tuple = (1, 5, 10, 15)
  eval_stride: int = 10

  @classmethod
  def packed_fields(cls) -> dict:
    return packed_fields(cls)

  def __post_init__(self):
    object.__setattr__(self, "eval_horizons", tuple(self.eval_horizons))
    _check_int(self, "iterations", 1)
    check_seed(self)
    _check(
      len(self.eval_horizons) >= 1 and all(isinstance(h, int) and h >= 1 for h in self.eval_horizons),
      "eval_horizons",
      "must be positive integers",
      self.eval_horizons,
    )
    _check_int(self, "eval_stride", 1)
    _check(
      max(self.eval_horizons) < self.env.episode_length,
      "eval_horizons",
      f"must be shorter than env.episode_length={self.env.episode_length}",
      self.eval_horizons,
    )
    _check(
      type(self.planner) in PLANNER_CONFIGS.values(),
      "planner",
      f"must be a planner config ({', '.join(c.__name__ for c in PLANNER_CONFIGS.values())})",
      self.planner,
    )
    members, particles = self.dynamics.planning_members, self.planner.num_particles
    # Trajectory sampling gives each member an equal block of particles (models/propagation.py).
    _check(
      self.dynamics.propagation == "expectation" or self.dynamics.kind == "oracle" or particles % members == 0,
      "planner.num_particles",
      f"must be a multiple of the {members} planning member(s) for propagation {self.dynamics.propagation!r}",
      particles,
    )

  def to_dict(self) -> dict:
    d = dataclasses.asdict(self)
    d["planner"] = {"type": planner_name(self.planner), **d["planner"]}
    return d

  @classmethod
  def from_dict(cls, d: dict) -> "MBRLConfig":
    """The config `to_dict` wrote; unknown or mistyped fields are ConfigErrors naming them."""
    from mbrl_jax.configs.overrides import build

    _check(isinstance(d, dict), "config", "must be a JSON object of config fields", type(d).__name__)
    d = dict(d)
    for name in sorted(set(d) - {f.name for f in dataclasses.fields(cls)}):
      raise ConfigError(name, "is not a config field", d[name])
    if "planner" in d:
      _check(isinstance(d["planner"], dict), "planner", "must be a JSON object of fields", d["planner"])
      planner = dict(d["planner"])
      kind = planner.pop("type", None)
      _check(kind in PLANNER_CONFIGS, "planner.type", f"must be one of {PLANNER_NAMES}", kind)
      d["planner"] = build(PLANNER_CONFIGS[kind], planner, "planner")
    sub = {"env": EnvConfig, "dynamics": DynamicsConfig, "data": DataConfig}
    for name, klass in sub.items():
      if name in d:
        d[name] = build(klass, d[name], name)
    try:
      return cls(**d)
    except TypeError as e:
      raise ConfigError("config", str(e)) from None

  @classmethod
  def from_json(cls, text: str) -> "MBRLConfig":
    return cls.from_dict(json.loads(text))
