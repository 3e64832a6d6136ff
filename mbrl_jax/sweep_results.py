"""What a sweep writes (sweep.py runs it): every run's metrics CSV and config under OUT/runs/, and
OUT/results/ (at most MAX_RESULT_FILES files): summary.md with every table, a figure per study, and
runs.tgz with the per-run CSVs and configs."""

from __future__ import annotations

import dataclasses
import io
import tarfile
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from mbrl_jax import rundir

if TYPE_CHECKING:
  from mbrl_jax.sweep import Plan, Study

MAX_RESULT_FILES = 8


def write_run_csvs(plan: Plan, out: Path, idx: Sequence[int], histories: Sequence[list]) -> None:
  from mbrl_jax import reporting

  for i, h in zip(idx, histories):
    run = plan.runs[i]
    d = out / "runs" / run.variant
    d.mkdir(parents=True, exist_ok=True)
    if not (d / "config.json").exists():
      rundir.write_text(d / "config.json", dataclasses.replace(run.config, seed=plan.seeds[0]).to_json() + "\n")
    reporting.write_metrics_csv(d / f"metrics_seed{run.seed}.csv", h)


def curve(histories: Sequence[list]) -> tuple:
  """Per iteration >= 1 reached by every run: (iterations, mean over runs of the mean return,
  min over runs of the mean return, max over runs of the mean return) - the seed band."""
  n = min(len(h) for h in histories)
  its = np.arange(1, n)
  per = np.array([[h[i]["return_mean"] for h in histories] for i in its]).reshape(len(its), len(histories))
  return its, per.mean(axis=1), per.min(axis=1), per.max(axis=1)


def _variant_histories(plan: Plan, histories: dict, variant: str) -> list:
  return [histories[i] for i, r in enumerate(plan.runs) if r.variant == variant and i in histories]


def summary(plan: Plan, histories: dict, command: str = "") -> str:
  """Every study's table (mean return per iteration, [min, max] over seeds) and a per-variant summary."""
  lines = ["# Sweep results", ""]
  if command:
    lines.append(f"- command: `{command}`")
  lines += [
    f"- seeds: {list(plan.seeds)}; {len(plan.runs)} runs in {len(plan.programs)} program(s)",
    "- cell: mean over seeds of each seed's mean episode return [min, max over seeds]",
    "",
  ]
  lines += [
    "## Runs",
    "",
    "| variant | seeds done | iterations | best-iteration mean | last-iteration mean | "
    "last [min, max] over seeds | wall s |",
    "| --- | --- | --- | --- | --- | --- | --- |",
  ]
  for variant in dict.fromkeys(r.variant for r in plan.runs):
    hs = _variant_histories(plan, histories, variant)
    done = [h for h in hs if len(h) > 1]
    if not done:
      lines.append(f"| {variant} | 0 | 0 | | | | |")
      continue
    n = min(len(h) for h in done) - 1
    best = np.mean([max(r["return_mean"] for r in h[1 : n + 1]) for h in done])
    last = [h[n]["return_mean"] for h in done]
    lines.append(
      f"| {variant} | {len(done)} | {n} | {best:.1f} | {np.mean(last):.1f} | [{min(last):.1f}, "
      f"{max(last):.1f}] | {max(h[n]['wall_s'] for h in done):.0f} |"
    )
  lines += [
    "",
    "## Programs",
    "",
    "Wall time per stage, the mean over iterations 2.. (iteration 1 also compiles "
    "where compile-ahead had not finished); all of a program's runs share these times.",
    "",
    "| program | runs | iterations | D_RAND s (compiles) | train s | MPC s | iteration s | wall s |",
    "| --- | --- | --- | --- | --- | --- | --- | --- |",
  ]
  for name, idx in plan.programs:
    h = histories.get(idx[0])
    if not h:
      lines.append(f"| {name} | {len(idx)} | 0 | | | | | |")
      continue
    later = h[2:] or h[1:]
    t = lambda k: np.mean([r[k] for r in later]) if later else float("nan")
    lines.append(
      f"| {name} | {len(idx)} | {len(h) - 1} | {h[0].get('time_random_s', float('nan')):.1f} | "
      f"{t('time_train_s'):.2f} | {t('time_mpc_s'):.2f} | {t('time_iteration_s'):.2f} | {h[-1]['wall_s']:.0f} |"
    )
  for study in plan.studies:
    lines += ["", f"## {study.name} ({study.field})", ""]
    results = {label: _variant_histories(plan, histories, v) for label, v in study.variants}
    results = {k: [h for h in v if len(h) > 1] for k, v in results.items()}
    labels = [k for k, v in results.items() if v]
    if not labels:
      lines.append("(no iteration finished yet)")
      continue
    curves = {label: curve(results[label]) for label in labels}
    n = max(len(c[0]) for c in curves.values())
    lines += ["| iteration | " + " | ".join(labels) + " |", "| --- |" + " --- |" * len(labels)]
    for i in range(n):
      cells = [
        f"{curves[l][1][i]:.1f} [{curves[l][2][i]:.0f}, {curves[l][3][i]:.0f}]" if i < len(curves[l][0]) else ""
        for l in labels
      ]
      lines.append(f"| {i + 1} | " + " | ".join(cells) + " |")
    lines.append("| best | " + " | ".join(f"{curves[l][1].max():.1f}" for l in labels) + " |")
    lines.append(
      "| random (D_RAND) | "
      + " | ".join(f"{np.mean([h[0]['return_mean'] for h in results[l]]):.1f}" for l in labels)
      + " |"
    )
  return "\n".join(lines) + "\n"


def plot_study(path: Path, plan: Plan, study: Study, histories: dict) -> bool:
  """The report's figure: mean return per iteration with the min-max band over seeds, per variant."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
  drawn = False
  for label, variant in study.variants:
    hs = [h for h in _variant_histories(plan, histories, variant) if len(h) > 1]
    if not hs:
      continue
    its, mean, low, high = curve(hs)
    (line,) = ax.plot(its, mean, "o-", label=f"{label} ({len(hs)} seeds)")
    ax.fill_between(its, low, high, color=line.get_color(), alpha=0.15)
    drawn = True
  ax.set_xlabel("iteration")
  ax.set_ylabel("episode return")
  ax.set_title(f"ablation: {study.name} (mean, min-max over seeds)")
  ax.grid(alpha=0.3)
  if drawn:
    ax.legend(loc="best", fontsize=8)
  fig.tight_layout()
  rundir.replace_with(path, lambda tmp: fig.savefig(tmp, format="png"))
  plt.close(fig)
  return drawn


def write_results(plan: Plan, out: Path, histories: dict, command: str = "") -> list:
  """results/: summary.md, one figure per study and runs.tgz (per-run CSVs, configs, sweep.json).

  At most MAX_RESULT_FILES files, each rewritten atomically; returns their paths."""
  res = out / "results"
  res.mkdir(parents=True, exist_ok=True)
  paths = [res / "summary.md"]
  rundir.write_text(paths[0], summary(plan, histories, command))
  for study in plan.studies[: MAX_RESULT_FILES - 2]:
    if len(study.variants) > 1 and plot_study(res / f"{study.name}.png", plan, study, histories):
      paths.append(res / f"{study.name}.png")
  buf = io.BytesIO()
  with tarfile.open(fileobj=buf, mode="w:gz") as tar:
    for f in sorted(
      [
        out / "sweep.json",
        *(out / "runs").rglob("*.csv"),
        *(out / "runs").rglob("config.json"),
        *(out / "programs").glob("*/config.json"),
      ]
    ):
      if f.is_file():
        tar.add(f, arcname=str(f.relative_to(out)))
  rundir.replace_with(res / "runs.tgz", lambda tmp: Path(tmp).write_bytes(buf.getvalue()))
  paths.append(res / "runs.tgz")
  return paths
