"""Sweeps: lists of runs (variant x seed), packed into as few programs as their shapes allow.

A sweep is planned from a preset, studies (the reference report's ablations, `STUDIES`, or a field
varied with `vary`) and seeds. Runs whose configs differ only in `configs.PACKED_FIELDS` (seed, target,
aggregation, D_RL share, learning rate) share a program: they run as one `jit(vmap)` over a run
axis, sharded over the devices (runner.py). Variants that change shapes (K, H, episode length)
get a program each; the programs run back to back in one process, the next one compiling on
background threads while the current one runs.

Layout of a sweep directory OUT (sweep_results.py writes runs/ and results/):
  sweep.json                the plan (what makes "the same command" resume)
  programs/<name>/          one runner directory per program: checkpoints/, config.json
  runs/<variant>/           config.json and metrics_seed<S>.csv per run
  results/                  summary.md (every table), <study>.png (one figure per study) and
                            runs.tgz (the per-run CSVs and configs): at most 8 files
A sweep cut at any point continues with the same command: finished programs are read back from
their checkpoints, a cut one resumes from its newest intact checkpoint.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional, Sequence

from mbrl_jax import configs, rundir
from mbrl_jax.configs import MBRLConfig
from mbrl_jax.sweep_results import MAX_RESULT_FILES, curve, summary, write_results, write_run_csvs

logger = logging.getLogger(__name__)

# study -> (dotted field, values, label): the reference report's Sec. 4 ablations.
STUDIES = {
  "target": ("dynamics.predict_delta", (True, False), lambda v: "delta s'-s" if v else "next state s'"),
  "aggregation": ("data.aggregate", (True, False), lambda v: "with aggregation" if v else "without aggregation"),
  "episode_length": ("env.episode_length", (250, 500, 1000), lambda v: f"T={v}"),
  "horizon": ("planner.horizon", (1, 5, 10, 15), lambda v: f"H={v}"),
  "candidates": ("planner.num_candidates", (100, 300, 500, 1000), lambda v: f"K={v}"),
}


def study_fields(studies: Sequence[str]) -> list:
  """The fields that the named studies (or "all") vary; `plan_sweep` names an unknown study."""
  return [STUDIES[s][0] for s in (STUDIES if "all" in studies else studies) if s in STUDIES]


class Run(NamedTuple):
  variant: str  # directory name under runs/
  seed: int
  config: MBRLConfig


class Study(NamedTuple):
  name: str
  field: str
  variants: tuple  # ((label, variant directory), ...) in the order of the field's values


class Plan(NamedTuple):
  base: MBRLConfig
  seeds: tuple
  studies: tuple  # Study
  runs: tuple  # Run
  programs: tuple  # ((program name, (index into runs, ...)), ...)

  def to_json(self) -> str:
    return json.dumps(
      {
        "base": self.base.to_dict(),
        "seeds": list(self.seeds),
        "studies": [
          {"name": s.name, "field": s.field, "variants": [list(v) for v in s.variants]} for s in self.studies
        ],
        "runs": [{"variant": r.variant, "seed": r.seed, "config": r.config.to_dict()} for r in self.runs],
        "programs": [{"name": n, "runs": list(i)} for n, i in self.programs],
      },
      indent=1,
      sort_keys=True,
    )


def variant_name(config: MBRLConfig, base: MBRLConfig) -> str:
  """A directory name from the fields where `config` differs from `base` ('baseline' if none)."""
  a, b = configs.flat(config), configs.flat(base)
  diff = {k: v for k, v in a.items() if b.get(k) != v and k != "seed"}
  text = "_".join(f"{k.split('.')[-1]}-{v}" for k, v in sorted(diff.items())) or "baseline"
  return "".join(c if c.isalnum() or c in "-_." else "-" for c in text)


def parse_vary(items: Sequence[str]) -> dict:
  """["planner.horizon=5,10,15"] -> {"planner.horizon": (5, 10, 15)} (values as JSON or bare words)."""
  out = {}
  for item in items:
    field, sep, values = item.partition("=")
    if not sep or not field or not values:
      raise configs.ConfigError("vary", "must be FIELD=V1,V2,..., e.g. planner.horizon=5,10,15", item)
    parsed = [configs.parse_overrides([f"{field}={v}"])[field] for v in values.split(",")]
    if len(set(map(json.dumps, parsed))) != len(parsed):
      raise configs.ConfigError("vary", f"{field} lists a value twice", values)
    out[field] = tuple(parsed)
  return out


def plan_sweep(
  base: MBRLConfig, studies: Sequence[str] = (), seeds: Sequence[int] = (0,), vary: Optional[dict] = None
) -> Plan:
  """The runs of `studies` (names in STUDIES, or "all") and `vary` ({field: values}) over `seeds`.

  Each study holds the base's own value of its field (added where the study does not list it);
  a variant shared by studies (the base itself) runs once. Runs are grouped into programs by
  `configs.program_config`. Raises ConfigError naming a bad study ('studies'), seed list ('seeds') or field or value.
  """
  studies = list(STUDIES) if "all" in studies else list(studies)
  seeds = configs.check_seeds(seeds)
  wanted = [(s, *STUDIES[s]) if s in STUDIES else _unknown_study(s) for s in studies]
  for field, values in (vary or {}).items():
    if field == "seed":
      raise configs.ConfigError(
        "vary", "seed is no study field: every variant runs the seeds of --seeds (seeds=)", field
      )
    for v in values:  # an unknown field or a bad value: a ConfigError naming it, before anything runs
      configs.replace(base, **{field: v})
    wanted.append((field, field, values, lambda v, f=field: f"{f.split('.')[-1]}={v}"))
  if not wanted:
    wanted.append(("baseline", "seed", (), None))
  variants: dict = {}  # variant directory -> config (seed of the base)
  study_list = []
  for name, field, values, label in wanted:
    group, _, leaf = field.rpartition(".")
    own = getattr(getattr(base, group), leaf) if group else getattr(base, leaf)
    values = tuple(values) if own in values or field == "seed" else tuple(values) + (own,)
    entries = []
    for v in values:
      config = configs.replace(base, **{field: v})
      vname = variant_name(config, base)
      variants.setdefault(vname, config)
      text = label(v) + (" (preset)" if v == own and v not in STUDIES.get(name, ("", ()))[1] else "")
      entries.append((v, text, vname))
    if not entries:  # no study: the base alone
      variants.setdefault("baseline", base)
      entries = [(None, "preset", "baseline")]
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v, _, _ in entries):
      entries.sort(key=lambda e: e[0])
    study_list.append(Study(name, field, tuple((t, n) for _, t, n in entries)))
  runs = tuple(Run(vname, s, configs.replace(c, seed=s)) for vname, c in variants.items() for s in seeds)
  groups: dict = {}
  for i, r in enumerate(runs):
    groups.setdefault(configs.program_config(r.config), []).append(i)
  base_program = configs.program_config(base)
  programs = tuple((variant_name(p, base_program), tuple(idx)) for p, idx in groups.items())
  return Plan(base=base, seeds=seeds, studies=tuple(study_list), runs=runs, programs=programs)


def _unknown_study(name: str):
  raise configs.ConfigError("studies", f"unknown study (choose from {', '.join(STUDIES)}, all)", name)


class TimeUp(Exception):
  """The sweep's time limit passed; everything up to the last committed iteration is kept."""


class SweepProgress(NamedTuple):
  program: int  # 0-based index of the running program
  num_programs: int
  name: str
  inner: Any  # runner.Progress of the running program


def run_plan(
  plan: Plan,
  out: Path,
  *,
  time_limit: Optional[float] = None,
  devices: Optional[Sequence[Any]] = None,
  progress_fn: Optional[Callable[[SweepProgress], None]] = None,
  command: str = "",
) -> dict:
  """Runs (or continues) the plan's programs in `out`; returns {run index: metrics history}.
  `out/results` is written after every program and at a stop (`command` goes in its summary.md).

  `time_limit` (seconds): stop after the first iteration that ends past it, its checkpoint
  committed (raises TimeUp after writing the results so far). The same call continues the sweep.
  Inside an entered `interrupts.Watch`, a signal stops the sweep at the next safe point
  (interrupts.Interrupted), the results so far written; the same call continues it.
  """
  import jax

  from mbrl_jax import distributed, interrupts, layout, runner

  out = Path(out)
  check_plan_dir(plan, out)
  primary = distributed.is_primary()  # the one writer of the sweep's files
  out.mkdir(parents=True, exist_ok=True)
  if primary:
    rundir.write_text(out / "sweep.json", plan.to_json() + "\n")
  start = time.perf_counter()
  histories: dict = {}
  programs = [(name, idx, _program_configs(plan, out, name, idx)) for name, idx in plan.programs]
  ahead = None
  for p, (name, idx, runs) in enumerate(programs):
    pdir = out / "programs" / name
    resume = distributed.any_process((pdir / "checkpoints").is_dir())
    first = plan.runs[idx[0]].config
    logger.info(
      f"[program {p + 1}/{len(programs)}] {name}: {len(idx)} run(s) (variants "
      f"{', '.join(sorted({plan.runs[i].variant for i in idx}))}), K={first.planner.num_candidates} "
      f"H={first.planner.horizon} T={first.env.episode_length}" + (" - resuming" if resume else "")
    )
    if ahead is not None:
      interrupts.wait(ahead)
    if p + 1 < len(programs) and jax.process_count() == 1:  # the next program compiles while this one runs
      ahead = runner.compile_program_ahead(layout.make_program(programs[p + 1][2], devices))

    def progress(pr, p=p, name=name, idx=idx):
      for i, h in zip(idx, pr.histories):
        histories[i] = h
      if primary:
        write_run_csvs(plan, out, idx, pr.histories)
      if progress_fn is not None:
        progress_fn(SweepProgress(p, len(programs), name, pr))
      late = time_limit is not None and time.perf_counter() - start > time_limit
      if distributed.any_process(late) and pr.iteration < pr.total:  # every process stops at the same point
        raise TimeUp(f"time limit {time_limit:.0f} s passed after iteration {pr.iteration} of program {name}")

    try:
      result = runner.run(runs, pdir, resume=resume, progress_fn=progress, devices=devices)
    except (TimeUp, interrupts.Interrupted) as e:
      if ahead is not None and isinstance(e, TimeUp):  # a normal return: no compile left under the exit
        ahead.result()
      if primary:
        write_results(plan, out, histories, command)
      raise
    for i, h in zip(idx, result):
      histories[i] = h
    if primary:
      write_run_csvs(plan, out, idx, result)
      write_results(plan, out, histories, command)
  if primary:
    rundir.write_text(out / "finished", f"{len(plan.runs)} runs in {len(programs)} programs\n")
  return histories


def _program_configs(plan: Plan, out: Path, name: str, idx: Sequence[int]) -> list:
  """The configs of a program's runs, with the predict dtype that a started program recorded, else
  the one decided now ('auto' measures, so one process decides for all)."""
  from mbrl_jax import distributed, precision

  saved = out / "programs" / name / "config.json"
  runs = [plan.runs[i].config for i in idx]
  if saved.is_file():
    dtype = MBRLConfig.from_json(saved.read_text()).dynamics.predict_dtype
  else:
    dtype = precision.resolve(runs[0]).dynamics.predict_dtype
  dtype = distributed.from_primary(dtype, configs.PREDICT_DTYPES)
  return [configs.replace(c, **{"dynamics.predict_dtype": dtype}) for c in runs]


def _without_iterations(plan_json: dict) -> str:
  drop = lambda c: {k: v for k, v in c.items() if k != "iterations"}
  runs = [{**r, "config": drop(r["config"])} for r in plan_json["runs"]]
  return json.dumps({**plan_json, "base": drop(plan_json["base"]), "runs": runs}, sort_keys=True)


def check_plan_dir(plan: Plan, out: Path) -> None:
  """Refuses a directory that holds another sweep, or something that is not a sweep (ConfigError 'out')."""
  if out.exists() and not out.is_dir():
    raise configs.ConfigError("out", f"{out} is a file")
  saved = out / "sweep.json"
  if saved.is_file():
    held, wanted = json.loads(saved.read_text()), json.loads(plan.to_json())
    if held != wanted and _without_iterations(held) == _without_iterations(wanted):
      raise configs.ConfigError(
        "iterations",
        f"{out} holds this sweep with other iterations; a sweep's iterations cannot change (extend a single "
        "run with `run --resume --iterations N`), so give its own --iterations or pick another directory",
      )
    if held != wanted:
      raise configs.ConfigError(
        "out",
        f"{out} holds another sweep (its sweep.json differs); continue it with the command that started it, "
        "or pick another directory",
      )
  elif out.is_dir() and any(not p.name.startswith(rundir.LOCK_NAME) for p in out.iterdir()):
    raise configs.ConfigError("out", f"{out} is not empty and holds no sweep.json; pick another directory")


__all__ = [
  "STUDIES",
  "study_fields",
  "Plan",
  "Run",
  "Study",
  "TimeUp",
  "plan_sweep",
  "parse_vary",
  "run_plan",
  "write_results",
  "summary",
  "variant_name",
  "check_plan_dir",
  "curve",
  "MAX_RESULT_FILES",
]
