"""The config of MBPO (Janner et al. 2019): SAC trained on short model rollouts branched from real
states, and its presets."""

from __future__ import annotations

import dataclasses
import json
from types import MappingProxyType
from typing import Mapping

from mbrl_jax.configs._validate import ConfigError, as_tuple, group
from mbrl_jax.configs._validate import check as _check
from mbrl_jax.configs._validate import check_float as _check_float
from mbrl_jax.configs._validate import check_int as _check_int
from mbrl_jax.configs.overrides import build
from mbrl_jax.configs.schemas import DynamicsConfig, EnvConfig, Json, check_seed, packed, packed_fields


def _widths(obj, field: str) -> None:
  object.__setattr__(obj, field, as_tuple(getattr(obj, field)))
  widths = getattr(obj, field)
  ok = (
    isinstance(widths, tuple)
    and len(widths) >= 1
    and all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in widths)
  )
  _check(ok, field, "must be one or more positive integers", widths)


@group("sac")
@dataclasses.dataclass(frozen=True)
class SACConfig:
  """brax's SAC networks and losses (`brax.training.agents.sac`), as MBPO trains them.

  Attributes:
    hidden_sizes: policy and Q MLP widths.
    learning_rate: Adam step size of the policy and the Q networks (the temperature's is brax's 3e-4).
    discounting: gamma.
    tau: Polyak rate of the target Q networks.
    batch_size: transitions per SAC update.
    reward_scaling: rewards are multiplied by this in the Q target.
    updates_per_step: G, SAC updates per real env step.
    real_ratio: share of each SAC batch drawn from the real data (the rest from the model's rollouts).
  """

  hidden_sizes: tuple = (256, 256)
  learning_rate: float = packed(3e-4)
  discounting: float = packed(0.99)
  tau: float = packed(0.005)
  batch_size: int = 256
  reward_scaling: float = packed(1.0)
  updates_per_step: int = 20
  real_ratio: float = packed(0.05)

  def __post_init__(self):
    _widths(self, "hidden_sizes")
    _check_float(self, "learning_rate", 0.0, 1.0, low_open=True)
    _check_float(self, "discounting", 0.0, 1.0)
    _check_float(self, "tau", 0.0, 1.0, low_open=True)
    _check_int(self, "batch_size", 1)
    _check_float(self, "reward_scaling", 0.0, 1e6, low_open=True)
    _check_int(self, "updates_per_step", 1)
    _check_float(self, "real_ratio", 0.0, 1.0)


@group("rollout")
@dataclasses.dataclass(frozen=True)
class BranchConfig:
  """The model rollouts branched from real states.

  Attributes:
    rollouts_per_step: M, rollouts started (from real states, under the policy) at every real step.
    schedule: MBPO's `rollout_schedule` [epoch_a, epoch_b, length_a, length_b]: the rollout length
      k goes linearly from length_a at epoch a to length_b at epoch b (clipped outside).
    retain_epochs: SAC draws the rollouts of this many epochs (at the current k; the buffer is
      sized for the largest k).
    model_train_freq: real env steps between refits of the model on all real data.
  """

  rollouts_per_step: int = 400
  schedule: tuple = (20, 150, 1, 1)
  retain_epochs: int = 1
  model_train_freq: int = 250

  def __post_init__(self):
    object.__setattr__(self, "schedule", as_tuple(self.schedule))
    _check_int(self, "rollouts_per_step", 1)
    s = self.schedule
    ok = len(s) == 4 and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in s)
    _check(ok and s[2] >= 1 and s[3] >= 1 and s[1] >= s[0], "schedule", "must be [epoch_a, epoch_b >= epoch_a, length_a >= 1, length_b >= 1]", s)  # fmt: skip
    _check_int(self, "retain_epochs", 1)
    _check_int(self, "model_train_freq", 1)

  @property
  def max_length(self) -> int:
    return max(self.schedule[2:])


@dataclasses.dataclass(frozen=True)
class MBPOConfig(Json):
  """MBPO end to end.

  Attributes:
    env: the body (its episodes are `env.episode_length` steps, or end at its termination).
    dynamics: the probabilistic ensemble (kind 'pe'; 'ts1' picks an elite per rollout step and
      samples its Gaussian), refitted every `rollout.model_train_freq` steps; `dynamics.patience`
      stops its training at the holdout loss.
    sac: the agent.
    rollout: the branched model rollouts.
    steps: real env steps of the run, the random ones included.
    init_steps: real steps of uniform random actions first (MBPO's initial exploration).
    epoch_length: real steps per epoch: one evaluation, one checkpoint, one step of the schedule.
    eval_episodes: episodes of the deterministic policy behind each evaluation.
    seed: root of every PRNG key of the run.
  """

  env: EnvConfig = EnvConfig()
  dynamics: DynamicsConfig = DynamicsConfig(
    kind="pe", hidden_sizes=(200, 200, 200, 200), activation="silu", ensemble_size=7, num_elites=5,
    propagation="ts1", learning_rate=1e-3, weight_decay=1e-5, batch_size=256, epochs=100, val_fraction=0.2, patience=5,
  )  # fmt: skip
  sac: SACConfig = SACConfig()
  rollout: BranchConfig = BranchConfig()
  steps: int = 50_000
  init_steps: int = 5_000
  epoch_length: int = 1_000
  eval_episodes: int = 4
  seed: int = packed(0)

  def __post_init__(self):
    _check(self.dynamics.kind == "pe", "dynamics.kind", "must be 'pe' (MBPO samples a probabilistic ensemble)", self.dynamics.kind)  # fmt: skip
    _check_int(self, "epoch_length", 1)
    _check_int(self, "init_steps", 0)
    _check_int(self, "steps", 1)
    _check_int(self, "eval_episodes", 1)
    check_seed(self)
    freq = self.rollout.model_train_freq
    _check(self.epoch_length % freq == 0, "rollout.model_train_freq", f"must divide epoch_length={self.epoch_length}", freq)  # fmt: skip
    for field in ("steps", "init_steps"):
      _check(getattr(self, field) % self.epoch_length == 0, field, f"must be a multiple of epoch_length={self.epoch_length}", getattr(self, field))  # fmt: skip
    _check(self.steps > self.init_steps, "steps", f"must exceed init_steps={self.init_steps}", self.steps)
    members = self.dynamics.planning_members
    _check(
      self.dynamics.propagation == "expectation" or self.rollout.rollouts_per_step % members == 0,
      "rollout.rollouts_per_step",
      f"must be a multiple of the {members} elites for propagation {self.dynamics.propagation!r}",
      self.rollout.rollouts_per_step,
    )

  @classmethod
  def packed_fields(cls) -> dict:
    """{dotted field: its program value} of the fields a run's program takes as data (marked
    `packed`): runs that differ only in them pack into one program (mbpo.run)."""
    return packed_fields(cls)

  def program_config(self) -> "MBPOConfig":
    """This config with its packed fields at their program values: runs of equal program configs
    share one compiled program."""
    from mbrl_jax.configs.overrides import replace

    return replace(self, **self.packed_fields())

  @property
  def epochs(self) -> int:
    """Epochs of SAC after the random steps."""
    return (self.steps - self.init_steps) // self.epoch_length

  @classmethod
  def from_dict(cls, d: dict) -> "MBPOConfig":
    _check(isinstance(d, dict), "config", "must be a JSON object of config fields", type(d).__name__)
    d = dict(d)
    for name in sorted(set(d) - {f.name for f in dataclasses.fields(cls)}):
      raise ConfigError(name, "is not a config field", d[name])
    sub = {"env": EnvConfig, "dynamics": DynamicsConfig, "sac": SACConfig, "rollout": BranchConfig}
    for name, klass in sub.items():
      if name in d:
        d[name] = build(klass, d[name], name)
    return cls(**d)

  @classmethod
  def from_json(cls, text: str) -> "MBPOConfig":
    return cls.from_dict(json.loads(text))


# mbrl-lib's mbpo_halfcheetah.yaml as the issue gives it: 400 rollouts and 40 SAC updates per step,
# the model (7 x 4 x 200 SiLU, 5 elites) refitted every 250 steps. Sized for a GPU.
MBPO = MBPOConfig(
  env=EnvConfig(episode_length=1000), sac=SACConfig(updates_per_step=40), steps=100_000, eval_episodes=5
)
# Sized for under an hour of the 2-core CPU (docs/RESULTS.md has the timings): an epoch's cost there
# is mostly SAC updates and model rollouts, so 5 updates and 100 rollouts per step, and a 3-layer
# model refitted once per epoch, as its fit on 45 k transitions takes a fifth of an epoch there.
MBPO_CPU = MBPOConfig(
  env=EnvConfig(episode_length=1000),
  dynamics=dataclasses.replace(MBPO.dynamics, hidden_sizes=(200, 200, 200), epochs=40),
  sac=SACConfig(updates_per_step=5),
  rollout=BranchConfig(rollouts_per_step=100, model_train_freq=1000),
  steps=50_000,
)
MBPO_PRESETS = {"mbpo": MBPO, "mbpo-cpu": MBPO_CPU}


def get_mbpo_preset(name: str, env: str | None = None) -> MBPOConfig:
  """The MBPO preset `name`; with `env`, for that env (`env.name` set, then its MBPO_ENV_OVERRIDES row)."""
  from mbrl_jax.configs.overrides import replace

  if name not in MBPO_PRESETS:
    raise ConfigError("preset", f"must be one of {sorted(MBPO_PRESETS)}", name)
  if env is None:
    return MBPO_PRESETS[name]
  return replace(MBPO_PRESETS[name], **{"env.name": env, **MBPO_ENV_OVERRIDES.get(env, {})})


# What a body changes in every MBPO preset: MBPO's own rollout schedules [epoch_a, epoch_b, k_a, k_b]
# (its examples/config rows; HalfCheetah and Walker2d keep the default k = 1), longer on the
# bodies whose models stay accurate for longer.
MBPO_ENV_OVERRIDES: Mapping[str, dict] = MappingProxyType(
  {
    "hopper": {"rollout.schedule": [20, 100, 1, 15]},
    "ant": {"rollout.schedule": [20, 100, 1, 25]},
  }
)
