"""Sweeps (of PETS-class runs): runs packed into one program equal the runs made one by one, the run axis sharded over two
(virtual CPU) devices gives the same metrics with half the runs on each, a cut sweep continues with
the same call, and the results fit in a handful of files."""

import json
import math
import os
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest
from tiny_runs import PETS_SET, SMALL_SET, captured_logs, read_histories, time_free

from mbrl_jax import cli, configs, layout, runner, sweep

ROOT = Path(__file__).resolve().parents[1]
# On InvertedPendulum, whose episodes end early (the packed runs handle that too), with PETS-class
# control (tiny_runs.PETS_SET): the default suite's PETS run.
ENV = "inverted_pendulum"
SMALL = configs.replace(configs.CPU, **configs.parse_overrides(SMALL_SET + PETS_SET), iterations=2, **{"env.name": ENV})
VARY = {"data.rl_fraction": (0.5,), "dynamics.learning_rate": (3e-3,)}
# baseline, next state, no aggregation, D_RL share 0.5, learning rate 3e-3: data-only variants, one program.
PLAN = sweep.plan_sweep(SMALL, ["target", "aggregation"], seeds=[0], vary=VARY)
CLI_ARGS = [
  "sweep",
  ENV,
  "--studies",
  "target",
  "aggregation",
  "--vary",
  "data.rl_fraction=0.5",
  "dynamics.learning_rate=0.003",
  "--seeds",
  "0",
  "--iterations",
  "2",
  "--set",
  *SMALL_SET,
  *PETS_SET,
]


def _close(a, b):
  """Rows equal, floats to a tolerance (NaN equal to NaN)."""
  assert len(a) == len(b)
  for ra, rb in zip(a, b):
    assert ra.keys() == rb.keys()
    for k in ra:
      x, y = ra[k], rb[k]
      if isinstance(x, float) or isinstance(y, float):
        x, y = float(x), float(y)
        assert (math.isnan(x) and math.isnan(y)) or x == pytest.approx(y, rel=1e-4, abs=1e-4), (k, x, y)
      else:
        assert x == y, (k, x, y)


@pytest.fixture(scope="module")
def two_devices(tmp_path_factory):
  """The same sweep on 2 virtual CPU devices, in a subprocess started before `swept` (the slow test
  asks for this fixture first): it compiles while this process runs the sweep."""
  out = tmp_path_factory.mktemp("two") / "two"
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
  proc = subprocess.Popen(
    [sys.executable, "-c", CHECK_SHARDS, str(out), *CLI_ARGS],
    env=env,
    cwd=ROOT,
    stdout=subprocess.PIPE,
    stderr=subprocess.PIPE,
    text=True,
  )
  yield out, proc
  if proc.poll() is None:
    proc.kill()
    proc.communicate()


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
  """PLAN run once, cut by a time limit after D_RAND and continued by the same call."""
  out = tmp_path_factory.mktemp("sweep") / "s"
  with pytest.raises(sweep.TimeUp):
    sweep.run_plan(PLAN, out, time_limit=0.0)
  cut = read_histories(PLAN, out)
  with captured_logs() as logs:
    histories = sweep.run_plan(PLAN, out)
  return out, cut, histories, logs


def test_data_only_variants_pack_into_one_program_and_shapes_get_their_own():
  assert [len(idx) for _, idx in PLAN.programs] == [5]
  assert sorted(r.variant for r in PLAN.runs) == sorted(
    ["baseline", "predict_delta-False", "aggregate-False", "rl_fraction-0.5", "learning_rate-0.003"]
  )
  horizon = sweep.plan_sweep(SMALL, ["horizon"], seeds=[0, 1])
  assert [s.variants for s in horizon.studies][0][1] == ("H=3 (preset)", "baseline")
  assert [len(idx) for _, idx in horizon.programs] == [2] * 5  # H = 1, 3, 5, 10, 15; both seeds packed
  with pytest.raises(ValueError, match="unknown study"):
    sweep.plan_sweep(SMALL, ["colour"])
  with pytest.raises(ValueError, match="differ in fields that shape"):
    layout.make_program([SMALL, configs.replace(SMALL, **{"planner.horizon": 4})])


@pytest.mark.slow  # a program of its own (R = 2); the packed sweep itself runs by default
def test_packed_runs_equal_the_same_runs_made_one_by_one(swept, tmp_path):
  """Each run made alone (beside a copy of itself: XLA compiles a run axis of size 1 into other
  kernels, whose rounding MJX's contacts amplify; docs/SWEEPS.md) ends as it does packed with the others."""
  _, _, histories, _ = swept
  for i, run in enumerate(PLAN.runs):
    if run.variant != "predict_delta-False":
      continue  # one variant alone (a program each costs a run): the others change data as this one does
    alone = runner.run([run.config, run.config], tmp_path / str(i))
    _close(time_free(histories[i]), time_free(alone[0]))
    _close(time_free(alone[1]), time_free(alone[0]))
  last = {r.variant: (histories[i][-1]["train_loss"], histories[i][-1]["val_loss"]) for i, r in enumerate(PLAN.runs)}
  # The per-run settings reach the program: each variant's last model differs from the baseline's
  # (no aggregation equals it only where D_RL holds a single iteration, as here after iteration 1).
  for variant in ("predict_delta-False", "rl_fraction-0.5", "learning_rate-0.003"):
    assert last[variant][0] != last["baseline"][0] and last[variant][1] != last["baseline"][1], variant
  assert last["aggregate-False"] == last["baseline"]


def test_a_cut_sweep_continues_with_the_same_call(swept):
  out, cut, histories, logs = swept
  assert {len(h) for h in cut.values()} == {1}  # the cut came after the committed D_RAND step
  assert any("resumed from" in line for line in logs) and not any("collecting D_RAND" in line for line in logs)
  assert (out / "finished").is_file()
  assert all(len(h) == 3 for h in histories.values())
  with pytest.raises(ValueError, match="another sweep"):
    sweep.check_plan_dir(sweep.plan_sweep(SMALL, ["target"], seeds=[1]), out)


def test_results_fit_in_at_most_eight_files(swept):
  out, _, histories, _ = swept
  res = out / "results"
  names = sorted(p.name for p in res.iterdir())
  assert len(names) <= sweep.MAX_RESULT_FILES
  assert {"summary.md", "runs.tgz", "target.png", "aggregation.png"} <= set(names)
  text = (res / "summary.md").read_text()
  assert "| iteration | delta s'-s | next state s' |" in text and "## Programs" in text
  assert "rl_fraction=0.5" in text and "learning_rate=0.003" in text
  with tarfile.open(res / "runs.tgz") as tar:
    members = set(tar.getnames())
  assert "sweep.json" in members
  assert {f"runs/{r.variant}/metrics_seed0.csv" for r in PLAN.runs} <= members


def test_cli_sweep_refuses_bad_arguments_in_one_line(tmp_path, capsys):
  cases = [
    (["--studies", "colour"], "--studies"),
    (["--vary", "planner.horizon"], "--vary"),
    (["--seeds", "0", "0"], "--seeds"),
    (["--set", "foo.bar=1"], "--set"),
    (["--preset", "nope"], "--preset"),
    (["--iterations", "0"], "--iterations"),
    (["--vary", "planner.horizon=0"], "--vary"),
  ]
  for extra, option in cases:
    out = tmp_path / "o"
    assert cli.main(["sweep", "--out", str(out), *extra]) == 2
    printed = capsys.readouterr()
    err = printed.err.strip().splitlines()
    assert len(err) == 1 and option in err[0], (extra, err)
    assert printed.out == "" and not out.exists()  # nothing said of a sweep that never starts


CHECK_SHARDS = """
import json, sys
import jax
from mbrl_jax import cli, configs, layout, runner
out = sys.argv[1]
assert cli.main(sys.argv[2:] + ["--out", out]) == 0
runs = [configs.MBRLConfig.from_dict(r["config"]) for r in json.load(open(out + "/sweep.json"))["runs"]]
program = layout.make_program(runs)
init = program.batched[0]
keys = jax.device_put(program.keys, jax.sharding.NamedSharding(program.mesh, jax.sharding.PartitionSpec("runs")))
state, _ = init(keys, program.hparams)
leaf = state.model.params.net["params"]["Dense_0"]["kernel"]
print(json.dumps({"devices": len(jax.devices()), "mesh": program.mesh.size, "padded": program.num_padded,
                  "shards": [list(s.data.shape) for s in leaf.addressable_shards], "global": list(leaf.shape)}))
"""


@pytest.mark.slow  # a process of 2 virtual devices compiles every stage again
def test_two_devices_give_the_same_metrics_with_half_the_runs_on_each(two_devices, swept):
  _, _, histories, _ = swept
  out, proc = two_devices
  stdout, stderr = proc.communicate(timeout=600)
  assert proc.returncode == 0, stderr[-2000:]
  report = json.loads(stdout.strip().splitlines()[-1])
  # 5 runs on 2 devices: padded to 6, 3 on each device.
  assert report["devices"] == 2 and report["mesh"] == 2 and report["padded"] == 6
  assert [s[0] for s in report["shards"]] == [3, 3] and report["global"][0] == 6
  assert "on 2 device(s)" in stdout
  two = read_histories(PLAN, out)
  for i in range(len(PLAN.runs)):
    _close(time_free(two[i]), time_free(histories[i]))


def test_a_sweep_program_is_an_mbmf_expert_per_run(swept):
  from mbrl_jax import mbmf

  out, _, histories, _ = swept
  name, idx = PLAN.programs[0]
  expert = mbmf.Expert(out / "programs" / name, index=1)
  assert expert.config == PLAN.runs[idx[1]].config and not expert.config.dynamics.predict_delta
  assert time_free(expert.history) == time_free(histories[idx[1]]) and expert.iteration == SMALL.iterations
  with pytest.raises(ValueError, match="holds 5 run"):
    mbmf.Expert(out / "programs" / name, index=5)
