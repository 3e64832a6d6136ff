"""MB-MF against MF from the stages' metrics rows: per seed (`compare`) and on the seed-mean curves
(`compare_curves`, what `python -m mbrl_jax mbmf compare` prints): the real env steps MF needs to
reach MB-MF's returns, and MB-MF's fraction of MF's steps to MF's final return."""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np


def first_reach(rows: list, stage: str, target: float) -> Optional[int]:
  """Real env steps of the first `stage` row whose return reaches `target` (None if none does)."""
  for r in rows:
    if r["stage"] == stage and r["return_mean"] >= target:
      return int(r["env_steps"])
  return None


def compare(rows_by_seed: dict) -> dict:
  """MB-MF against MF per seed, from each seed's `run_mbmf` rows.

  Returns {seed: {...}} with: mb_best (the MPC expert's best iteration), mbmf_start (MB-MF's return
  at its first PPO evaluation) and its real steps, mbmf_final, mf_final, mf_steps_to_start (real steps
  MF needed to reach mbmf_start; None if it never did) and ratio = mf_steps_to_start /
  mbmf_start_steps (Nagabandi et al.: 3-5x), or ratio_at_least = MF's last steps / mbmf_start_steps
  when MF never reached it."""
  out = {}
  for seed, rows in rows_by_seed.items():
    ppo = [r for r in rows if r["stage"] == "ppo"]
    mf = [r for r in rows if r["stage"] == "mf"]
    mb = [r for r in rows if r["stage"] == "mb" and r["iteration"] > 0]
    if not ppo or not mf:
      continue
    start = ppo[0]
    reach = first_reach(rows, "mf", start["return_mean"])
    entry = {
      "mb_best": max((r["return_mean"] for r in mb), default=float("nan")),
      "mbmf_start": start["return_mean"],
      "mbmf_start_steps": int(start["env_steps"]),
      "mbmf_final": ppo[-1]["return_mean"],
      "mbmf_best": max(r["return_mean"] for r in ppo),
      "mf_final": mf[-1]["return_mean"],
      "mf_best": max(r["return_mean"] for r in mf),
      "mf_steps_to_start": reach,
    }
    if reach is not None:
      entry["ratio"] = reach / max(start["env_steps"], 1)
    else:
      entry["ratio_at_least"] = int(mf[-1]["env_steps"]) / max(start["env_steps"], 1)
    out[seed] = entry
  return out


def _steps_to_reach(steps, returns, target: float) -> Optional[float]:
  """Real steps at which a curve first reaches `target`, linear between its evaluations (None if never)."""
  for j, r in enumerate(returns):
    if r >= target:
      if j == 0:
        return float(steps[0])
      frac = (target - returns[j - 1]) / (r - returns[j - 1])
      return float(steps[j - 1] + frac * (steps[j] - steps[j - 1]))
  return None


def mean_curve(rows_by_seed: dict, stage: str):
  """(real steps [N], mean return [N], min [N], max [N]) over seeds of one stage's evaluations, by
  evaluation index (the seeds share the PPO budget). ValueError where the seeds have other numbers
  of evaluations (another budget, or a stage cut short): a mean over the fewest would hide it."""
  parts = [[r for r in rows if r["stage"] == stage] for rows in rows_by_seed.values()]
  counts = {seed: len(p) for seed, p in zip(rows_by_seed, parts)}
  if len(set(counts.values())) != 1 or not min(counts.values()):
    raise ValueError(f"the seeds' {stage} evaluations by seed are {counts}: the mean is taken by evaluation")
  n = len(parts[0])
  steps = np.array([[p[i]["env_steps"] for i in range(n)] for p in parts], dtype=float)
  ret = np.array([[p[i]["return_mean"] for i in range(n)] for p in parts], dtype=float)
  return steps.mean(axis=0), ret.mean(axis=0), ret.min(axis=0), ret.max(axis=0)


def compare_curves(rows_by_seed: dict, mf_rows_by_seed: Optional[dict] = None) -> dict:
  """The seed-mean MB-MF curve against the seed-mean MF curve (`run_mbmf` rows per seed; MF's from
  `mf_rows_by_seed` where given, e.g. one MF baseline for MB-MF runs of several experts).

  Returns {"seeds", "mf_seeds" (how many of each), "mf_apart" (MF from `mf_rows_by_seed`),
  "points": [{env_steps, mbmf_return, mf_steps_to_reach, ratio}], "mf_final", "mf_final_steps",
  "mbmf_steps_to_mf_final", "fraction_of_mf_steps", "clone", "lowest_after_clone"}:
  for each MB-MF evaluation, the real steps the MF curve needed to reach its return (linear between
  MF's evaluations; None if it never did) and their ratio to MB-MF's own; then the real steps MB-MF
  needed to reach MF's final return, as a fraction of MF's (Nagabandi et al.: a third to a fifth),
  and the lowest MB-MF return after its first evaluation (the clone's) against the clone's."""
  mf_rows = rows_by_seed if mf_rows_by_seed is None else mf_rows_by_seed
  ms, mr, _, _ = mean_curve(rows_by_seed, "ppo")
  fs, fr, _, _ = mean_curve(mf_rows, "mf")
  points = []
  for s, r in zip(ms, mr):
    reach = _steps_to_reach(fs, fr, r)
    points.append(
      {"env_steps": int(s), "mbmf_return": float(r), "mf_steps_to_reach": reach, "ratio": reach / s if reach else None}
    )
  to_final = _steps_to_reach(ms, mr, fr[-1])
  return {
    "seeds": len(rows_by_seed),
    "mf_seeds": len(mf_rows),
    "mf_apart": mf_rows_by_seed is not None,
    "points": points,
    "mf_final": float(fr[-1]),
    "mf_final_steps": int(fs[-1]),
    "mbmf_steps_to_mf_final": to_final,
    "fraction_of_mf_steps": to_final / fs[-1] if to_final is not None else None,
    "clone": float(mr[0]),
    "lowest_after_clone": float(mr[1:].min()) if len(mr) > 1 else float(mr[0]),
  }


def format_comparison(c: dict) -> str:
  """`compare_curves` as the text `mbmf compare` prints (a Markdown table and three lines)."""
  mf_seeds = f" (MF's over {c['mf_seeds']} other directories)" if c.get("mf_apart") else ""
  lines = [
    f"MB-MF against MF, the mean over {c['seeds']} seed(s){mf_seeds}, real env steps (MB-MF's include the MB stage's):",
    "",
    "| MB-MF real steps | MB-MF return | MF's real steps to reach it | ratio |",
    "| --- | --- | --- | --- |",
  ]
  for p in c["points"]:
    reach = f"{p['mf_steps_to_reach']:.0f}" if p["mf_steps_to_reach"] is not None else "not reached"
    ratio = f"{p['ratio']:.2f}" if p["ratio"] is not None else "-"
    lines.append(f"| {p['env_steps']} | {p['mbmf_return']:.1f} | {reach} | {ratio} |")
  lines.append("")
  if c["mbmf_steps_to_mf_final"] is None:
    lines.append(f"MB-MF never reached MF's final return {c['mf_final']:.1f} ({c['mf_final_steps']} real steps).")
  else:
    lines.append(
      f"MB-MF reached MF's final return {c['mf_final']:.1f} after {c['mbmf_steps_to_mf_final']:.0f} real steps, "
      f"{c['fraction_of_mf_steps']:.2f} of MF's {c['mf_final_steps']} (target: at most 1/3)."
    )
  lowest = c["lowest_after_clone"] / c["clone"] if c["clone"] > 0 else float("nan")
  lines.append(
    f"Lowest MB-MF return after its first evaluation: {c['lowest_after_clone']:.1f}, {lowest:.2f} of the "
    f"clone's {c['clone']:.1f} (target: at least 0.80)."
  )
  return "\n".join(lines)


def compare_dirs(dirs: Sequence, mf_dirs: Optional[Sequence] = None, plot: Optional[Path] = None) -> dict:
  """`compare_curves` of MB-MF output directories, one per seed, against MF's stages in them or in
  `mf_dirs` (one per MF seed); `plot`: a PNG of the curves (mean and band). ConfigError('dirs',
  'mf' or 'plot') naming a directory given twice, without metrics.csv, without the stage it is read
  for, with MF evaluated at other steps than the others or with another number of PPO evaluations
  (another budget or evaluation count: the mean is taken by evaluation), with another number of
  MB iterations where there is a plot (its MB curve is by iteration; the comparison reads no MB
  row), or a plot whose directory does not exist."""
  from mbrl_jax import configs, reporting

  if plot is not None and not Path(plot).parent.is_dir():
    raise configs.ConfigError("plot", f"{Path(plot).parent} is not a directory", str(plot))
  if mf_dirs is not None and not mf_dirs:
    raise configs.ConfigError("mf", "give at least one directory (None: MF's stages of the MB-MF directories)")
  mbmf_rows = _read_dirs(dirs, ("ppo",) if mf_dirs else ("ppo", "mf"), "dirs")
  mf_rows = _read_dirs(mf_dirs, ("mf",), "mf") if mf_dirs else None
  grids = {d: [r["env_steps"] for r in rows if r["stage"] == "mf"] for d, rows in (mf_rows or mbmf_rows).items()}
  first = next(iter(grids))
  for d, grid in grids.items():
    if grid != grids[first]:
      field = "dirs" if mf_rows is None else "mf"
      raise configs.ConfigError(field, f"{d} evaluates MF at {grid}, {first} at {grids[first]} (real steps)")
  # MB-MF's real steps differ by seed (the MB and DAgger steps before PPO), its evaluations' number
  # not; the plot's MB curve (its iterations after D_RAND) is by iteration too
  checks = [("PPO evaluations", lambda r: r["stage"] == "ppo")]
  if plot is not None:
    checks.append(("MB iterations", lambda r: r["stage"] == "mb" and r["iteration"] != 0))
  for name, counted in checks:
    counts = {d: sum(map(counted, rows)) for d, rows in mbmf_rows.items()}
    first = next(iter(counts))
    for d, n in counts.items():
      if n != counts[first]:
        raise configs.ConfigError("dirs", f"{d} has {n} {name}, {first} {counts[first]}")
  if plot is not None:
    curves = mbmf_rows
    if mf_rows is not None:  # each stage from its own directories
      curves = {("mbmf", d): [r for r in rows if r["stage"] != "mf"] for d, rows in mbmf_rows.items()}
      curves.update({("mf", d): [r for r in rows if r["stage"] == "mf"] for d, rows in mf_rows.items()})
    reporting.plot_mbmf_seeds(Path(plot), curves, "MB, MB-MF and MF")
  return compare_curves(mbmf_rows, mf_rows)


def _read_dirs(dirs: Sequence, stages: tuple, field: str) -> dict:
  """{directory: its metrics.csv rows}, each with every one of `stages` (ConfigError(field) else)."""
  from mbrl_jax import configs, reporting

  rows_by_dir = {}
  for d in map(Path, dirs):
    if str(d) in rows_by_dir:
      raise configs.ConfigError(field, f"{d} is given twice (one directory per seed)")
    if not (d / "metrics.csv").is_file():
      raise configs.ConfigError(field, f"{d} holds no metrics.csv (an output directory of `mbmf`)")
    rows = reporting.read_metrics_csv(d / "metrics.csv")
    for stage in stages:
      if not any(r["stage"] == stage for r in rows):
        raise configs.ConfigError(field, f"{d} has no {stage} evaluations (run its stage {stage} first)")
    rows_by_dir[str(d)] = rows
  return rows_by_dir
