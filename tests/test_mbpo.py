"""MBPO at a tiny size on the sled (a body that terminates): an end-to-end run of two packed seeds,
its exact resume and rollouts that stop at predicted terminations (`-m slow`), and SAC losses that
are brax's."""

import signal

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mbrl_jax
from mbrl_jax import configs, interrupts
from mbrl_jax.mbpo import buffer, make_mbpo, sac
from mbrl_jax.mbpo import run as run_lib

pytestmark = pytest.mark.xdist_group("mbpo")  # one worker: the compilations are shared
# The tests of a whole run compile its three programs (init, epoch, evaluate: over a minute with a
# cold cache on the 2-core CPU), so they run under `make test-slow`; the default suite keeps the
# parts each program is built from (SAC's losses, the model's stopping, the buffer, the schedule).
end_to_end = pytest.mark.slow


def tiny(env: str, preset=configs.get_mbpo_preset) -> configs.MBPOConfig:
  return configs.replace(
    preset("mbpo-cpu", env),
    **{
      "env.episode_length": 40, "steps": 240, "init_steps": 80, "epoch_length": 80, "eval_episodes": 2,
      "rollout.model_train_freq": 40, "rollout.rollouts_per_step": 8, "rollout.schedule": [0, 1, 1, 3],
      "sac.updates_per_step": 2, "sac.batch_size": 16, "sac.hidden_sizes": [16], "dynamics.hidden_sizes": [16],
      "dynamics.ensemble_size": 3, "dynamics.num_elites": 2, "dynamics.epochs": 3, "dynamics.patience": 1,
    },
  )  # fmt: skip


@pytest.fixture(scope="module")
def runs(sled, tmp_path_factory):
  """(config, the uninterrupted run, the run stopped after epoch 1 and resumed, progress calls)."""
  config = tiny(sled.env.name)
  calls = []
  whole = mbrl_jax.train_mbpo(config, tmp_path_factory.mktemp("mbpo") / "whole", seeds=[0, 1], progress_fn=lambda e, r: calls.append((e, r)))  # fmt: skip

  def stop(e, row):  # SIGTERM once epoch 1 has committed: the run stops at its next safe point
    if e == 1:
      signal.raise_signal(signal.SIGTERM)

  out = tmp_path_factory.mktemp("mbpo") / "cut"
  with pytest.raises(interrupts.Interrupted) as stopped, interrupts.Watch():
    mbrl_jax.train_mbpo(config, out, seeds=[0, 1], progress_fn=stop)
  assert stopped.value.stage == "epoch 1"  # what the notice names (not "starting")
  resumed = mbrl_jax.train_mbpo(config, out, seeds=[0, 1], resume=True)
  return config, whole, resumed, calls


@end_to_end
def test_a_run_of_two_packed_seeds_writes_its_rows_and_learns_on_model_data(runs):
  config, whole, _, calls = runs
  rows = whole.history
  assert [(r["epoch"], r["seed"]) for r in rows] == [(e, s) for e in range(config.epochs + 1) for s in (0, 1)]
  assert [e for e, _ in calls] == list(range(config.epochs + 1)) and calls[-1][1]["eta_s"] == 0.0
  last = rows[-1]
  assert last["real_steps"] == config.steps and 1 <= last["episode_length"] <= config.env.episode_length
  assert last["imagined_size"] > 0 and last["rollout_length"] == 3  # the schedule reached k_b
  assert all(np.isfinite(r[k]) for r in rows[2:] for k in ("critic_loss", "actor_loss", "model_val_loss", "return_mean"))  # fmt: skip
  assert rows[-1]["return_mean"] != rows[-2]["return_mean"]  # the seeds differ
  assert (whole.out / "metrics.csv").is_file() and (whole.out / "config.json").is_file()


@end_to_end
def test_a_resumed_run_equals_the_uninterrupted_one(runs):
  _, whole, resumed, _ = runs
  drop = lambda rows: [{k: v for k, v in r.items() if k != "time_s"} for r in rows]  # noqa: E731
  assert drop(resumed.history) == drop(whole.history)


@end_to_end
def test_resume_refuses_another_config(runs, tmp_path):
  config, whole, _, _ = runs
  with pytest.raises(configs.ConfigError) as e:
    mbrl_jax.train_mbpo(configs.replace(config, **{"sac.updates_per_step": 3}), whole.out, seeds=[0, 1], resume=True)
  assert e.value.field == "sac.updates_per_step"
  with pytest.raises(configs.ConfigError) as e:
    mbrl_jax.train_mbpo(config, whole.out, seeds=[0, 1])
  assert e.value.field == "out"


@end_to_end
def test_variants_of_packed_fields_pack_with_the_seeds_and_run_as_alone(runs, tmp_path, capsys):
  """Two real ratios of seed 0 in one program (the fixture's: two runs) give seed 0's rows of the
  fixture for its ratio, another curve for the other; a field that shapes the program is refused."""
  config, whole, _, _ = runs
  packed = mbrl_jax.train_mbpo(config, tmp_path / "vary", seeds=[0], vary=["sac.real_ratio=0.05,0.5"])
  assert packed.runs == [{"seed": 0, "sac.real_ratio": 0.05}, {"seed": 0, "sac.real_ratio": 0.5}]
  keep = lambda rows, i, col: [{k: v for k, v in r.items() if k not in ("time_s", "run", col)} for r in rows if r["run"] == i]  # noqa: E731 # fmt: skip
  assert keep(packed.history, 0, "sac.real_ratio") == keep(whole.history, 0, "")
  assert [r["return_mean"] for r in keep(packed.history, 1, "")] != [r["return_mean"] for r in keep(whole.history, 0, "")]  # fmt: skip
  assert "sac.real_ratio 0.5: return" in run_lib.summary(packed)
  assert run_lib.saved(packed.out)[1] == packed.runs
  with pytest.raises(configs.ConfigError) as e:
    mbrl_jax.train_mbpo(config, tmp_path / "no", vary={"sac.batch_size": [8, 16]})
  assert e.value.field == "sac.batch_size" and "shapes the program" in str(e.value)
  with pytest.raises(configs.ConfigError) as e:
    mbrl_jax.train_mbpo(config, tmp_path / "no", vary={"sac.real_ratio": [0.5, 2.0]})
  assert e.value.field == "sac.real_ratio"


def test_a_sweep_refuses_a_bad_value_of_a_field_that_shapes_the_program(sled, tmp_path):
  from mbrl_jax.mbpo import sweep

  config = tiny(sled.env.name)
  assert sweep.plan_programs(config, {"sac.updates_per_step": [2, 3], "sac.real_ratio": [0.1]}) == [
    {"sac.updates_per_step": 2}, {"sac.updates_per_step": 3}
  ]  # fmt: skip
  for vary, field in (({"sac.updates_per_step": [2, 0]}, "sac.updates_per_step"), ({"sac.nope": [1]}, "sac.nope")):
    with pytest.raises(configs.ConfigError) as e:
      mbrl_jax.sweep_mbpo(config, tmp_path / "no", vary=vary)
    assert e.value.field == field
  assert not (tmp_path / "no").exists()


@pytest.mark.slow
def test_a_sweep_runs_a_program_per_shape_and_the_same_call_reads_it_back(runs, tmp_path):
  """G = 2 is the fixture's program (its rows exactly), G = 3 another; the same call again runs nothing."""
  config, whole, _, _ = runs
  rows = []
  results = mbrl_jax.sweep_mbpo(config, tmp_path / "sw", seeds=[0, 1], vary=["sac.updates_per_step=2,3"], progress_fn=lambda e, r: rows.append(r))  # fmt: skip
  drop = lambda h: [{k: v for k, v in r.items() if k != "time_s"} for r in h]  # noqa: E731
  assert drop(results[0].history) == drop(whole.history) and results[1].config.sac.updates_per_step == 3
  assert drop(results[1].history) != drop(whole.history) and {r["program"] for r in rows} == {0, 1}
  again = mbrl_jax.sweep_mbpo(config, tmp_path / "sw", seeds=[0, 1], vary=["sac.updates_per_step=2,3"])
  assert [drop(r.history) for r in again] == [drop(r.history) for r in results]
  assert "sac.updates_per_step=3" in (tmp_path / "sw" / "summary.md").read_text()
  with pytest.raises(configs.ConfigError) as e:
    mbrl_jax.sweep_mbpo(config, tmp_path / "sw", seeds=[0, 1], vary=["sac.updates_per_step=2,4"])
  assert e.value.field == "out"


@end_to_end
def test_model_rollouts_stop_at_predicted_terminations(runs, sled):
  """From real states, k = 3 steps: a rollout whose step ends it (the sled leaves [-0.3, 0.3]) adds
  that step, with discount 0, and nothing after it."""
  config = runs[0]
  init = run_lib.programs(config)[0]  # the fixture's compiled init, over its two seeds
  state = jax.tree.map(lambda x: x[0], init(*run_lib._inputs(config, runs[1].runs))[0])
  mbpo = make_mbpo(config)
  m = config.rollout.rollouts_per_step
  empty = state.replace(imagined=buffer.empty(state.imagined.capacity, 2, 1))
  # The model's params as trained once: start from states near the edge so that some rollouts end.
  edge = empty.replace(replay=empty.replay.replace(data=empty.replay.data._replace(obs=empty.replay.data.obs.at[:, 0].set(0.299))))  # fmt: skip
  for s, some_end in ((empty, None), (edge, True)):
    out = jax.jit(mbpo.branch)(s, jnp.asarray(3), jax.random.PRNGKey(4))
    n = int(out.size)
    d = jax.tree.map(lambda x: np.asarray(x[:n]), out.data)
    ended = d.discount == 0.0
    assert np.all(ended == (np.abs(d.next_obs[:, 0]) >= 0.3))  # discount 0 exactly where it ended
    assert n == 3 * m - _steps_lost(d, m)
    if some_end:
      assert ended.any() and n < 3 * m


def _steps_lost(d, m: int) -> int:
  """Steps that ended rollouts never took: the buffer holds each step's live rows in order, so a
  rollout that ends at step j (of 3) loses 3 - 1 - j steps."""
  lost, offset, alive = 0, 0, m
  for step in range(3):
    ends = int(np.sum(d.discount[offset : offset + alive] == 0.0))
    offset += alive
    lost += ends * (2 - step)
    alive -= ends
  return lost


def test_the_sac_losses_and_update_are_brax_own():
  """mbpo.sac's losses are brax's `make_losses` functions, and one update is brax's sgd_step:
  the same losses on the same batch and keys."""
  import optax
  from brax.training import gradients
  from brax.training.agents.sac import losses as brax_losses

  cfg = configs.SACConfig(hidden_sizes=(8,), batch_size=4, discounting=0.9, reward_scaling=2.0)
  agent, params = sac.make_sac(cfg, 3, 2), sac.sac_params(cfg)
  assert all(f.__module__ == brax_losses.__name__ for f in agent.losses(params))
  ref = brax_losses.make_losses(agent.networks, cfg.reward_scaling, cfg.discounting, 2)
  s = agent.observe(agent.init(jax.random.PRNGKey(0), params), jnp.ones((5, 3)))
  k = jax.random.split(jax.random.PRNGKey(1), 4)
  batch = sac.Batch(
    jax.random.normal(k[0], (4, 3)), jnp.tanh(jax.random.normal(k[1], (4, 2))), jnp.arange(4.0), jnp.array([1.0, 1, 0, 1]),
    jax.random.normal(k[2], (4, 3)), jnp.array([0.0, 1, 0, 0]),
  )  # fmt: skip
  new, metrics = jax.jit(agent.update)(s, batch, k[3], params)
  key_alpha, key_critic, key_actor = jax.random.split(k[3], 3)
  t, alpha = sac.to_transition(batch), jnp.exp(s.log_alpha)
  # The critic's step is brax's: optax.adam(learning_rate) on brax's loss (the step size is data here).
  adam = optax.adam(cfg.learning_rate)
  _, q_params, _ = gradients.gradient_update_fn(ref[1], adam, pmap_axis_name=None)(
    s.q_params, s.policy_params, s.normalizer, s.target_q_params, alpha, t, key_critic, optimizer_state=adam.init(s.q_params)
  )  # fmt: skip
  for got, want in zip(jax.tree.leaves(new.q_params), jax.tree.leaves(q_params)):
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
  expected = {
    "alpha_loss": ref[0](s.log_alpha, s.policy_params, s.normalizer, t, key_alpha),
    "critic_loss": ref[1](s.q_params, s.policy_params, s.normalizer, s.target_q_params, alpha, t, key_critic),
    "actor_loss": ref[2](s.policy_params, s.normalizer, s.q_params, alpha, t, key_actor),
  }
  for name, value in expected.items():
    np.testing.assert_allclose(metrics[name], value, rtol=1e-6, err_msg=name)


def test_the_rollout_schedule_is_mbpo_s():
  from mbrl_jax.mbpo import rollout_length

  ks = [int(rollout_length((20, 100, 1, 15), jnp.asarray(e))) for e in (0, 20, 60, 100, 200)]
  assert ks == [1, 1, 8, 15, 15]


@end_to_end
def test_the_cli_resumes_a_finished_run_and_names_the_option_it_refuses(runs, capsys):
  from mbrl_jax import cli

  out = str(runs[1].out)
  assert cli.main(["mbpo", "--resume", "--out", out]) == 0
  printed = capsys.readouterr().out
  assert "seed 0: return" in printed and "seed 1: return" in printed and "metrics.csv" in printed
  for argv, option in (
    (["--resume", "--out", out, "--updates-per-step", "3"], "argument --updates-per-step: differs from"),
    (["--real-ratio", "2", "--out", out + "-new"], "argument --real-ratio: must be a number in [0.0, 1.0]"),
    (["--preset", "cpu", "--out", out + "-new"], "argument --preset: must be one of"),
    (["--set", "rollout.schedule=[1,2]", "--out", out + "-new"], "argument --set: rollout.schedule: must be"),
    (["--resume", "--out", out, "--preset", "mbpo"], "argument --preset"),
    (["--vary", "sac.nope=8,16", "--out", out + "-new"], "argument --vary: sac.nope: is not a config field"),
    (["--vary", "sac.batch_size=8,16"], "argument --out: needs the sweep's directory"),
    (["--resume", "--out", out, "--seeds", "0", "2"], "argument --seeds: differs from"),
  ):
    assert cli.main(["mbpo", "sled", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and option in err[0], err
  assert cli.main(["mbpo", "--out", out + "-new"]) == 2
  assert "argument env: needs the env" in capsys.readouterr().err


def test_a_full_buffer_keeps_its_rows_when_a_masked_batch_comes():
  """Rows a batch masks out are dropped, not written where sampled rows live; `newest` draws
  only the most recent writes."""
  rows = lambda v, n: sac.Batch(*(jnp.full((n, 1), v),) * 2, jnp.full((n,), v), jnp.ones(n), jnp.zeros((n, 1)), jnp.zeros(n))  # noqa: E731 # fmt: skip
  buf = buffer.add(buffer.empty(4, 1, 1), rows(1.0, 4), jnp.ones(4, bool))  # full
  buf = buffer.add(buf, rows(2.0, 3), jnp.array([False, True, False]))  # one live row
  assert int(buf.size) == 4 and int(buf.cursor) == 1
  assert np.asarray(buf.data.reward).tolist() == [2.0, 1.0, 1.0, 1.0]
  assert set(np.asarray(buffer.sample(buf, jax.random.PRNGKey(0), (64,), newest=1).reward).tolist()) == {2.0}
  assert set(np.asarray(buffer.sample(buf, jax.random.PRNGKey(0), (64,)).reward).tolist()) == {1.0, 2.0}


def test_the_model_stops_training_at_its_holdout_loss_under_vmap():
  """With `patience`, two packed fits of noise stop long before `epochs` (a while loop: a cond
  under vmap would run every epoch), each keeping its members' best weights."""
  from mbrl_jax import data, models
  from mbrl_jax.training import make_trainer

  cfg = configs.DynamicsConfig(kind="pe", hidden_sizes=(8,), ensemble_size=2, num_elites=2, epochs=200, patience=2, batch_size=32)  # fmt: skip
  trainer = make_trainer(models.make_model(cfg, 2, 1))
  k = jax.random.split(jax.random.PRNGKey(0), 3)
  ds = data.add(
    data.empty(256, 2, 1),
    data.Transitions(jax.random.normal(k[0], (256, 2)), jax.random.normal(k[1], (256, 1)), jax.random.normal(k[2], (256, 2)), jnp.zeros(256)),  # fmt: skip
    k[0], 0.25,
  )  # fmt: skip
  view = data.TrainingView(ds.obs, ds.action, ds.next_obs, (~ds.is_val).astype(jnp.float32), ds.is_val)
  keys = jax.random.split(jax.random.PRNGKey(1), 2)
  states = jax.vmap(trainer.init)(keys)
  _, metrics = jax.jit(jax.vmap(lambda s, key: trainer.train(s, view, key)))(states, keys)
  epochs_run = np.sum(~np.isnan(np.asarray(metrics.epoch_loss)), axis=1)
  steps_per_epoch = -(-int(np.sum(~np.asarray(ds.is_val))) // 32)
  assert np.all(epochs_run < 200) and np.all(np.asarray(metrics.steps) == epochs_run * steps_per_epoch)
