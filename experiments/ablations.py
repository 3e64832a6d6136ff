"""The reference report's ablations (its Sec. 4): variants of one preset, each a `run_seeds` run.

    python experiments/ablations.py --preset cpu --studies target aggregation horizon --out runs/ablations
    python experiments/ablations.py --preset paper --studies all --seeds 0 1 2 --out runs/ablations-paper

Studies: target (delta s'-s vs next state s', Fig 4.1), aggregation (with vs without, Fig 4.2),
episode_length (Fig 4.3), horizon (H, Fig 4.4), candidates (K). Each study includes the preset's
own value; that run is made once and shared between studies. Writes OUT/runs/<variant>/ (checkpoints, config, per-seed
metrics CSVs), and per study OUT/<study>.md (mean return per iteration of each variant, [min, max]
over all its episodes and seeds) and OUT/<study>.png (the report's figure: mean with a min–max band
per variant). A variant whose directory already holds a run is resumed, or reused when complete,
so an interrupted sweep continues where it stopped.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


from mbrl_jax import configs, reporting, runner
from mbrl_jax.cli import ScriptParser, check_memory, setup_jax

# study -> {variant label: dotted overrides}; values from the reference report where it gives them.
STUDIES = {
    "target": {"delta s'-s": {"dynamics.predict_delta": True}, "next state s'": {"dynamics.predict_delta": False}},
    "aggregation": {"with aggregation": {"data.aggregate": True}, "without aggregation": {"data.aggregate": False}},
    "episode_length": {f"T={t}": {"env.episode_length": t} for t in (250, 500, 1000)},
    "horizon": {f"H={h}": {"planner.horizon": h} for h in (1, 5, 15)},
    "candidates": {f"K={k}": {"planner.num_candidates": k} for k in (100, 300, 1000)},
}


def variant_dir(config: configs.MBRLConfig, base: configs.MBRLConfig) -> str:
  """A directory name from the fields where `config` differs from the preset ('baseline' if none)."""
  flat = lambda c: {f"{g}.{k}": v for g, sub in c.to_dict().items() if isinstance(sub, dict) for k, v in sub.items()}
  diff = {k: v for k, v in flat(config).items() if flat(base).get(k) != v}
  top = {k: v for k, v in config.to_dict().items() if not isinstance(v, dict) and base.to_dict()[k] != v}
  diff.update(top)
  return "_".join(f"{k.split('.')[-1]}-{v}" for k, v in sorted(diff.items())) or "baseline"


def with_preset(base: configs.MBRLConfig, variants: dict, overrides: dict) -> dict:
  """The study's variants, with the preset itself added (sorted in by value) when none equals it."""
  if any(c == base for c in variants.values()):
    return variants
  field = next(iter(next(iter(overrides.values()))))  # the study's one dotted field
  group, name = field.split(".")
  value = getattr(getattr(base, group), name)
  label = next(iter(variants)).split("=")[0] + f"={value} (preset)"
  items = list(variants.items()) + [(label, base)]
  return dict(sorted(items, key=lambda kv: getattr(getattr(kv[1], group), name)))


def run_variant(config: configs.MBRLConfig, seeds, out: Path) -> list:
  """Runs (or resumes, or reuses) one variant; returns one metrics history per seed."""
  saved = out / "config.json"
  if saved.exists() and configs.MBRLConfig.from_json(saved.read_text()) != config:
    raise SystemExit(f"ablations.py: error: {out} holds a run with another config; pick another --out")
  histories = runner.run_seeds(config, seeds, out, resume=saved.exists(), log=lambda s: print("  " + s, flush=True),
                             progress_fn=lambda p: print("  " + reporting.progress_line(p), flush=True))
  for seed, hist in zip(seeds, histories):
    reporting.write_metrics_csv(out / f"metrics_seed{seed}.csv", hist)
  return histories


def curve(histories: list) -> tuple:
  """Per iteration >= 1: mean over seeds of the mean return, min and max over all episodes."""
  n = min(len(h) for h in histories)
  its = np.arange(1, n)
  mean = np.array([np.mean([h[i]["return_mean"] for h in histories]) for i in its])
  low = np.array([min(h[i]["return_min"] for h in histories) for i in its])
  high = np.array([max(h[i]["return_max"] for h in histories) for i in its])
  return its, mean, low, high


def study_table(study: str, results: dict, seeds, command: str) -> str:
  labels = list(results)
  curves = {label: curve(h) for label, h in results.items()}
  n = max(len(c[0]) for c in curves.values())
  lines = [f"# Ablation: {study}", "", f"- command: `{command}`", f"- seeds: {list(seeds)}",
           "- cell: mean over seeds of the mean episode return [min, max over all episodes and seeds]", "",
           "| iteration | " + " | ".join(labels) + " |", "| --- |" + " --- |" * len(labels)]
  for i in range(n):
    cells = []
    for label in labels:
      its, mean, low, high = curves[label]
      cells.append(f"{mean[i]:.1f} [{low[i]:.0f}, {high[i]:.0f}]" if i < len(its) else "")
    lines.append(f"| {i + 1} | " + " | ".join(cells) + " |")
  lines.append("| best | " + " | ".join(f"{curves[l][1].max():.1f}" for l in labels) + " |")
  lines.append("| random (D_RAND) | " + " | ".join(
      f"{np.mean([h[0]['return_mean'] for h in results[l]]):.1f}" for l in labels) + " |")
  return "\n".join(lines) + "\n"


def plot_study(path: Path, study: str, results: dict) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
  for label, histories in results.items():
    its, mean, low, high = curve(histories)
    line, = ax.plot(its, mean, "o-", label=label)
    ax.fill_between(its, low, high, color=line.get_color(), alpha=0.15)
  ax.set_xlabel("iteration")
  ax.set_ylabel("episode return")
  ax.set_title(f"ablation: {study} (mean, min-max band)")
  ax.grid(alpha=0.3)
  ax.legend(loc="best", fontsize=8)
  fig.tight_layout()
  fig.savefig(path)
  plt.close(fig)


def main() -> None:
  p = ScriptParser(description=__doc__.split("\n")[0])
  p.add_argument("--preset", default="cpu", choices=sorted(configs.PRESETS))
  p.add_argument("--studies", nargs="+", default=["all"], choices=["all", *STUDIES])
  p.add_argument("--seeds", type=int, nargs="+", default=[0])
  p.add_argument("--out", type=Path, required=True)
  p.add_argument("--iterations", type=int, default=None)
  p.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE",
                 help="dotted config overrides for every variant, values as JSON")
  args = p.parse_args()
  if args.out.exists() and not args.out.is_dir():
    p.error(f"--out: {args.out} is a file")
  if len(set(args.seeds)) != len(args.seeds) or min(args.seeds) < 0:
    p.error(f"--seeds: must be distinct integers >= 0 (got {args.seeds})")
  if args.iterations is not None and args.iterations < 1:
    p.error(f"--iterations: must be >= 1 (got {args.iterations})")
  base = configs.get_preset(args.preset)
  try:
    overrides = configs.parse_overrides(args.set)
    if args.iterations is not None:
      overrides["iterations"] = args.iterations
    base = configs.replace(base, **overrides)
    studies = list(STUDIES) if "all" in args.studies else args.studies
    plan = {s: with_preset(base, {label: configs.replace(base, **o) for label, o in STUDIES[s].items()},
                           STUDIES[s]) for s in studies}
  except (ValueError, TypeError) as e:
    p.error(f"--set / --iterations: {e}")
  for variants in plan.values():
    for config in variants.values():
      problem = check_memory(config, len(args.seeds))
      if problem:
        p.error(problem.replace("argument --iterations: ", "--iterations: "))
  setup_jax()
  command = " ".join(["python"] + sys.argv)
  done: dict = {}  # variant directory -> histories, so the preset's own variant runs once
  for study, variants in plan.items():
    results = {}
    for label, config in variants.items():
      name = variant_dir(config, base)
      if name not in done:
        print(f"[{study}] {label} -> {args.out / 'runs' / name}", flush=True)
        done[name] = run_variant(config, args.seeds, args.out / "runs" / name)
      results[label] = done[name]
    (args.out / f"{study}.md").write_text(study_table(study, results, args.seeds, command))
    plot_study(args.out / f"{study}.png", study, results)
    print((args.out / f"{study}.md").read_text(), flush=True)


if __name__ == "__main__":
  main()
