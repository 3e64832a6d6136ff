"""The planners' configs: random shooting (the paper's), CEM (PETS), iCEM and MPPI, one class
each, named by `NAME` (what `--planner` and config.json's `planner.type` take)."""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from mbrl_jax.configs._validate import check as _check
from mbrl_jax.configs._validate import check_bool, group
from mbrl_jax.configs._validate import check_float as _check_float
from mbrl_jax.configs._validate import check_int as _check_int


@group("planner")
@dataclasses.dataclass(frozen=True)
class RandomShootingConfig:
  """Random shooting, the paper's MPC (Sec. IV-B): K uniform candidates, the best one's first action.

  The fields up to `unroll` are shared by every planner config (`--horizon`, `--candidates`,
  `--particles`, `--unroll`); the action box is the env's, carried in `PlannerState`.

  Attributes:
    horizon: H, actions per candidate sequence.
    num_candidates: K, candidate sequences per control step (per iteration for CEM / iCEM / MPPI).
    num_particles: P, imagined rollouts per candidate (trajectory sampling, PETS); a candidate's
      score is the mean over its particles. 1 for a deterministic model's expectation.
    unroll: horizon steps per iteration of the imagined-rollout loop (`lax.scan(unroll=...)`);
      unrolling trades compile time for fewer loop round trips on an accelerator.
  """

  NAME: ClassVar[str] = "rs"
  horizon: int = 15
  num_candidates: int = 1000
  num_particles: int = 1
  unroll: int = 1

  def __post_init__(self):
    _check_int(self, "horizon", 1)
    _check_int(self, "num_candidates", 1)
    _check_int(self, "num_particles", 1)
    _check_int(self, "unroll", 1)


@group("planner")
@dataclasses.dataclass(frozen=True)
class CEMConfig(RandomShootingConfig):
  """The cross-entropy method as PETS runs it (Chua et al. 2018; mbrl-lib's CEMOptimizer).

  Each of `iterations` rounds samples K sequences from a per-step Gaussian (truncated at 2 std and
  clipped to the action box), keeps the best `elite_fraction` of them and moves the mean and std
  towards the elites' with momentum `alpha` (new = alpha * old + (1 - alpha) * elites'). The std is
  bounded by half the distance of the mean to the nearer bound, so samples stay mostly inside the
  box. Warm start: the next control step starts from this step's mean shifted by one step; the
  std restarts at `init_std`.

  Attributes:
    iterations: refinement rounds per control step.
    elite_fraction: share of the population that forms the elites (at least 2 of them).
    alpha: momentum of the mean / std update (0: jump to the elites' statistics).
    init_std: initial std, as a fraction of the action box's half-width.
    return_best: execute the best sequence sampled instead of the final mean (PETS: the mean).
  """

  NAME: ClassVar[str] = "cem"
  num_candidates: int = 400
  iterations: int = 5
  elite_fraction: float = 0.16
  alpha: float = 0.1
  init_std: float = 0.5
  return_best: bool = False

  def __post_init__(self):
    super().__post_init__()
    _check_int(self, "iterations", 1)
    _check_float(self, "elite_fraction", 0.0, 1.0, low_open=True)
    _check_float(self, "alpha", 0.0, 1.0)
    _check(self.alpha < 1.0, "alpha", "must be below 1 (1 never moves the distribution)", self.alpha)
    _check_float(self, "init_std", 0.0, 10.0, low_open=True)
    check_bool(self, "return_best")
    _check(self.num_candidates >= 2, "num_candidates", "must be >= 2 for CEM's elites", self.num_candidates)


@group("planner")
@dataclasses.dataclass(frozen=True)
class ICEMConfig(CEMConfig):
  """iCEM (Pinneri et al. 2020): CEM with colored noise, a shrinking population and kept elites.

  Samples are Gaussian noise with power spectrum 1/f^noise_beta along the horizon (0 = white,
  as CEM; 2-2.5 suits HalfCheetah in the paper), clipped to the box. Iteration i samples
  max(K / population_decay^i, 2 * elites) sequences, adds `keep_elites_fraction` of the previous
  iteration's elites (at i = 0: of the previous control step's, shifted by one step), and the last
  iteration also evaluates the mean itself. The best sequence seen is executed.

  Attributes:
    noise_beta: colored-noise exponent.
    population_decay: gamma, the population's shrink factor per iteration (>= 1).
    keep_elites_fraction: xi, share of the elites carried to the next iteration and control step.
  """

  NAME: ClassVar[str] = "icem"
  iterations: int = 3
  elite_fraction: float = 0.05
  noise_beta: float = 2.5
  population_decay: float = 1.25
  keep_elites_fraction: float = 0.3
  return_best: bool = True

  def __post_init__(self):
    super().__post_init__()
    _check_float(self, "noise_beta", 0.0, 10.0)
    _check_float(self, "population_decay", 1.0, 100.0)
    _check_float(self, "keep_elites_fraction", 0.0, 1.0)


@group("planner")
@dataclasses.dataclass(frozen=True)
class MPPIConfig(RandomShootingConfig):
  """Model-predictive path integral control (Williams et al. 2017; mbrl-lib's MPPIOptimizer).

  Each of `iterations` rounds perturbs the mean sequence with Gaussian noise of std `sigma`,
  smooths it along the horizon (a_t = beta (mean_t + noise_t) + (1 - beta) a_{t-1}, from the last
  executed action), clips to the box and moves the mean to the returns' softmax-weighted average,
  weights exp((R - max R) / temperature). The mean carries over, shifted, to the next step.

  Attributes:
    iterations: refinement rounds per control step.
    temperature: lambda of the exponential weights (smaller: greedier).
    sigma: noise std, in action units.
    beta: smoothing coefficient in (0, 1]; 1 is no smoothing.
  """

  NAME: ClassVar[str] = "mppi"
  num_candidates: int = 400
  iterations: int = 5
  temperature: float = 0.1
  sigma: float = 0.5
  beta: float = 0.6

  def __post_init__(self):
    super().__post_init__()
    _check_int(self, "iterations", 1)
    _check_float(self, "temperature", 0.0, 1e6, low_open=True)
    _check_float(self, "sigma", 0.0, 10.0, low_open=True)
    _check_float(self, "beta", 0.0, 1.0, low_open=True)


PLANNER_CONFIGS = {c.NAME: c for c in (RandomShootingConfig, CEMConfig, ICEMConfig, MPPIConfig)}
PLANNER_NAMES = tuple(PLANNER_CONFIGS)


def planner_name(config: Any) -> str:
  return type(config).NAME
