"""The README's code blocks run as written: `plan()` and "Your own env" in the default suite, the
Python API block (at tiny sizes, the presets it names patched) under `-m slow`."""

from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_plan_example_runs():
  text = README.read_text()
  block = text[text.index("## `plan()` as a library function") :]
  code = block[block.index("```python") + len("```python") :]
  code = code[: code.index("```")]
  scope: dict = {}
  exec(compile(code, "README.md", "exec"), scope)
  assert scope["action"].shape == (6,) and scope["state"].mean.shape == (15, 6)


def _block(heading: str) -> str:
  text = README.read_text()
  block = text[text.index(heading) :]
  code = block[block.index("```python") + len("```python") :]
  return code[: code.index("```")]


def test_readme_own_env_block_runs_as_written(tmp_path):
  # In a process of its own (the session registers a "sled" of its own), in a directory that holds
  # the block's sled.xml (tests/sled.py's model).
  import subprocess
  import sys

  import sled

  (tmp_path / "sled.xml").write_text(sled.XML)
  check = "\nimport jax\nprint(envs.observation_size(envs.make_env(mbrl_jax.configs.EnvConfig(name='sled'))))\n"
  code = "import mbrl_jax\n" + _block("### Your own env") + check
  done = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300)
  assert done.returncode == 0, done.stderr[-2000:]
  assert done.stdout.strip().splitlines()[-1] == "2"


@pytest.mark.slow
def test_readme_python_api_block_runs_as_written(tmp_path, monkeypatch):
  # The block as printed, at tiny sizes: the presets it names are the tests' tiny ones.
  import sled
  from tiny_runs import SMALL

  import mbrl_jax
  from mbrl_jax import configs

  monkeypatch.chdir(tmp_path)
  monkeypatch.setattr(mbrl_jax, "get_preset", lambda name: SMALL)
  monkeypatch.setitem(configs.MBMF_PRESETS, "cpu", sled.MBMF)
  from test_mbpo import tiny

  preset = configs.get_mbpo_preset
  monkeypatch.setattr(configs, "get_mbpo_preset", lambda name, env: tiny(env, preset))
  scope: dict = {}
  exec(compile(_block("## From Python (a notebook)"), "README.md", "exec"), scope)
  assert scope["result"].history[-1]["iteration"] == 3
  assert (tmp_path / "runs" / "sw" / "results" / "summary.md").is_file()
  assert (tmp_path / "runs" / "nb" / "mbmf" / "metrics.csv").is_file()
  assert (tmp_path / "runs" / "mbpo" / "metrics.csv").is_file()
