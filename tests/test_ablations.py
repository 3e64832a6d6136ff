"""The ablation sweep runs the report's variants end to end at a tiny size, and resumes instead of rerunning."""
import sys

import pytest

from tiny_runs import SMALL_SET, load_script


def _sweep(out, monkeypatch, capsys):
  monkeypatch.setattr(sys, "argv", ["ablations.py", "--studies", "target", "--out", str(out), "--iterations", "2",
                                    "--set", *SMALL_SET])
  load_script("ablations").main()
  return capsys.readouterr().out


def test_target_study_writes_table_and_figure_then_reuses_runs(tmp_path, monkeypatch, capsys):
  _sweep(tmp_path, monkeypatch, capsys)
  table = (tmp_path / "target.md").read_text()
  assert "| iteration | delta s'-s | next state s' |" in table
  row = next(l for l in table.splitlines() if l.startswith("| 1 |"))
  assert row.count("[") == 2  # a mean [min, max] cell per variant
  assert (tmp_path / "target.png").stat().st_size > 0
  assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["baseline", "predict_delta-False"]
  for run in ("baseline", "predict_delta-False"):
    assert (tmp_path / "runs" / run / "metrics_seed0.csv").exists()

  again = _sweep(tmp_path, monkeypatch, capsys)
  assert again.count("resumed from") == 2 and "collecting D_RAND" not in again
  assert (tmp_path / "target.md").read_text().split("| 1 |")[1] == table.split("| 1 |")[1]


def test_a_changed_config_in_the_same_out_is_refused(tmp_path, monkeypatch, capsys):
  (tmp_path / "runs" / "baseline").mkdir(parents=True)
  (tmp_path / "runs" / "baseline" / "config.json").write_text(__import__("mbrl_jax").configs.PAPER.to_json())
  with pytest.raises(SystemExit) as e:
    _sweep(tmp_path, monkeypatch, capsys)
  assert e.value.code != 0 and "another config" in (str(e.value.code) + capsys.readouterr().err)
