"""The configs of MB-MF: distilling the MPC expert, fine-tuning it with brax's PPO, and their presets."""

from __future__ import annotations

import dataclasses
from typing import Optional

from mbrl_jax.configs._validate import ConfigError, as_tuple, group
from mbrl_jax.configs._validate import check as _check
from mbrl_jax.configs._validate import check_bool as _check_bool
from mbrl_jax.configs._validate import check_float as _check_float
from mbrl_jax.configs._validate import check_int as _check_int
from mbrl_jax.configs.overrides import build
from mbrl_jax.configs.schemas import Json, check_seed

LABEL_STARTS = ("warm", "cold", "policy")
MBMF_STAGES = ("distill", "ppo", "mf")  # distil the expert, fine-tune it with PPO (MB-MF), PPO from scratch (MF)


@group("distill")
@dataclasses.dataclass(frozen=True)
class DistillConfig:
  """Imitating the MPC expert with a Gaussian policy (the paper's policy initialization).

  The policy and value networks are brax PPO's (`make_ppo_networks`, tanh-Gaussian policy), so the
  PPO stage fine-tunes exactly these parameters.

  Attributes:
    hidden_sizes: policy MLP widths (brax PPO's tanh-Gaussian policy; MPC actions are noisy:
      random shooting's best first action, docs/RESULTS.md measures how noisy).
    value_hidden_sizes: value MLP widths (initialized here, trained by PPO).
    last_iterations: imitate the MPC episodes of the run's last this-many iterations (earlier
      iterations are a weaker expert).
    epochs: passes over the imitation data.
    batch_size: minibatch size.
    learning_rate: Adam step size.
    dagger_rounds: DAgger rounds after behaviour cloning: run the policy, label the states it
      visits with the MPC expert (`plan()` with the run's final model), add them, refit.
    dagger_episodes: policy episodes per DAgger round (a batch of envs).
    label_samples: plans averaged into each expert label (DAgger's and `relabel`'s): the mean of
      random shooting's noisy choices, which is what cloning would fit from endless data.
    relabel: label the expert's recorded states afresh (label_samples cold plans of
      label_iterations rounds each) instead of cloning the single noisy action the expert took
      there. docs/RESULTS.md measures it for random shooting and for a CEM expert.
    label_start: where each DAgger label's plan starts: "policy" from the policy's own action
      sequence through the model (a label refines the policy's choice), "warm" from the previous
      step's plan (the planner follows the policy's episode, as the expert's own MPC episodes were
      made), "cold" from the planner's initial state. Random shooting reads none of them.
      docs/RESULTS.md gives the effect of each on a CEM expert.
    label_iterations: refinement rounds of each DAgger or `relabel` label's plan (a CEM-family
      planner's; None: the run's own): a label from the policy's plan can search further than one
      control step of the warm-started expert does, and a cold plan needs more rounds than a warm
      one to be as good (docs/RESULTS.md).
    label_candidates: candidate sequences per round of each DAgger or `relabel` label's plan
      (None: the run's own): a cold label's planner is the controller that DAgger's clone
      learns to be, and more candidates make it a stronger one (docs/RESULTS.md).
    teacher_episodes: episodes of the label planner acting alone (every step executes its label,
      DAgger's mixture at beta = 1) whose states and labels start the data instead of the
      expert's MPC episodes (`last_iterations`), so that every state and label comes from the one
      controller that DAgger's labels teach; their real steps count as DAgger's. 0 starts from
      the expert's episodes. A cold planner with more candidates than the run's own can be a far
      stronger controller than the warm-started expert (docs/RESULTS.md).
    labels_from: an earlier distillation's data of the same expert (its OUT/labels/roundK.npz:
      the states and labels round K fitted, and the real steps its DAgger rounds took) to start
      from instead of the expert's MPC episodes, so that more DAgger rounds go on from it without
      labelling its states again (`mbmf --labels-from`); None starts from the expert's episodes
      (`last_iterations`).
    dagger_beta: the share of a DAgger episode's steps that execute the expert's label instead of
      the policy's action (DAgger's mixture policy: states nearer the expert's own); 0 runs the
      policy alone.
    action_noise: the std of Gaussian noise added to every action executed in the labelled
      episodes (the teacher's and DAgger's), clipped to the action box; their labels stay the
      planner's noiseless ones (DART, Laskey et al. 2017). The states then cover a neighbourhood
      of the gait instead of its one path, so the labels teach the way back to it after the
      small errors that a clone makes (docs/RESULTS.md measures it); 0 executes the actions as
      they are.
    label_pitch_limit: a torso pitch (radians from upright) past which the label planner's
      objective loses `label_pitch_penalty` per radian beyond it, on every imagined step, so that
      the labels steer a tipping torso back: HalfCheetah's clones of labels planned for the reward
      alone turn over onto their backs, and those of this objective stay upright
      (docs/RESULTS.md). The body's `EnvSpec.pitch_index` says where the pitch is; None plans for
      the reward alone. The episodes' returns stay the env's reward.
    label_pitch_penalty: the objective's loss per radian past `label_pitch_limit`, per step.
    fits: policies fitted to each round's data from their own keys (round 0: their own initial
      parameters too; later rounds start each from the round before's kept policy), of which the
      one that scores best on `select_episodes` episodes is kept. Fits of the same labels differ in
      whether an episode falls (docs/RESULTS.md); 1 fits one policy and draws no such episodes.
    select_episodes: the episodes that choose among `fits` policies and among the rounds (with
      `fits` > 1): from start states of their own key, never the evaluator's, so the evaluator's
      figure of the policy kept is not the best of several draws on its own episodes. Their steps
      are real ones: they count in the distillation's real steps, as DAgger's episodes do, and a
      labels file records those that chose the policies which gathered its data, so that a
      distillation from it (`labels_from`) counts them too.
    evaluate_expert: score the MPC expert itself on the evaluator's episodes first (an `expert`
      row; each distillation row then carries `expert_fraction`, its return over the expert's).
  """

  hidden_sizes: tuple = (256, 256)
  value_hidden_sizes: tuple = (256, 256)
  last_iterations: int = 3
  epochs: int = 200
  batch_size: int = 256
  learning_rate: float = 1e-3
  dagger_rounds: int = 0
  dagger_episodes: int = 2
  label_samples: int = 1
  relabel: bool = False
  label_start: str = "policy"
  label_iterations: Optional[int] = None
  label_candidates: Optional[int] = None
  teacher_episodes: int = 0
  labels_from: Optional[str] = None
  dagger_beta: float = 0.0
  action_noise: float = 0.0
  label_pitch_limit: Optional[float] = None
  label_pitch_penalty: float = 10.0
  fits: int = 1
  select_episodes: int = 32
  evaluate_expert: bool = True

  def __post_init__(self):
    for field in ("hidden_sizes", "value_hidden_sizes"):
      object.__setattr__(self, field, as_tuple(getattr(self, field)))
      widths = getattr(self, field)
      _check(
        isinstance(widths, tuple) and len(widths) >= 1 and all(isinstance(h, int) and h >= 1 for h in widths),
        field,
        "must be one or more positive integers",
        widths,
      )
    for field in ("last_iterations", "epochs", "batch_size", "dagger_episodes", "label_samples", "fits"):
      _check_int(self, field, 1)
    _check(
      self.label_start in LABEL_STARTS, "label_start", f"must be one of {', '.join(LABEL_STARTS)}", self.label_start
    )
    for field in ("relabel", "evaluate_expert"):
      _check_bool(self, field)
    _check_int(self, "dagger_rounds", 0)
    _check_int(self, "select_episodes", 1)
    _check_int(self, "teacher_episodes", 0)
    for other in ("relabel", "labels_from"):
      _check(
        not (self.teacher_episodes and getattr(self, other) not in (False, None)),
        "teacher_episodes",
        f"replaces the expert's episodes: {other} must be unset",
        self.teacher_episodes,
      )
    _check_float(self, "dagger_beta", 0.0, 1.0)
    _check_float(self, "action_noise", 0.0, 10.0)
    if self.label_pitch_limit is not None:
      _check_float(self, "label_pitch_limit", 0.0, 3.2, low_open=True)
    _check_float(self, "label_pitch_penalty", 0.0, 1e6)
    for field in ("label_iterations", "label_candidates"):
      if getattr(self, field) is not None:
        _check_int(self, field, 1)
    if self.labels_from is not None:
      _check(
        isinstance(self.labels_from, str) and self.labels_from != "", "labels_from", "must be a path", self.labels_from
      )
      _check(
        not self.relabel, "labels_from", "starts from labels already made: relabel must be false", self.labels_from
      )
    _check_float(self, "learning_rate", 0.0, 1.0, low_open=True)


@group("critic")
@dataclasses.dataclass(frozen=True)
class CriticConfig:
  """Fitting PPO's value network to the distilled policy's own λ-returns before PPO starts
  (`mbrl_jax.critic`): rollouts of the policy (sampled actions, as PPO collects them) in the batched
  env, brax PPO's value targets on them, and regression rounds that recompute the targets.

  Attributes:
    rounds: target recomputations; 0 keeps the value network distillation initialized (random), as
      brax PPO would start from scratch.
    episodes: policy episodes of rollouts (a batch of envs); a quarter of them is held out to
      measure the fit (explained variance). Their real env steps count as MB-MF's.
    epochs: passes over the training episodes' states per round.
    batch_size: minibatch size.
    learning_rate: Adam step size.
  """

  rounds: int = 4
  episodes: int = 8
  epochs: int = 8
  batch_size: int = 256
  learning_rate: float = 1e-3

  def __post_init__(self):
    _check_int(self, "rounds", 0)
    for field in ("epochs", "batch_size"):
      _check_int(self, field, 1)
    _check_int(self, "episodes", 2)  # one held out, one to train on
    _check_float(self, "learning_rate", 0.0, 1.0, low_open=True)


LR_SCHEDULES = ("none", "adaptive_kl")


@group("ppo")
@dataclasses.dataclass(frozen=True)
class PPOConfig:
  """brax PPO's settings for the model-free stage (arguments of `brax.training.agents.ppo.train`).

  Env steps per PPO update: batch_size * num_minibatches * unroll_length; batch_size *
  num_minibatches must be a multiple of num_envs (brax's requirement). The fields after num_evals
  are brax's too, named as there: `learning_rate_schedule` "adaptive_kl" scales the learning rate
  after every minibatch to keep the policy's KL step near `desired_kl` (a fine-tuned policy then
  moves at most that far per step, whatever `learning_rate` says); `max_grad_norm` clips the
  gradient's global norm (None: no clipping). `init_std` (MB-MF only; not brax's): PPO starts from
  the distilled mean with this state-independent pre-tanh std instead of the clone's own (None),
  see `distill.with_std`. docs/RESULTS.md gives their measured effect on MB-MF.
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
  gae_lambda: float = 0.95
  clipping_epsilon: float = 0.3
  learning_rate_schedule: str = "none"
  desired_kl: float = 0.01
  max_grad_norm: Optional[float] = None
  init_std: Optional[float] = None

  def __post_init__(self):
    _check_int(self, "num_timesteps", 0)  # 0: no training, the initial parameters come back
    for field in (
      "num_envs",
      "batch_size",
      "num_minibatches",
      "unroll_length",
      "num_updates_per_batch",
      "num_evals",
    ):
      _check_int(self, field, 1)
    per_update = self.batch_size * self.num_minibatches
    _check(
      per_update % self.num_envs == 0,
      "num_envs",
      f"must divide batch_size * num_minibatches = {per_update} (brax PPO)",
      self.num_envs,
    )
    _check_float(self, "learning_rate", 0.0, 1.0, low_open=True)
    _check_float(self, "entropy_cost", 0.0, 1.0)
    _check_float(self, "discounting", 0.0, 1.0)
    _check_float(self, "reward_scaling", 0.0, 1e6, low_open=True)
    _check_float(self, "gae_lambda", 0.0, 1.0)
    _check_float(self, "clipping_epsilon", 0.0, 10.0, low_open=True)
    _check(
      self.learning_rate_schedule in LR_SCHEDULES,
      "learning_rate_schedule",
      f"must be one of {', '.join(LR_SCHEDULES)}",
      self.learning_rate_schedule,
    )
    _check_float(self, "desired_kl", 0.0, 10.0, low_open=True)
    if self.max_grad_norm is not None:
      _check_float(self, "max_grad_norm", 0.0, 1e9, low_open=True)
    if self.init_std is not None:
      _check_float(self, "init_std", 0.002, 10.0)


@dataclasses.dataclass(frozen=True)
class MBMFConfig(Json):
  """Model-based -> model-free: distil the MPC expert of a finished run, fine-tune it with PPO, and
  train the same PPO from scratch (the MF baseline).

  Attributes:
    eval_episodes: episodes (mode actions) behind every evaluation of every stage: each
      distillation round, each PPO and MF evaluation (brax's own evaluator is not used), all from
      the same start states, so one policy gets one figure whichever stage reports it.
  """

  distill: DistillConfig = DistillConfig()
  critic: CriticConfig = CriticConfig()
  ppo: PPOConfig = PPOConfig()
  seed: int = 0
  eval_episodes: int = 8

  def __post_init__(self):
    check_seed(self)
    _check_int(self, "eval_episodes", 1)

  @classmethod
  def from_dict(cls, d: dict) -> "MBMFConfig":
    """As MBRLConfig.from_dict: unknown or mistyped fields are ConfigErrors naming them."""
    from mbrl_jax.configs._validate import ConfigError

    _check(isinstance(d, dict), "config", "must be a JSON object of config fields", type(d).__name__)
    d = dict(d)
    for name in sorted(set(d) - {f.name for f in dataclasses.fields(cls)}):
      raise ConfigError(name, "is not a config field", d[name])
    for name, klass in (("distill", DistillConfig), ("critic", CriticConfig), ("ppo", PPOConfig)):
      if name in d:
        d[name] = build(klass, d[name], name)
    return cls(**d)


# CPU: minutes on 2 cores. GPU: brax's HalfCheetah PPO settings (2048 envs, 50 M steps).
MBMF_PRESETS = {
  # The last 8 iterations' episodes, DAgger rounds, a fitted critic and PPO's std set to 0.3:
  # docs/RESULTS.md gives what each changed.
  "cpu": MBMFConfig(
    distill=DistillConfig(last_iterations=8, dagger_rounds=2, dagger_episodes=4), ppo=PPOConfig(init_std=0.3)
  ),
  # Its std stays at 0.2: 0.3 was measured on the CPU preset's PPO only (2 experts, 6 seeds).
  "paper": MBMFConfig(
    distill=DistillConfig(dagger_rounds=2, dagger_episodes=10),
    critic=CriticConfig(episodes=64),
    ppo=PPOConfig(
      init_std=0.2,
      num_timesteps=50_000_000,
      num_envs=2048,
      batch_size=512,
      num_minibatches=32,
      unroll_length=20,
      num_updates_per_batch=8,
      num_evals=20,
    ),
    eval_episodes=32,
  ),
}


def get_mbmf_preset(name: str) -> MBMFConfig:
  """The MB-MF preset `name`; ConfigError('preset') naming the presets otherwise."""
  if name not in MBMF_PRESETS:
    raise ConfigError("preset", f"must be one of {sorted(MBMF_PRESETS)}", name)
  return MBMF_PRESETS[name]
