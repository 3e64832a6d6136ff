"""The tiny Algorithm-1 run several test modules share (one run per test session, see conftest.py)."""

import contextlib
import logging
import math

from mbrl_jax import configs

# The wall-clock columns of a metrics row, which differ between two equal runs.
TIME_COLUMNS = ("time_train_s", "time_mpc_s", "time_aggregate_s", "time_iteration_s", "time_random_s", "wall_s")

# 1000-step episodes: a cheetah needs a few hundred steps to get going, so shorter ones hide learning.
TINY = configs.replace(
  configs.CPU,
  **{
    "env.episode_length": 1000,
    "data.random_episodes": 20,
    "data.mpc_episodes": 1,
    "iterations": 3,
    "planner.num_candidates": 256,
    "planner.horizon": 8,
    "dynamics.hidden_sizes": (128, 128),
    "dynamics.epochs": 40,
    "dynamics.batch_size": 256,
    "dynamics.predict_dtype": "float32",
  },
)


def time_free(rows):
  """Rows without wall times, NaN made comparable (NaN != NaN)."""
  return [
    {k: "nan" if isinstance(v, float) and math.isnan(v) else v for k, v in r.items() if k not in TIME_COLUMNS}
    for r in rows
  ]


# The tiny config of the CLI-level tests (tests/test_faults.py's options), as --set fields, so that
# tests of the experiments/ scripts run the very programs those tests compiled.
SMALL_SET = [
  "planner.horizon=3",
  "planner.num_candidates=32",
  "env.episode_length=50",
  "data.random_episodes=2",
  "data.mpc_episodes=1",
  "dynamics.epochs=2",
  "dynamics.hidden_sizes=[16,16]",
  "dynamics.predict_dtype=float32",
]

# PETS-class control at the tiny size (CEM over a probabilistic ensemble, TS-inf particles), as
# --set fields: test_sweep.py's packed runs use it, test_pets.py checks the CLI's options give it.
PETS_SET = [
  "planner=cem",
  "planner.iterations=2",
  "dynamics.kind=pe",
  "dynamics.ensemble_size=3",
  "dynamics.num_elites=2",
  "dynamics.propagation=ts_inf",
  "planner.num_particles=2",
  "dynamics.activation=silu",
]

# The same tiny run as a config, for tests of the Python API (equal to what test_faults' options give).
SMALL = configs.replace(configs.CPU, **configs.parse_overrides(SMALL_SET), iterations=2)


@contextlib.contextmanager
def captured_logs():
  """The messages the package logs (logging.getLogger('mbrl_jax.*'), INFO and up) while the block runs."""
  lines = []

  class Handler(logging.Handler):
    def emit(self, record):
      lines.append(record.getMessage())

  handler, logger = Handler(), logging.getLogger("mbrl_jax")
  level = logger.level
  logger.addHandler(handler)
  logger.setLevel(logging.INFO)
  try:
    yield lines
  finally:
    logger.removeHandler(handler)
    logger.setLevel(level)


def read_histories(plan, out) -> dict:
  """{run index: history} from the per-run CSVs of a sweep directory (what results/ is made of)."""
  from mbrl_jax import reporting

  files = {i: out / "runs" / r.variant / f"metrics_seed{r.seed}.csv" for i, r in enumerate(plan.runs)}
  return {i: reporting.read_metrics_csv(f) for i, f in files.items() if f.is_file()}
