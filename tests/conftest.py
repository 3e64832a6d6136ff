import os

# Tests use one CPU device and the persistent compilation cache of the checkout, so repeated runs
# of the suite skip most XLA compilation.
os.environ.setdefault("JAX_PLATFORMS", "cpu")
# The suite checks behaviour, not speed, and most of its time is XLA compiling tiny programs: LLVM
# without optimisation compiles them in about half the time, and without its expensive passes
# faster still (CHANGELOG.md, 2026-12-18, has the measurement). The digits the tests compare are the same
# (tests/data/rs_regression.npz and the brax equalities hold). Processes the tests start inherit
# it; `make bench` and the runs themselves keep XLA's default.
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true")

import jax  # noqa: E402

from mbrl_jax import setup_gl  # noqa: E402

setup_gl()  # a headless GL backend before any test imports mujoco (rendering tests need it)

_CACHE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".jax_cache")
jax.config.update("jax_compilation_cache_dir", _CACHE)
# The CLI run in process (cli.main) sets the cache from MBRL_JAX_CACHE: the same one, not ~/.cache.
os.environ["MBRL_JAX_CACHE"] = _CACHE
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

import logging  # noqa: E402

import pytest  # noqa: E402


class _CompileCounter(logging.Handler):
  """Counts the compilations jax reports with jax_log_compiles on."""

  def __init__(self):
    super().__init__(logging.DEBUG)
    self.count = 0
    self.seen = []  # (thread name, "Compiling jit(NAME)")

  def emit(self, record):
    if "Compiling" in record.getMessage():
      self.count += 1
      self.seen.append((record.threadName, record.getMessage().split(" with ")[0]))


@pytest.fixture(scope="session")
def full_run(tmp_path_factory):
  """tiny_runs.TINY run once per session, for the slow tests (it learns; MB-MF's full pipeline
  distils its expert): (run dir, metrics history)."""
  from tiny_runs import TINY

  from mbrl_jax import runner

  out = tmp_path_factory.mktemp("full")
  return out, runner.run([TINY], out)[0]


@pytest.fixture(scope="session")
def small_trained_with_compiles(tmp_path_factory):
  """tiny_runs.SMALL trained once per session through the Python API (progress_fn, TensorBoard):
  test_api and test_mbrl check it; test_faults and test_signals copy it or compare their CLI runs
  with it (the CLI's options there give the same config). The first SMALL run of its worker (its
  group's first module is test_api), so its compilations are counted too. (run dir, api.Result,
  progress_fn calls, compilations counted at each progress call, (thread, "Compiling jit(NAME)")s)."""
  from tiny_runs import SMALL

  import mbrl_jax

  out = tmp_path_factory.mktemp("small") / "run"
  seen, marks = [], []
  counter = _CompileCounter()
  logger = logging.getLogger("jax")
  logger.addHandler(counter)
  jax.config.update("jax_log_compiles", True)

  def progress(it, m):
    seen.append((it, m))
    marks.append(counter.count)

  try:
    result = mbrl_jax.train(SMALL, out, progress_fn=progress, tensorboard=True)
  finally:
    jax.config.update("jax_log_compiles", False)
    logger.removeHandler(counter)
  return out, result, seen, marks, counter.seen


@pytest.fixture(scope="session")
def small_trained(small_trained_with_compiles):
  """(run dir, api.Result, progress_fn calls) of the session's SMALL run."""
  return small_trained_with_compiles[:3]


@pytest.fixture(scope="session")
def sled(tmp_path_factory):
  """tests/sled.py's env registered for the session: tiny_runs.SMALL on it, one iteration."""
  import sled as sled_env
  from tiny_runs import SMALL

  import mbrl_jax

  sled_env.register(tmp_path_factory.mktemp("sled") / "sled.xml")
  yield mbrl_jax.replace(SMALL, **{"env.name": sled_env.NAME, "iterations": 1})
  sled_env.unregister()


@pytest.fixture(scope="session")
def sled_trained(sled, tmp_path_factory):
  """The sled's run through the API, then MB-MF's distillation stage from it (sled.MBMF: cloning
  and a DAgger round labelled by the MPC expert) into run/mbmf-distill. test_own_env and
  test_mbmf check it. (run dir, api.Result, distill dir, MB-MF rows)."""
  import sled as sled_env

  import mbrl_jax

  out = tmp_path_factory.mktemp("sled-run") / "run"
  result = mbrl_jax.train(sled, out)
  distill_dir = out / "mbmf-distill"
  rows = mbrl_jax.run_mbmf(out, sled_env.MBMF, stages=("distill",), out=distill_dir)
  return out, result, distill_dir, rows


# Files whose session or module fixtures compile the same programs run on the same xdist worker
# (`--dist loadgroup`), so each program compiles once per suite, not once per worker.
_GROUPS = {
  "test_signals": "test_faults",
  "test_api": "test_faults",
  "test_mbrl": "test_faults",
  "test_mbmf": "test_own_env",
}


def pytest_collection_modifyitems(config, items):
  for item in items:
    module = item.module.__name__.rsplit(".", 1)[-1]
    item.add_marker(pytest.mark.xdist_group(_GROUPS.get(module, module)))
