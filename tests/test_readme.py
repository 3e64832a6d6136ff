"""The README's `plan()` example runs as written."""

from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_plan_example_runs():
  text = README.read_text()
  block = text[text.index("## `plan()` as a library function") :]
  code = block[block.index("```python") + len("```python") :]
  code = code[: code.index("```")]
  scope: dict = {}
  exec(compile(code, "README.md", "exec"), scope)
  assert scope["action"].shape == (6,) and scope["state"].mean.shape == (15, 6)
