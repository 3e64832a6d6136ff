"""The ablation sweep runs the report's variants end to end at a tiny size, and resumes instead of rerunning."""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--iterations", "1", "--set", "env.episode_length=40", "planner.num_candidates=16", "planner.horizon=3",
        "dynamics.hidden_sizes=[16,16]", "dynamics.epochs=2", "data.random_episodes=2", "eval_horizons=[1,5]",
        "dynamics.predict_dtype=float32"]


def _sweep(out):
  return subprocess.run([sys.executable, "experiments/ablations.py", "--studies", "target", "--out", str(out), *TINY],
                        cwd=ROOT, capture_output=True, text=True, timeout=600)


def test_target_study_writes_table_and_figure_then_reuses_runs(tmp_path):
  proc = _sweep(tmp_path)
  assert proc.returncode == 0, proc.stderr[-2000:]
  table = (tmp_path / "target.md").read_text()
  assert "| iteration | delta s'-s | next state s' |" in table
  row = next(l for l in table.splitlines() if l.startswith("| 1 |"))
  assert row.count("[") == 2  # a mean [min, max] cell per variant
  assert (tmp_path / "target.png").stat().st_size > 0
  assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["baseline", "predict_delta-False"]
  for run in ("baseline", "predict_delta-False"):
    assert (tmp_path / "runs" / run / "metrics_seed0.csv").exists()

  again = _sweep(tmp_path)
  assert again.returncode == 0, again.stderr[-2000:]
  assert again.stdout.count("resumed from") == 2 and "collecting D_RAND" not in again.stdout
  assert (tmp_path / "target.md").read_text().split("| 1 |")[1] == table.split("| 1 |")[1]


def test_a_changed_config_in_the_same_out_is_refused(tmp_path):
  (tmp_path / "runs" / "baseline").mkdir(parents=True)
  (tmp_path / "runs" / "baseline" / "config.json").write_text(
      __import__("mbrl_jax").configs.PAPER.to_json())
  proc = _sweep(tmp_path)
  assert proc.returncode != 0 and "another config" in proc.stderr


def test_run_seeds_stops_at_its_time_limit_and_resumes_to_the_end(tmp_path):
  """What the device scripts rely on: a call cut by --time-limit leaves a committed checkpoint,
  and the same command with --resume finishes the run."""
  out = tmp_path / "seeds"
  cmd = [sys.executable, "experiments/run_seeds.py", "--seeds", "0", "1", "--out", str(out), "--iterations", "2",
         "--set", *TINY[3:]]
  first = subprocess.run(cmd + ["--time-limit", "0"], cwd=ROOT, capture_output=True, text=True, timeout=600)
  assert first.returncode == 0, first.stderr[-2000:]
  assert "time limit: stopped" in first.stdout and not (out / "finished").exists()
  again = subprocess.run(cmd + ["--resume"], cwd=ROOT, capture_output=True, text=True, timeout=600)
  assert again.returncode == 0, again.stderr[-2000:]
  assert "resumed from" in again.stdout and (out / "finished").exists()
  assert "| 2 |" in (out / "summary.md").read_text()
  bad = subprocess.run(cmd + ["--resume", "--seeds", "0", "0"], cwd=ROOT, capture_output=True, text=True)
  assert bad.returncode == 2 and "--seeds" in bad.stderr
