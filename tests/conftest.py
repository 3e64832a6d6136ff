import os

# Tests use one CPU device and the persistent compilation cache of the checkout, so repeated runs
# of the suite skip most XLA compilation.
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

from mbrl_jax import setup_gl  # noqa: E402

setup_gl()  # a headless GL backend before any test imports mujoco (rendering tests need it)

_CACHE = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), ".jax_cache")
jax.config.update("jax_compilation_cache_dir", _CACHE)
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
def full_run_with_compiles(tmp_path_factory):
  """tiny_runs.TINY run once per session (test_mbrl checks it; test_mbmf distils its expert):
  (run dir, metrics history, compilations counted at each progress call)."""
  from tiny_runs import TINY

  from mbrl_jax import runner

  out = tmp_path_factory.mktemp("full")
  counter = _CompileCounter()
  logger = logging.getLogger("jax")
  logger.addHandler(counter)
  jax.config.update("jax_log_compiles", True)
  marks = []
  try:
    history = runner.run(TINY, out, log=lambda s: None, progress_fn=lambda p: marks.append(counter.count))
  finally:
    jax.config.update("jax_log_compiles", False)
    logger.removeHandler(counter)
  return out, history, marks, counter.seen


@pytest.fixture(scope="session")
def full_run(full_run_with_compiles):
  out, history, _, _ = full_run_with_compiles
  return out, history


@pytest.fixture(scope="session")
def small_trained(tmp_path_factory):
  """tiny_runs.SMALL trained once per session through the Python API (progress_fn, TensorBoard):
  test_api checks it; test_faults and test_signals copy it or compare their CLI runs with it (the
  CLI's options there give the same config). (run dir, api.Result, progress_fn calls)."""
  from tiny_runs import SMALL

  import mbrl_jax

  out = tmp_path_factory.mktemp("small") / "run"
  seen = []
  result = mbrl_jax.train(
    SMALL, out, progress_fn=lambda it, m: seen.append((it, m)), tensorboard=True, log=lambda s: None
  )
  return out, result, seen


# Files whose session or module fixtures compile the same programs run on the same xdist worker
# (`--dist loadgroup`), so each program compiles once per suite, not once per worker.
_GROUPS = {"test_signals": "test_faults", "test_api": "test_faults", "test_mbmf": "test_mbrl"}


def pytest_collection_modifyitems(config, items):
  for item in items:
    module = item.module.__name__.rsplit(".", 1)[-1]
    item.add_marker(pytest.mark.xdist_group(_GROUPS.get(module, module)))
