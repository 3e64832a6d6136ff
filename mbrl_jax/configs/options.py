"""The one table of the command line: each command of `python -m mbrl_jax`, its arguments, the
flags that set config fields (`Option`) and those that do not (`Arg`).

The command line builds its parser from `COMMANDS`; `read` turns what was typed into config fields,
which `configs.replace` checks; a ConfigError names a field, and `blame` names the option behind it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, NamedTuple, Sequence

from mbrl_jax.configs._validate import ConfigError
from mbrl_jax.configs.mbmf import MBMF_PRESETS, MBMF_STAGES
from mbrl_jax.configs.mbpo import MBPO_PRESETS
from mbrl_jax.configs.overrides import parse_overrides, parse_value
from mbrl_jax.configs.presets import PRESETS
from mbrl_jax.configs.schemas import MODEL_KINDS, PLANNER_NAMES, PREDICT_DTYPES, PROPAGATIONS


class Option(NamedTuple):
  """A flag that sets one config field. Its text becomes a value by `convert` (a function of the
  text), `choices` (a dict: words -> values; a tuple: the word) or else by `parse_value`; `const`
  makes it a flag without a value."""

  flag: str
  field: str
  help: str
  choices: Any = None
  const: Any = None
  convert: Any = None

  @property
  def dest(self) -> str:
    return self.flag.lstrip("-").replace("-", "_")

  def value(self, text: Any) -> Any:
    if self.const is not None:
      return text
    if self.convert is not None:
      return self.convert(text)
    return self.choices[text] if isinstance(self.choices, dict) else text if self.choices else parse_value(text)


O = Option


def absolute_path(text: str) -> str:
  """A path typed on the command line, made absolute against the working directory ('' stays, for
  the config to refuse)."""
  return str(Path(text).resolve()) if text else text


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
  O(
    "--labels-from",
    "distill.labels_from",
    "start distilling from OUT/labels/roundK.npz of an earlier one",
    convert=absolute_path,  # the config names the file, whichever directory the command ran in
  ),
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


class Arg(NamedTuple):
  """An argument that sets no config field: argparse's `names` and keywords (`kw`). A help text may
  name {envs} and {studies}, which the parser fills from the registries above the configs."""

  names: tuple
  kw: dict

  @property
  def dest(self) -> str:
    return self.kw.get("dest") or self.names[0].lstrip("-").replace("-", "_")

  @property
  def shown(self) -> str:
    """How a message names it: the flag, or a positional argument's metavar."""
    return self.kw.get("metavar", self.names[0]) if not self.names[0].startswith("-") else self.names[0]


def A(*names: str, **kw: Any) -> Arg:
  return Arg(names, kw)


def _set(example: str) -> Arg:
  return A("--set", nargs="+", default=[], metavar="FIELD=VALUE", help=f"{example} (after the options)")


def _presets(presets, default) -> Arg:
  return A("--preset", default=default, help=f"one of {', '.join(presets)} (default {default or 'mbpo-cpu'})")


_ENV, _STAGES = "environment: one of {envs}", ", ".join(MBMF_STAGES)
_MODULE = A("--env-module", action="append", default=[], metavar="MODULE", help="a module whose import registers envs (repeatable; also MBRL_JAX_ENV_MODULES=M1,M2)")  # fmt: skip
_OUT = A("--out", help="run directory (default runs/ENV-PRESET-sSEED-TIME)")
_RESUME = A("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
_VARY = "a study of a field: planner.horizon=5,10"
# command -> (its help, its arguments in order); `python -m mbrl_jax COMMAND --help` shows them.
COMMANDS = {
  "run": ("run Algorithm 1 (model-based RL with MPC) on an environment", (
    A("env", help=_ENV), _MODULE, _presets(PRESETS, "cpu"), _OUT, _RESUME,
    *RUN_OPTIONS, _set("any config field, e.g. planner.iterations=3"),
    A("--no-render", action="store_true", help="skip the video of the last iteration"),
    A("--tensorboard", action="store_true", help="also write TensorBoard event files to OUT/tensorboard"),
  )),
  "sweep": ("variants x seeds packed into programs over the devices; the same command resumes", (
    A("env", nargs="?", default="halfcheetah", help=_ENV), _MODULE, _presets(PRESETS, "cpu"),
    A("--out", required=True, help="sweep directory (the same command continues it)"),
    A("--studies", nargs="+", default=[], metavar="STUDY", help="{studies} or all"),
    A("--vary", nargs="+", default=[], metavar="FIELD=V1,V2", help=_VARY),
    A("--seeds", type=int, nargs="+", default=[0], help="seeds of every variant"),
    A("--time-limit", type=float, metavar="SECONDS", help="stop (committed) past this wall time"),
    A("--devices", type=int, metavar="N", help="shard over the first N devices (default all)"),
    *SWEEP_OPTIONS, _set("config fields for every run"),
    A("--distributed", action="store_true", help="one process of several (jax.distributed; docs/SWEEPS.md)"),
    A("--coordinator", metavar="HOST:PORT", help="with --distributed: process 0's address"),
    A("--num-processes", type=int, metavar="N", help="with --distributed: processes in the job"),
    A("--process-id", type=int, metavar="I", help="with --distributed: this process, 0..N-1"),
  )),
  "mbmf": ("distil a run's MPC expert, fine-tune it with PPO (MB-MF), and PPO from scratch", (
    A("run_dir", help="a run directory of `run` (config.json and checkpoints/), or an MB-MF one to go on from its recorded expert"),  # fmt: skip
    _presets(MBMF_PRESETS, "cpu"),
    A("--stages", nargs="+", default=list(MBMF_STAGES), metavar="STAGE", help=f"of {_STAGES}"),
    A("--out", help="output directory (default RUN_DIR/mbmf; an MB-MF RUN_DIR itself)"),
    A("--run-index", type=int, help="which run of a sweep program is the expert (default 0)"),
    *MBMF_OPTIONS, _set("any MB-MF config field, e.g. critic.rounds=0"),
  )),
  "mbpo": ("MBPO: SAC on short model rollouts branched from real states", (
    A("env", nargs="?", help=_ENV + " (with --resume: the run's)"), _MODULE, _presets(MBPO_PRESETS, None), _OUT, _RESUME,
    A("--seeds", type=int, nargs="+", help="seeds packed into one program (default: --seed)"),
    A("--vary", nargs="+", default=[], metavar="FIELD=V1,V2", help="variants: sac.real_ratio=0.05,0.2 (packed with the seeds) or of fields that shape the program (a program each)"),  # fmt: skip
    *MBPO_OPTIONS, _set("any MBPO config field, e.g. rollout.schedule=[20,100,1,15]"),
  )),
  "evaluate": ("a run's agent in Gymnasium's own MuJoCo task of its body", (
    A("run_dir", help="a run directory (run, mbpo; with --policy STAGE its mbmf/)"),
    A("--gymnasium", action="store_true", required=True, help="in Gymnasium's task (HalfCheetah-v5, ...)"),
    A("--policy", default="auto", help=f"auto (MBPO's policy, else MPC), mpc, mbpo or {_STAGES}"),
    A("--episodes", type=int, default=10, help="episodes (Gymnasium reset seeds SEED, SEED + 1, ...)"),
    A("--seed", type=int, default=0),
    A("--run-index", type=int, default=0, help="which packed run (seed) of the directory"),
  )),
  "mbmf-compare": ("(also `mbmf compare`) MF's real steps to each MB-MF return, over seeds", (
    A("dirs", nargs="+", metavar="MBMF_DIR", help="MB-MF directories (metrics.csv), one per seed"),
    A("--mf", nargs="+", metavar="DIR", help="MF's curve from these MB-MF directories' mf stages, not DIRS'"),
    A("--plot", metavar="PNG", help="also draw MB, MB-MF and MF against real steps (mean and band over seeds)"),
  )),
  "render": ("an MP4 and a GIF of a run's MPC episode or an MB-MF policy", (
    A("run_dir", help="a run directory (with config.json and checkpoints/)"),
    A("--iteration", type=int, help="which iteration's episode (default: the last)"),
    A("--policy", default="mpc", choices=("mpc",) + MBMF_STAGES, help="mpc or an MB-MF stage"),
    A("--steps", type=int, help="render only the first STEPS control steps"),
    A("--width", type=int, default=320),
    A("--height", type=int, default=240),
  )),
}  # fmt: skip
# The argument behind each name that the library gives a ConfigError but that is no config field.
# Left out: `seed` (evaluate's --seed) and `env` (the positional env sets `env.name`), which are
# also a config field and a group of fields that --set may give.
_FIELDS = ("set", "seed", "env")
ARGUMENTS = {
  **{a.dest: a.shown for _, args in COMMANDS.values() for a in args if isinstance(a, Arg) and a.dest not in _FIELDS},
  "env.name": "env",
  "env.module": "--env-module",
  "plan": "--distributed",
  "override": "--set",
}
_WHOLE = ("--set", "--vary", "--studies")  # options of many fields: a message keeps the field


def read(values: Mapping[str, Any], options: Sequence[Option], sets: Sequence[str] = ()) -> tuple:
  """What was typed as config fields: ({field: value}, {field: the option that gave it}), from the
  options' values (`values`: dest -> text, None where not typed) and --set's FIELD=VALUE strings."""
  typed = [(o, values[o.dest]) for o in options if values.get(o.dest) is not None]
  try:
    fields = parse_overrides(sets)
  except ConfigError as e:
    raise ConfigError("override", str(e)) from None
  given = {**{o.field: o.flag for o, _ in typed}, **{f: "--set" for f in fields}}
  return {**{o.field: o.value(v) for o, v in typed}, **fields}, given


def blame(e: ConfigError, given: Mapping[str, str], base: str, names: Mapping[str, str] = ARGUMENTS) -> str:
  """A ConfigError as one line naming the option behind it: the option typed for its field (`given`:
  field -> option), else its argument (`names`), else the options that the rule involves, else the
  preset (`base`) that the other fields came from. A size error (`e.fields`) names its first typed field."""
  if hasattr(e, "fields"):
    return f"argument {next((given[f] for f in e.fields if f in given), base)}: {e.message}"
  if e.field in given and given[e.field] not in _WHOLE:
    return f"argument {given[e.field]}: {e.message}{e.got}"
  if e.field in names:
    return f"argument {names[e.field]}: {e.message}{e.got}"
  near = {given[f] for f in given if f == e.field or e.field.startswith(f + ".") or f.startswith(e.field + ".")}
  flags = sorted(near or set(given.values()))
  if len(flags) == 1:
    return f"argument {flags[0]}: {e}"
  return f"argument {base}{' with ' + ', '.join(flags) if flags else ''}: {e}"
