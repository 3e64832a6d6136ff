"""What a run leaves for people: metrics.csv, reward.png, progress lines and the closing summary."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Sequence

from mbrl_jax import rundir


def write_metrics_csv(path: Path, history: Sequence[dict]) -> None:
  """One row per iteration (iteration 0 = the random-action episodes of D_RAND)."""
  columns: list = []
  for row in history:
    columns += [k for k in row if k not in columns]

  def write(tmp):
    with open(tmp, "w", newline="") as f:
      writer = csv.DictWriter(f, fieldnames=columns, restval="")
      writer.writeheader()
      for row in history:
        writer.writerow({k: _fmt(v) for k, v in row.items()})

  rundir.replace_with(Path(path), write)  # a reader never sees a half-written file


def return_columns(returns) -> dict:
  """An evaluation's return columns (mean, std, min, max, quartiles, episodes) from E episodes'
  returns [E]. The quartiles show what the mean hides: an MPC expert's returns can be a wide or
  two-humped spread (falls and fast runs) where its clone's are narrow."""
  import numpy as np

  returns = np.asarray(returns, dtype=np.float64)
  q25, median, q75 = np.quantile(returns, (0.25, 0.5, 0.75))
  return {
    "return_mean": float(returns.mean()),
    "return_std": float(returns.std()),
    "return_min": float(returns.min()),
    "return_max": float(returns.max()),
    "return_q25": float(q25),
    "return_median": float(median),
    "return_q75": float(q75),
    "eval_episodes": int(returns.size),
  }


def read_metrics_csv(path: Path) -> list:
  with open(path, newline="") as f:
    return [{k: _parse(v) for k, v in row.items()} for row in csv.DictReader(f)]


def count(n: int, noun: str) -> str:
  """'1 run', '3 runs': a count in a log line."""
  return f"{n} {noun}{'' if n == 1 else 's'}"


def _fmt(v):
  return f"{v:.6g}" if isinstance(v, float) else v


def _parse(v: str):
  if v == "":
    return float("nan")
  for kind in (int, float):
    try:
      return kind(v)
    except ValueError:
      pass
  return v  # a text column (MB-MF's stage)


def plot_rewards(path: Path, history: Sequence[dict], title: str) -> None:
  """Per-iteration mean MPC return with a min-max band over the episode batch (the report's figures);
  iteration 0, the random-action data, is drawn as a dashed baseline."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  rows = [r for r in history if r["iteration"] > 0]
  fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
  if rows:
    its = [r["iteration"] for r in rows]
    ax.plot(its, [r["return_mean"] for r in rows], "o-", color="tab:blue", label="MPC return (mean)")
    ax.fill_between(
      its,
      [r["return_min"] for r in rows],
      [r["return_max"] for r in rows],
      color="tab:blue",
      alpha=0.25,
      label="min-max over episodes",
    )
  if history and history[0]["iteration"] == 0:
    ax.axhline(history[0]["return_mean"], color="gray", ls="--", label="random actions (D_RAND)")
  _finish(fig, ax, path, "iteration", title)


def _finish(fig, ax, path: Path, xlabel: str, title: str) -> None:
  import matplotlib.pyplot as plt

  ax.set_xlabel(xlabel)
  ax.set_ylabel("episode return")
  ax.set_title(title)
  ax.grid(alpha=0.3)
  ax.legend(loc="best", fontsize=8)
  fig.tight_layout()
  try:  # the temporary name hides the format: name it
    rundir.replace_with(Path(path), lambda tmp: fig.savefig(tmp, format=Path(path).suffix.lstrip(".") or "png"))
  finally:
    plt.close(fig)


def _duration(seconds: float) -> str:
  if not math.isfinite(seconds):
    return "?"
  seconds = int(round(seconds))
  return f"{seconds // 60}m{seconds % 60:02d}s" if seconds >= 60 else f"{seconds}s"


def progress_line(iteration: int, total: int, r: dict, eta_s: float) -> str:
  """The line printed after an iteration (0 = D_RAND) of `total`, from its metrics row."""
  if iteration == 0:
    return (
      f"[iter 0/{total}] D_RAND: {r['d_rand_size']} transitions, random return {r['return_mean']:.1f} "
      f"({_duration(r.get('time_random_s', 0.0))}, includes compilation)"
    )
  width = 20
  filled = int(width * iteration / total)
  bar = "#" * filled + "." * (width - filled)
  return (
    f"[{bar}] iter {iteration}/{total}  return {r['return_mean']:8.1f} "
    f"[{r['return_min']:.1f}, {r['return_max']:.1f}]  loss train {r['train_loss']:.4f} val {r['val_loss']:.4f}  "
    f"train {_duration(r['time_train_s'])} mpc {_duration(r['time_mpc_s'])}  ETA {_duration(eta_s)}"
  )


def sweep_progress_line(iteration: int, row: dict) -> str:
  """'[program 2/9 horizon-5] <progress_line>' from a row of `api.run_sweep`'s progress_fn."""
  k, n = row["program_index"], row["num_programs"]
  return (
    f"[program {k + 1}/{n} {row['program']}] "
    + progress_line(iteration, row["iterations"], row, row["eta_s"])
    + (f"; {n - k - 1} program(s) after this" if k + 1 < n else "")
  )


def summary_table(history: Sequence[dict], horizons: Sequence[int]) -> str:
  """A fixed-width table of every iteration: returns, model losses, prediction error, stage times."""
  err_cols = [f"pred_err_h{h}" for h in horizons]
  header = (
    ["iter", "ret_mean", "ret_min", "ret_max", "train_loss", "val_loss"]
    + [f"err@{h}" for h in horizons]
    + ["t_train", "t_mpc", "t_iter"]
  )
  lines = ["  ".join(f"{h:>10}" for h in header)]
  for r in history:
    it = r["iteration"]
    cells = [f"{'rand' if it == 0 else it:>10}"]
    cells += [f"{r[k]:>10.1f}" for k in ("return_mean", "return_min", "return_max")]
    cells += [f"{r[k]:>10.4f}" if it > 0 else f"{'-':>10}" for k in ["train_loss", "val_loss"] + err_cols]
    if it == 0:
      cells += [f"{'-':>10}", f"{'-':>10}", f"{r.get('time_random_s', 0.0):>9.1f}s"]
    else:
      cells += [f"{r[k]:>9.1f}s" for k in ("time_train_s", "time_mpc_s", "time_iteration_s")]
    lines.append("  ".join(cells))
  return "\n".join(lines)


def plot_mbmf(path: Path, rows: Sequence[dict], title: str) -> None:
  """Return against real env steps: the MB iterations, the distilled policy, PPO from it (MB-MF,
  shifted by the MB stage's steps as in the paper's figures) and PPO from scratch (MF); bars span
  each evaluation's episodes (min to max)."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, ax = plt.subplots(figsize=(6.5, 4), dpi=100)
  styles = {
    "mb": ("o-", "tab:blue", "MB (MPC, per iteration)"),
    "expert": ("*", "tab:green", "MPC expert on the evaluator's episodes"),
    "distill": ("s", "tab:purple", "distilled policy"),
    "ppo": (".-", "tab:red", "MB-MF (PPO from the distilled policy)"),
    "mf": (".-", "tab:gray", "MF (PPO from scratch)"),
  }
  for stage, (fmt, color, label) in styles.items():
    part = [r for r in rows if r["stage"] == stage and not (stage == "mb" and r["iteration"] == 0)]
    if part:
      x, y = [r["env_steps"] for r in part], [r["return_mean"] for r in part]
      # The episodes' min-max spread of each evaluation (every stage's rows carry it).
      low = [r["return_mean"] - r.get("return_min", r["return_mean"]) for r in part]
      high = [r.get("return_max", r["return_mean"]) - r["return_mean"] for r in part]
      episodes = part[-1].get("eval_episodes")
      label += f", {episodes} episodes" if stage != "mb" and episodes else ""
      ax.errorbar(x, y, yerr=[low, high], fmt=fmt, color=color, label=label, capsize=2, elinewidth=0.8)
  ax.set_xscale("symlog", linthresh=1e4)
  _finish(fig, ax, path, "real env steps", title)


def plot_mbmf_seeds(path: Path, rows_by_seed: dict, title: str) -> None:
  """MB, MB-MF and MF against real env steps (log x past 10 k): the mean over seeds with the min-max band.
  ValueError where the seeds that have a stage have other numbers of its evaluations (seeds
  without it are left out of its curve: MF's own directories hold no MB or PPO rows)."""
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  import numpy as np

  fig, ax = plt.subplots(figsize=(6.5, 4), dpi=100)
  styles = {
    "mb": ("o-", "tab:blue", "MB (MPC)"),
    "ppo": (".-", "tab:red", "MB-MF (PPO from the distilled policy)"),
    "mf": (".-", "tab:gray", "MF (PPO from scratch)"),
  }
  for stage, (fmt, color, label) in styles.items():
    parts = [
      [r for r in rows if r["stage"] == stage and not (stage == "mb" and r["iteration"] == 0)]
      for rows in rows_by_seed.values()
    ]
    parts = [p for p in parts if p]
    if not parts:
      continue
    if len({len(p) for p in parts}) != 1:  # a band over the fewest evaluations would hide the rest
      raise ValueError(f"the seeds' {stage} evaluations are {[len(p) for p in parts]}: the curve is by evaluation")
    n = len(parts[0])
    steps = np.array([p[i]["env_steps"] for p in parts for i in range(n)]).reshape(len(parts), n).mean(axis=0)
    ret = np.array([[p[i]["return_mean"] for i in range(n)] for p in parts])
    # several MB-MF seeds may share one expert: its curve is then one run, not N seeds
    runs = len({tuple((r["env_steps"], r["return_mean"]) for r in p) for p in parts})
    ax.plot(steps, ret.mean(axis=0), fmt, color=color, label=f"{label}, {count(runs, 'seed')}")
    ax.fill_between(steps, ret.min(axis=0), ret.max(axis=0), color=color, alpha=0.15)
  ax.set_xscale("symlog", linthresh=1e4)  # MF's first evaluation is at 0 steps
  _finish(fig, ax, path, "real env steps", title)


def mbmf_summary(rows: Sequence[dict]) -> str:
  """Per MB-MF stage, its last and best return (what `mbmf` prints at its end)."""
  lines = []
  for stage in ("mb", "expert", "distill", "ppo", "mf"):
    part = [r for r in rows if r["stage"] == stage and "return_mean" in r]
    if part:
      best = max(part, key=lambda r: r["return_mean"])
      lines.append(
        f"  {stage:8s} last return {part[-1]['return_mean']:8.1f} at {part[-1]['env_steps']:>10d} env steps; "
        f"best {best['return_mean']:8.1f}"
      )
  return "\n".join(lines)
