"""MBPO's return against real steps beside a PETS-class run of the same body (docs/RESULTS.md):

  python experiments/mbpo_vs_pets.py --mbpo RUN/metrics.csv --pets PETS_RUN/metrics.csv --out fig.png

MBPO's curves are each variant's mean over its seeds (the band their range; runs.json beside the
CSV names them); the MPC run's is its episodes' returns, each at the real steps counted with its
own episode (as docs/RESULTS.md counts them).
"""

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _script import ScriptParser  # noqa: E402

from mbrl_jax import reporting  # noqa: E402


def main() -> None:
  p = ScriptParser(description=__doc__.splitlines()[0])
  p.add_argument("--mbpo", required=True, help="an MBPO run's metrics.csv")
  p.add_argument("--pets", help="an MPC run's metrics.csv")
  p.add_argument("--pets-label", default="PETS-class CEM (pets-cpu-50k)")
  p.add_argument("--title", default="HalfCheetah, 2-core CPU")
  p.add_argument("--out", required=True, help="the PNG to write")
  args = p.parse_args()
  import matplotlib

  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  rows = reporting.read_metrics_csv(Path(args.mbpo))
  runs = json.loads((Path(args.mbpo).parent / "runs.json").read_text())
  name = lambda r: ", ".join(f"{k} {v}" for k, v in runs[int(r["run"])].items() if k != "seed")  # noqa: E731
  fig, ax = plt.subplots(figsize=(7, 4))
  for variant in dict.fromkeys(map(name, rows)):
    mine = [r for r in rows if name(r) == variant]
    steps = sorted({r["real_steps"] for r in mine})
    by_step = [[r["return_mean"] for r in mine if r["real_steps"] == s] for s in steps]
    label = f"MBPO{' ' + variant if variant else ''} ({len(by_step[0])} seed(s), mean)"
    ax.plot(steps, [np.mean(v) for v in by_step], label=label)
    ax.fill_between(steps, [min(v) for v in by_step], [max(v) for v in by_step], alpha=0.2)
  if args.pets:
    mpc = reporting.read_metrics_csv(Path(args.pets))
    real = [r["d_rand_size"] + r["d_rl_size"] for r in mpc]
    ax.plot(real[1:], [r["return_mean"] for r in mpc[1:]], label=args.pets_label)
  ax.set_xlabel("real env steps")
  ax.set_ylabel("return (an episode of at most 1000 steps)")
  ax.set_title(args.title)
  ax.grid(alpha=0.3)
  ax.legend()
  fig.tight_layout()
  fig.savefig(args.out, dpi=120)
  print(args.out)


if __name__ == "__main__":
  main()
