"""An MBPO sweep: variants of any config fields over seeds. The variants of the fields a program
takes as data (`MBPOConfig.packed_fields()`) pack with the seeds into one program; each combination
of the others (fields that shape the program: `sac.updates_per_step`, `rollout.rollouts_per_step`,
...) is a program of its own, run one after another.

Layout: config.json (the base config), programs.json (each program's fields), programs/I/ (a run directory of `run.train` each)
and summary.md (every run's last evaluation). The same call continues a cut sweep: finished
programs are read back, a cut one resumes from its last checkpoint.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Callable, Optional, Sequence

from mbrl_jax import configs, preflight, rundir
from mbrl_jax.configs import ConfigError, MBPOConfig
from mbrl_jax.mbpo import run
from mbrl_jax.mbpo.stages import PACKED


def plan_programs(config: MBPOConfig, vary: dict) -> list:
  """[{field: value}] of the fields in `vary` that shape the program, one per program (each
  value checked by its field)."""
  shaped = {f: v for f, v in vary.items() if f not in PACKED}
  for field, values in shaped.items():
    run.getattr_dotted(config, field)
    if not isinstance(values, (list, tuple)) or not values:
      raise ConfigError(field, "must list one or more values to vary over", values)
  programs = [dict(zip(shaped, values)) for values in itertools.product(*shaped.values())]
  for fields in programs:
    configs.replace(config, **fields)
  return programs


def has_programs(vary) -> bool:
  """Whether `vary` ({field: values}, or ["FIELD=V1,V2", ...]) varies a field that is not packed
  (`stages.PACKED`), so that its variants need programs of their own (`sweep`, not `run.train`)."""
  from mbrl_jax import sweep as sweep_lib

  fields = vary if isinstance(vary, dict) else sweep_lib.parse_vary(list(vary or []))
  return any(f not in PACKED for f in fields)


def sweep(
  config: MBPOConfig,
  out: "Path | str",
  *,
  seeds: Optional[Sequence[int]] = None,
  vary: Optional[dict] = None,
  progress_fn: Optional[Callable[[int, dict], None]] = None,
) -> list:
  """Runs (or continues: the same call) every variant of `vary` ({field: [values]}) over `seeds`.

  Returns:
    [run.Result] per program, in the order of programs.json. progress_fn(epoch, row) gets each
    program's rows with 'program' (its index) added.
  """
  if out is None:
    raise ConfigError("out", "needs the sweep's directory for programs of their own (the same call continues it)")
  vary = dict(vary or {})
  programs = plan_programs(config, vary)
  packed = {f: v for f, v in vary.items() if f in PACKED} or None
  out = preflight.check_out(out)
  plan, base = out / "programs.json", out / "config.json"
  if plan.is_file() and base.is_file():
    if json.loads(plan.read_text()) != programs or MBPOConfig.from_json(base.read_text()) != config:
      raise ConfigError("out", f"{out} holds another MBPO sweep; pick a new directory or repeat its own command")
  elif out.exists() and any(out.iterdir()):
    raise ConfigError("out", f"{out} is not empty; pick a new directory, or repeat the sweep's command in it")
  else:
    out.mkdir(parents=True, exist_ok=True)
    rundir.write_text(base, config.to_json())
    rundir.write_text(plan, json.dumps(programs))
  results = []
  for i, fields in enumerate(programs):
    sub = out / "programs" / str(i)
    tell = None if progress_fn is None else (lambda e, row, i=i: progress_fn(e, {**row, "program": i}))
    result = run.train(configs.replace(config, **fields), sub, seeds=seeds, vary=packed, resume=(sub / "runs.json").is_file(), progress_fn=tell)  # fmt: skip
    results.append(result)
  rundir.write_text(out / "summary.md", summary(programs, results))
  return results


def summary(programs: list, results: list) -> str:
  """Markdown: every run's last evaluation, by program."""
  lines = ["# MBPO sweep", "", "| program | fields | seed | real steps | return | episode length |", "| --- | --- | --- | --- | --- | --- |"]  # fmt: skip
  for i, (fields, result) in enumerate(zip(programs, results)):
    last = [r for r in result.history if r["epoch"] == result.history[-1]["epoch"]]
    for r in last:
      named = {**fields, **{k: v for k, v in result.runs[r["run"]].items() if k != "seed"}}
      text = ", ".join(f"{k}={v}" for k, v in named.items())
      lines.append(f"| {i} | {text} | {r['seed']} | {r['real_steps']} | {r['return_mean']:.1f} ± {r['return_std']:.1f} | {r['episode_length']:.0f} |")  # fmt: skip
  return "\n".join(lines) + "\n"
