"""MB-MF: behaviour cloning fits an expert, the MB-MF stages hand parameters over exactly, and the
stage pipeline runs end to end from a finished Algorithm-1 run (tiny sizes)."""

import json
import shutil
import signal
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from sled import MBMF
from tiny_runs import TINY as TINY_MB
from tiny_runs import captured_logs

from mbrl_jax import (
  api,
  cli,
  configs,
  critic,
  dagger,
  distill,
  envs,
  evaluator,
  finetune,
  interrupts,
  mbmf,
  mbmf_compare,
  mbmf_dir,
  reporting,
  rundir,
)
from mbrl_jax.checkpoint import Checkpointer

ROOT = Path(__file__).resolve().parents[1]
TINY = MBMF  # one DAgger round of two episodes, a PPO of a few hundred steps


def test_cloning_fits_a_state_dependent_expert():
  cfg = configs.DistillConfig(hidden_sizes=(32, 32), epochs=150, batch_size=64, learning_rate=3e-3)
  nets = distill.make_networks(cfg, 3, 2)
  obs = jax.random.normal(jax.random.PRNGKey(0), (512, 3)) * 5.0 + 2.0
  actions = jnp.tanh(obs[:, :2] - 2.0 + 0.5 * obs[:, 2:3])  # a smooth function of the state
  is_val = jnp.arange(512) % 8 == 0
  init = distill.init_params(nets, 3, jax.random.PRNGKey(1))
  params, m = jax.jit(distill.make_fit(cfg, nets))(init, obs, actions, is_val, jax.random.PRNGKey(2))
  policy = distill.mode_policy(nets)
  before = jnp.mean(jnp.square(policy(init, obs, None, ())[0] - actions)[is_val])
  assert float(m.loss[-1]) < float(m.loss[0])
  assert float(m.val_mse) < 0.1 * float(before)  # held-out states: the policy learned the mapping
  # the normalizer saw the training observations only
  np.testing.assert_allclose(params.normalizer.mean, jnp.mean(obs[~is_val], axis=0), rtol=1e-4, atol=1e-4)


def test_with_std_keeps_the_mean_and_sets_one_std_everywhere():
  nets = distill.make_networks(configs.DistillConfig(hidden_sizes=(8, 8)), 3, 2)
  params = distill.init_params(nets, 3, jax.random.PRNGKey(0))
  obs = jax.random.normal(jax.random.PRNGKey(1), (5, 3))
  logits = lambda p: nets.policy_network.apply(p.normalizer, p.policy, obs)
  narrow = distill.with_std(params, 0.2)
  np.testing.assert_array_equal(logits(narrow)[:, :2], logits(params)[:, :2])  # the mean (and the mode)
  std = nets.parametric_action_distribution.create_dist(logits(narrow)).scale
  np.testing.assert_allclose(std, np.full((5, 2), 0.2), rtol=1e-5)


def test_ppo_starts_from_the_given_parameters(sled):
  env = envs.make_env(sled.env)  # the sled of tests/sled.py: PPO's compile is mostly the env's
  nets = distill.make_networks(TINY.distill, 2, 1)
  init = distill.init_params(nets, 2, jax.random.PRNGKey(3))
  zero = configs.replace(TINY, **{"ppo.num_timesteps": 0}).ppo  # brax hands the restored parameters back
  out, rows = finetune.train_ppo(env, zero, TINY.distill, 40, 0, lambda p: np.zeros(2), init=init)
  for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(init)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  assert rows == []


def test_critic_fits_the_policys_own_lambda_returns(sled):
  """The value network PPO starts from predicts the sampled policy's λ-returns on held-out episodes
  (the sled ends when it leaves its rail, so the targets depend on the state); the policy and the
  normalizer are left as they were."""
  env = envs.make_env(sled.env)
  nets = distill.make_networks(TINY.distill, 2, 1)
  init = distill.init_params(nets, 2, jax.random.PRNGKey(4))
  cfg = configs.CriticConfig(rounds=3, episodes=16, epochs=30, batch_size=64, learning_rate=3e-3)
  fit = jax.jit(critic.make_fit(cfg, TINY.ppo, nets, env, sled.env.episode_length))
  params, m = fit(init, jax.random.PRNGKey(5))
  assert m.loss.shape == m.explained_variance.shape == (3,)
  assert float(m.explained_variance[-1]) > 0.5, m.explained_variance
  lengths = np.asarray(m.lengths)
  assert lengths.shape == (16,) and np.all((lengths >= 1) & (lengths <= sled.env.episode_length))
  assert np.any(lengths < sled.env.episode_length)  # some episodes left the rail: terminations count
  for a, b in zip(jax.tree.leaves((params.normalizer, params.policy)), jax.tree.leaves((init.normalizer, init.policy))):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.fixture(scope="module")
def mb_run(full_run):
  return full_run[0]  # the slow tests' tiny HalfCheetah run (conftest.py): the expert of the whole pipeline


@pytest.fixture(scope="module")
def mbmf_run(mb_run):
  rows = mbmf.run_stages(mb_run, TINY)
  return mb_run / "mbmf", rows


@pytest.fixture(scope="module")
def distill_run(sled_trained):
  """The distillation stage alone on the sled's run (cloning + a DAgger round labelled by the MPC
  expert, conftest.py): the default suite's MB-MF path; the PPO stages' hand-off is
  test_ppo_starts_from_the_given_parameters. (distill dir, rows, run dir, run config)"""
  run, result, out, rows = sled_trained
  return out, rows, run, result.config


@pytest.mark.slow  # two brax PPO compilations (MB-MF and MF): ~100 s on the 2-core CPU
def test_mbmf_writes_every_stage(mbmf_run):
  out, rows = mbmf_run
  stages = [r["stage"] for r in rows]
  assert stages.count("mb") == TINY_MB.iterations + 1
  assert stages.count("distill") == TINY.distill.dagger_rounds + 1
  assert stages.count("ppo") == TINY.ppo.num_evals and stages.count("mf") == TINY.ppo.num_evals
  for name in ("config.json", "metrics.csv", "mbmf.png", "distill", "ppo", "mf"):
    assert (out / name).exists(), name
  assert configs.MBMFConfig.from_dict(json.loads((out / "config.json").read_text())) == TINY
  T = TINY_MB.env.episode_length
  mb_steps = T * (TINY_MB.data.random_episodes + TINY_MB.iterations * TINY_MB.data.mpc_episodes)
  distill_rows = [r for r in rows if r["stage"] == "distill"]
  assert distill_rows[0]["env_steps"] == mb_steps
  # the last 3 iterations' MPC episodes, then two DAgger episodes labelled by the MPC expert
  assert distill_rows[0]["samples"] == 3 * TINY_MB.data.mpc_episodes * T
  assert distill_rows[1]["samples"] == distill_rows[0]["samples"] + 2 * T
  ppo_rows = [r for r in rows if r["stage"] == "ppo"]
  (critic_row,) = [r for r in rows if r["stage"] == "critic"]  # the value fitted on 2 episodes of the policy
  assert critic_row["samples"] == 2 * T and np.isfinite(critic_row["explained_variance"])
  # MB + DAgger + the critic's episodes first
  assert ppo_rows[0]["env_steps"] == critic_row["env_steps"] == mb_steps + 2 * T + 2 * T
  assert ppo_rows[0]["ppo_steps"] == 0
  assert ppo_rows[-1]["ppo_steps"] == finetune.brax_steps(TINY.ppo)  # what brax rounds num_timesteps up to
  assert all(np.isfinite(r["return_mean"]) for r in rows if r["stage"] != "critic")  # the critic row: its fit
  # One evaluator: PPO's first evaluation (before any update) scores the distilled policy it starts
  # from exactly as distillation did, episode for episode.
  (chosen,) = [r for r in distill_rows if r["chosen"]]
  columns = ("return_mean", "return_std", "return_min", "return_max", "return_median", "eval_episodes")
  assert {k: ppo_rows[0][k] for k in columns} == {k: chosen[k] for k in columns}
  for r in rows:
    if r["stage"] not in ("mb", "critic"):
      assert r["return_min"] <= r["return_q25"] <= r["return_median"] <= r["return_q75"] <= r["return_max"]
  assert all(r["eval_episodes"] == TINY.eval_episodes for r in rows if r["stage"] not in ("mb", "critic"))


def test_distilled_checkpoint_holds_the_policy_and_its_rows(distill_run):
  out, rows, _, mb = distill_run
  assert [r["stage"] for r in rows].count("distill") == TINY.distill.dagger_rounds + 1
  like = mbmf_dir.abstract_params(mb.env, TINY)
  ckpt = Checkpointer(out / "distill")
  try:
    params, meta = ckpt.restore(ckpt.latest_step(), like)
  finally:
    ckpt.close()
  assert isinstance(params, distill.PolicyParams)
  assert [r["stage"] for r in meta["rows"]] == ["expert", "distill", "distill"]
  # two DAgger episodes, each ended by leaving the rail or at the episode's end
  assert 2 <= meta["dagger_steps"] <= 2 * mb.env.episode_length
  # PPO starts from the best round's policy, not the last one's.
  rounds = meta["rows"][1:]
  chosen = [r for r in rounds if r["chosen"]]
  assert len(chosen) == 1 and chosen[0]["return_mean"] == max(r["return_mean"] for r in rounds)
  expert_return = meta["rows"][0]["return_mean"]
  assert all(r["expert_fraction"] == pytest.approx(r["return_mean"] / expert_return) for r in rounds)
  # The stages' evaluator, run again on the chosen policy, gives the row's figures (same start states).
  env = envs.make_env(mb.env)
  nets = distill.make_networks(TINY.distill, envs.observation_size(env), env.action_size)
  evaluate = jax.jit(evaluator.make_evaluator(env, nets, mb.env.episode_length, TINY.eval_episodes))
  again = reporting.return_columns(evaluate(params, evaluator.eval_key(TINY))[0])
  assert again == {k: chosen[0][k] for k in again} and again["eval_episodes"] == TINY.eval_episodes


def test_return_columns_carry_the_quartiles():
  # A two-humped spread (falls and fast runs), whose mean no episode is near.
  row = reporting.return_columns([-400.0, -300.0, 4000.0, 4100.0, 4200.0])
  keys = ("return_min", "return_q25", "return_median", "return_q75", "return_max")
  assert [row[k] for k in keys] == [-400.0, -300.0, 4000.0, 4100.0, 4200.0]
  assert row["return_mean"] == pytest.approx(2320.0) and row["eval_episodes"] == 5


def _dagger_setup(distill_run, planner: str):
  """The sled's expert (its planner replaced by a small CEM for `planner` = 'cem'), a random policy,
  and the evaluator's two episodes of it."""
  _, _, run, mb = distill_run
  expert = mbmf.Expert(run)
  if planner == "cem":  # a planner whose next plan reads the state the last one left
    expert.config = configs.replace(expert.config, **{"planner": "cem", "planner.num_candidates": 16})
  env = envs.make_env(mb.env)
  nets = distill.make_networks(TINY.distill, envs.observation_size(env), env.action_size)
  params = distill.init_params(nets, envs.observation_size(env), jax.random.PRNGKey(0))
  key = jax.random.PRNGKey(7)
  ev = jax.jit(evaluator.make_evaluator(env, nets, mb.env.episode_length, 2))(params, key)
  return expert, env, nets, params, key, ev


def _labelled(expert, nets, params, key, ev, starts, **kw) -> dict:
  """{start: labels} of DAgger rollouts, each checked to run the policy exactly as the evaluator."""
  out = {}
  for start in starts:
    ev_d, labels = jax.jit(expert.make_dagger_rollout(nets, 2, start=start, **kw))(params, key)
    np.testing.assert_array_equal(np.asarray(ev_d.obs), np.asarray(ev.obs))
    np.testing.assert_array_equal(np.asarray(ev_d.returns), np.asarray(ev.returns))
    assert labels.shape == ev.obs.shape[:2] + (1,) and np.all(np.abs(np.asarray(labels)) <= 1.0)
    out[start] = np.asarray(labels)
  return out


@pytest.mark.slow  # two labelling rollouts of their own; the fixture's DAgger round labels by default
def test_dagger_labels_follow_the_policys_own_episodes(distill_run):
  """The DAgger rollout runs the policy exactly as the evaluator does (labelling changes no step),
  its labels are the planner's actions in the box, and a label planned from the policy's own
  sequence differs from one warm started from the last plan from the first step on."""
  expert, _, nets, params, key, ev = _dagger_setup(distill_run, "cem")
  labelled = _labelled(expert, nets, params, key, ev, ("warm", "policy"))
  assert not np.array_equal(labelled["warm"][0], labelled["policy"][0])


@pytest.mark.slow  # eight rollout compilations: ~80 s on the 2-core CPU
def test_dagger_label_starts_and_the_expert_on_the_evaluators_episodes(distill_run):
  """Random shooting reads no start (its three label starts agree); CEM's warm and cold labels
  agree on the first plan only; a DAgger rollout that executes every warm label is the expert's
  own MPC on the evaluator's start states."""
  expert, _, nets, params, key, ev = _dagger_setup(distill_run, "rs")
  rs = _labelled(expert, nets, params, key, ev, configs.LABEL_STARTS)
  np.testing.assert_array_equal(rs["warm"], rs["cold"])
  np.testing.assert_array_equal(rs["policy"], rs["cold"])
  expert, _, nets, params, key, ev = _dagger_setup(distill_run, "cem")
  cem = _labelled(expert, nets, params, key, ev, ("warm", "cold"))
  np.testing.assert_array_equal(cem["warm"][0], cem["cold"][0])
  assert not np.array_equal(cem["warm"], cem["cold"])
  mpc = jax.jit(expert.make_mpc_evaluator(2))(key)
  np.testing.assert_array_equal(np.asarray(mpc.obs[0]), np.asarray(ev.obs[0]))
  expert_run, _ = jax.jit(expert.make_dagger_rollout(nets, 2, start="warm", beta=1.0))(params, key)
  np.testing.assert_allclose(np.asarray(expert_run.returns), np.asarray(mpc.returns), rtol=1e-4, atol=1e-3)
  np.testing.assert_allclose(np.asarray(expert_run.obs), np.asarray(mpc.obs), rtol=1e-4, atol=1e-3)


def test_the_latest_mpc_data_of_a_terminating_body_is_its_last_iterations_rows():
  """D_RL keeps only the steps an episode lived: the last N iterations are the rows that their real
  steps added, not N full-length episodes' worth (which would reach into earlier iterations)."""
  from types import SimpleNamespace

  from mbrl_jax.expert import Expert

  rows = np.arange(100)  # D_RL's rows in the order they came: 30, 25 and 40 live steps by iteration
  d = SimpleNamespace(size=95, cursor=95, capacity=100, obs=rows, action=rows, is_val=rows % 2 == 0)
  config = SimpleNamespace(data=SimpleNamespace(mpc_episodes=1), env=SimpleNamespace(episode_length=50))
  history = [{"real_steps": s} for s in (1000, 1030, 1055, 1095)]
  fake = SimpleNamespace(state=SimpleNamespace(d_rl=d), config=config, history=history, iteration=3)
  np.testing.assert_array_equal(Expert.latest_mpc_data(fake, 1)[0], np.arange(55, 95))
  np.testing.assert_array_equal(Expert.latest_mpc_data(fake, 2)[0], np.arange(30, 95))
  np.testing.assert_array_equal(Expert.latest_mpc_data(fake, 9)[0], np.arange(95))  # all there is
  fake.history = [{}] * 4  # no real steps recorded: full-length episodes, at most D_RL's size
  np.testing.assert_array_equal(Expert.latest_mpc_data(fake, 1)[0], np.arange(45, 95))


def test_averaged_labels_are_less_noisy_than_one_plan(distill_run):
  """label_samples plans per label: two labellings of the same states (other keys) differ less."""
  _, _, run, _ = distill_run
  expert = mbmf.Expert(run)
  obs = expert.latest_mpc_data(1)[0][:32]
  gap = {}
  for samples in (1, 8):
    labels = jax.jit(expert.make_labeler(samples))
    a, b = labels(obs, jax.random.PRNGKey(0)), labels(obs, jax.random.PRNGKey(1))
    assert a.shape == (32, 1) and np.all(np.abs(np.asarray(a)) <= 1.0)
    gap[samples] = float(jnp.mean(jnp.square(a - b)))
  assert gap[8] <= 0.5 * gap[1] + 1e-9, gap  # the mean of 8 draws: 1/8 of one draw's variance


def test_relabelling_goes_in_chunks_with_the_labels_rounds(distill_run, monkeypatch, tmp_path):
  """`distill.relabel` labels the states chunk by chunk (the last one padded), each chunk as the
  labeller labels it alone with its folded key, with `label_iterations` CEM rounds per plan."""
  expert, *_ = _dagger_setup(distill_run, "cem")
  obs = expert.latest_mpc_data(1)[0][:7]
  monkeypatch.setattr(dagger, "RELABEL_CHUNK", 3)
  dc = configs.replace(TINY, **{"distill.relabel": True, "distill.label_iterations": 1}).distill
  key = jax.random.PRNGKey(3)
  with captured_logs() as logs:
    got = np.asarray(dagger.relabel(expert, dc, obs, key))
  assert got.shape == (7, 1) and any("relabelled 7/7 states" in line for line in logs)
  one_round = jax.jit(expert.make_labeler(iterations=1))
  np.testing.assert_allclose(got[3:6], one_round(obs[3:6], jax.random.fold_in(key, 1)), rtol=1e-5, atol=1e-6)
  padded = jnp.concatenate([obs[6:], obs[6:], obs[6:]])
  np.testing.assert_allclose(got[6:], one_round(padded, jax.random.fold_in(key, 2))[:1], rtol=1e-5, atol=1e-6)
  own_rounds = np.asarray(jax.jit(expert.make_labeler())(obs[:3], jax.random.fold_in(key, 0)))
  assert not np.allclose(got[:3], own_rounds)  # the run's own rounds plan otherwise
  # label_candidates replaces the planner's sequences per round (16 in the expert's CEM)
  few = configs.replace(TINY, **{"distill.relabel": True, "distill.label_iterations": 1, "distill.label_candidates": 4})
  four = np.asarray(dagger.relabel(expert, few.distill, obs[:3], key))
  want = jax.jit(expert.make_labeler(iterations=1, candidates=4))(obs[:3], jax.random.fold_in(key, 0))
  np.testing.assert_allclose(four, want, rtol=1e-5, atol=1e-6)
  assert not np.allclose(four, got[:3])
  with pytest.raises(configs.ConfigError) as e:  # CEM's elites need 2 candidates: the field set says so
    expert.model_planner(candidates=1)
  assert e.value.field == "distill.label_candidates" and "elites" in e.value.message
  # With an OUT, an interruption after chunk 2 keeps its 6 labels, and the next call goes on from
  # them to the labels of an uninterrupted call; another key starts afresh.
  checks = []

  def interrupt_after_two():
    checks.append(1)
    if len(checks) == 2:
      raise interrupts.Interrupted(signal.SIGTERM, "relabelling")

  monkeypatch.setattr(dagger.interrupts, "check", interrupt_after_two)
  with pytest.raises(interrupts.Interrupted):
    dagger.relabel(expert, dc, obs, key, tmp_path)
  assert np.load(mbmf_dir.relabelled_path(tmp_path))["labels"].shape == (6, 1)
  with captured_logs() as logs:
    np.testing.assert_array_equal(dagger.relabel(expert, dc, obs, key, tmp_path), got)
  assert any("goes on from 6/7 states" in line for line in logs) and len(checks) == 3
  with captured_logs() as logs:  # every chunk kept: nothing planned again
    np.testing.assert_array_equal(dagger.relabel(expert, dc, obs, key, tmp_path), got)
  assert any("goes on from 7/7 states" in line for line in logs) and len(checks) == 3
  with captured_logs() as logs:
    dagger.relabel(expert, dc, obs, jax.random.PRNGKey(4), tmp_path)
  assert any("starts afresh" in line for line in logs) and len(checks) == 6


def test_an_interrupted_relabelling_goes_on_where_it_stopped(distill_run, tmp_path, monkeypatch):
  """`mbmf --stages distill` with `distill.relabel`, stopped by a signal after its first chunk,
  keeps that chunk's labels; the same call again plans only the rest, and once the distillation
  has committed the chunk file is gone."""
  _, _, run, _ = distill_run
  m = mbmf.Expert(run).latest_mpc_data(TINY.distill.last_iterations)[0].shape[0]
  monkeypatch.setattr(dagger, "RELABEL_CHUNK", m // 2 + 1)  # two chunks
  config = configs.replace(
    TINY, **{"distill.relabel": True, "distill.dagger_rounds": 0, "distill.evaluate_expert": False}
  )

  def stop(*_):
    raise interrupts.Interrupted(signal.SIGINT, "relabelling")

  monkeypatch.setattr(dagger.interrupts, "check", stop)
  with pytest.raises(interrupts.Interrupted):
    mbmf.run_stages(run, config, ("distill",), tmp_path)
  assert np.load(mbmf_dir.relabelled_path(tmp_path))["labels"].shape[0] == m // 2 + 1
  monkeypatch.setattr(dagger.interrupts, "check", lambda *_: None)
  with captured_logs() as logs:
    (row,) = [r for r in mbmf.run_stages(run, config, ("distill",), tmp_path) if r["stage"] == "distill"]
  assert any(f"goes on from {m // 2 + 1}/{m} states" in line for line in logs)
  assert sum("relabelled" in line and "states (" in line for line in logs) == 1  # the second chunk alone
  assert row["samples"] == m and not mbmf_dir.relabelled_path(tmp_path).exists()


def test_distillation_keeps_its_data_and_a_later_one_goes_on_from_it(distill_run, tmp_path):
  """OUT/labels/roundK.npz holds the data that round K fitted (the last round's file alone stays)
  and the real steps of its DAgger rounds; `distill.labels_from` starts another distillation from
  it (no labelling again, those steps counted) and refuses, by the field and before any file, a
  missing or broken file, another body's data and another expert's."""
  out, rows, run, _ = distill_run
  expert = mbmf.Expert(run)
  last = mbmf_dir.labels_path(out, TINY.distill.dagger_rounds)
  assert sorted(p.name for p in (out / mbmf_dir.LABELS).iterdir()) == [last.name]
  obs, actions, is_val, meta = mbmf_dir.load_labels(last, expert)
  rounds = [r for r in rows if r["stage"] == "distill"]
  assert obs.shape[0] == actions.shape[0] == is_val.shape[0] == rounds[-1]["samples"]
  assert meta["round"] == TINY.distill.dagger_rounds and meta["expert_dir"] == str(run)
  assert meta["dagger_steps"] == rounds[-1]["env_steps"] - rounds[0]["env_steps"] > 0
  again = configs.replace(
    TINY, **{"distill.labels_from": str(last), "distill.dagger_rounds": 0, "distill.evaluate_expert": False}
  )
  (row,) = mbmf.run_stages(run, again, stages=("distill",), out=tmp_path / "again")[-1:]
  assert (row["round"], row["samples"], row["env_steps"]) == (0, obs.shape[0], rounds[-1]["env_steps"])
  copy = mbmf_dir.load_labels(mbmf_dir.labels_path(tmp_path / "again", 0), expert)
  np.testing.assert_array_equal(copy[0], obs)
  np.testing.assert_array_equal(copy[1], actions)
  assert copy[3]["dagger_steps"] == meta["dagger_steps"] and copy[3]["labels_from"] == again.distill.labels_from
  other_expert = {**meta["expert"], "iteration": meta["expert"]["iteration"] + 1}
  bad = {}
  for name, changed in (("body", {"env": "hopper"}), ("expert", {"expert": other_expert})):
    bad[name] = mbmf_dir.save_labels(tmp_path / name, 0, obs, actions, is_val, {**meta, **changed})
  (tmp_path / "broken.npz").write_bytes(b"PK not a zip")
  for path, says in (
    (tmp_path / "missing.npz", "not distillation data"),
    (tmp_path / "broken.npz", "not distillation data"),
    (bad["body"], "holds hopper's data"),
    (bad["expert"], "labelled for another expert"),
  ):
    with pytest.raises(configs.ConfigError, match=says) as e:
      mbmf.run_stages(run, configs.replace(again, **{"distill.labels_from": str(path)}), ("distill",), tmp_path / "no")
    assert e.value.field == "distill.labels_from" and not (tmp_path / "no").exists()
  with pytest.raises(configs.ConfigError) as e:
    configs.replace(again, **{"distill.relabel": True})
  assert e.value.field == "distill.labels_from"


def test_the_label_planners_own_episodes_can_start_the_data(distill_run, tmp_path):
  """`distill.teacher_episodes`: the data starts from episodes of the label planner acting alone
  (each state's label is the action executed there), not from the expert's MPC episodes; their
  steps count as DAgger's, and the option refuses to be mixed with another start."""
  _, _, run, mb = distill_run
  expert = mbmf.Expert(run)
  config = configs.replace(
    TINY, **{"distill.teacher_episodes": 2, "distill.dagger_rounds": 0, "distill.evaluate_expert": False}
  )
  with captured_logs() as logs:
    _, rows, steps = dagger.distill(expert, config, out=tmp_path)
  assert any("the label planner's own 2 episodes: return" in line for line in logs)
  env = envs.make_env(mb.env)  # the same rollout, keyed as distill keys it
  nets = distill.make_networks(config.distill, envs.observation_size(env), env.action_size)
  init_key, key = jax.random.split(jax.random.PRNGKey(config.seed))
  teacher_key = jax.random.split(key, 3)[0]
  params = distill.init_params(nets, envs.observation_size(env), init_key)
  ev, labels = jax.jit(expert.make_dagger_rollout(nets, 2, beta=1.0))(params, teacher_key)
  alive = np.asarray(ev.alive)  # the sled's episodes end when it leaves its track
  n = int(alive.sum())
  (row,) = rows
  assert (row["samples"], steps, row["env_steps"]) == (n, n, expert.env_steps + n) and n > 1
  obs, actions, _, meta = mbmf_dir.load_labels(mbmf_dir.labels_path(tmp_path, 0), expert)
  assert meta["teacher_episodes"] == 2 and meta["dagger_steps"] == n
  np.testing.assert_array_equal(obs, np.asarray(ev.obs)[alive])
  np.testing.assert_array_equal(actions, np.asarray(labels)[alive])
  for other in ({"distill.relabel": True}, {"distill.labels_from": "round0.npz"}):
    with pytest.raises(configs.ConfigError) as e:
      configs.replace(config, **other)
    assert e.value.field == "distill.teacher_episodes" and "must be unset" in e.value.message


def test_action_noise_moves_the_states_and_leaves_the_labels_noiseless(distill_run):
  """`distill.action_noise` (DART): the executed actions get clipped Gaussian noise, so the episode
  leaves the noiseless one's path, while each label is still the planner's plan of its state."""
  _, _, run, mb = distill_run
  expert = mbmf.Expert(run)
  env = envs.make_env(mb.env)
  nets = distill.make_networks(TINY.distill, envs.observation_size(env), env.action_size)
  params = distill.init_params(nets, envs.observation_size(env), jax.random.PRNGKey(0))
  key = jax.random.PRNGKey(3)
  (ev, labels), (noisy, noisy_labels) = (
    jax.jit(expert.make_dagger_rollout(nets, 2, beta=1.0, noise=noise))(params, key) for noise in (0.0, 0.5)
  )
  np.testing.assert_array_equal(noisy.obs[0], ev.obs[0])  # the same starts and keys: the same first plan
  np.testing.assert_allclose(noisy_labels[0], labels[0], atol=1e-6)
  assert np.max(np.abs(np.asarray(noisy.obs[1] - ev.obs[1]))) > 1e-3  # the noisy action moved the state
  low, high = envs.action_bounds(env)
  assert np.all((np.asarray(noisy_labels) >= low - 1e-6) & (np.asarray(noisy_labels) <= high + 1e-6))
  with pytest.raises(configs.ConfigError) as e:
    configs.replace(TINY, **{"distill.action_noise": -0.1})
  assert e.value.field == "distill.action_noise"


def test_pitch_limit_shapes_the_label_planners_objective(distill_run, monkeypatch, tmp_path):
  """`distill.label_pitch_limit`: the label planner's objective loses the penalty per radian of
  pitch past the limit (either way), is the run's own inside it, and so changes a tipping state's
  label; the fields are checked, and a body without a pitch entry is refused under the field."""
  _, _, run, mb = distill_run
  expert = mbmf.Expert(run)
  with pytest.raises(configs.ConfigError) as e:  # the sled has no pitch entry
    expert.model_planner(pitch=(0.5, 10.0))
  assert e.value.field == "distill.label_pitch_limit"
  with pytest.raises(configs.ConfigError) as e:  # mbmf refuses it before writing anything
    mbmf.run_stages(run, configs.replace(TINY, **{"distill.label_pitch_limit": 0.5}), ("distill",), tmp_path / "o")
  assert e.value.field == "distill.label_pitch_limit" and not (tmp_path / "o").exists()
  # the sled's position as its "pitch", so that its planner can be told to keep near 0
  monkeypatch.setitem(envs.REGISTRY, mb.env.name, envs.REGISTRY[mb.env.name]._replace(pitch_index=0))
  base, shaped = envs.get_objective_fn(mb.env), expert._objective((0.1, 10.0))
  assert expert._objective(None) is None
  obs = jnp.array([[0.05, 0.0], [0.2, 0.0], [-0.3, 0.0]])
  action = jnp.full((3, 1), 0.3)
  np.testing.assert_allclose(
    shaped(obs, action, obs), base(obs, action, obs) - 10.0 * jnp.array([0.0, 0.1, 0.2]), atol=1e-6
  )
  key = jax.random.PRNGKey(0)
  plain, upright = (jax.jit(expert.make_labeler(pitch=p))(obs, key) for p in (None, (0.01, 1e3)))
  assert np.max(np.abs(np.asarray(plain - upright))) > 1e-3
  assert envs.get_pitch_index("swimmer") is None and envs.get_pitch_index("halfcheetah") == 1
  for field, value in (("label_pitch_limit", 0.0), ("label_pitch_penalty", -1.0)):
    with pytest.raises(configs.ConfigError) as e:
      configs.replace(TINY, **{f"distill.{field}": value})
    assert e.value.field == f"distill.{field}"


def test_several_fits_keep_the_one_best_on_their_own_episodes(distill_run, tmp_path):
  """`distill.fits`: the round's fits differ, the one kept scores the best of them on the selection
  episodes (their own start states, not the evaluator's), and the field is checked."""
  out, _, run, mb = distill_run
  expert = mbmf.Expert(run)
  fields = {"distill.fits": 3, "distill.select_episodes": 2, "distill.dagger_rounds": 0}
  labels = str(mbmf_dir.labels_path(out, TINY.distill.dagger_rounds))
  config = configs.replace(TINY, **fields, **{"distill.labels_from": labels, "distill.evaluate_expert": False})
  with captured_logs() as logs:
    params, (row,), steps = dagger.distill(expert, config, out=tmp_path)
  (line,) = [line for line in logs if "the fits on the selection episodes" in line]
  fits = [float(r) for r in line.split("episodes: ")[1].split(" (")[0].split(", ")]
  assert len(fits) == 3 and len(set(fits)) > 1  # their own initial parameters and minibatches
  env = envs.make_env(mb.env)
  nets = distill.make_networks(config.distill, envs.observation_size(env), env.action_size)
  select = jax.jit(evaluator.make_evaluator(env, nets, mb.env.episode_length, 2))
  kept = float(np.mean(select(params, evaluator.select_key(config)).returns))
  np.testing.assert_allclose([kept, row["select_return"]], max(fits), atol=0.051)  # the log rounds to 0.1
  assert not np.array_equal(evaluator.select_key(config), evaluator.eval_key(config))
  # the 3 x 2 selection episodes are real steps, counted after the labels' own
  data_steps = mbmf_dir.load_labels(labels, expert)[3]["dagger_steps"]
  assert data_steps < steps <= data_steps + 3 * 2 * mb.env.episode_length
  assert row["env_steps"] == expert.env_steps + steps
  # a labels file carries the selections that chose its data, and a distillation from it counts them
  assert mbmf_dir.load_labels(mbmf_dir.labels_path(tmp_path, 0), expert)[3]["select_steps"] == 0
  obs, actions, is_val, meta = mbmf_dir.load_labels(labels, expert)
  first = dagger._first_data(
    expert, None, config.distill, None, (obs, actions, is_val, {**meta, "select_steps": 7}), 0, None
  )
  assert first[1] == (meta["dagger_steps"], 7)
  for field, bad in (("fits", 0), ("select_episodes", 0)):
    with pytest.raises(configs.ConfigError) as e:
      configs.replace(config, **{f"distill.{field}": bad})
    assert e.value.field == f"distill.{field}"


def test_clone_drift_compares_the_clone_with_plans_on_three_sets_of_states(distill_run, monkeypatch):
  """experiments/clone_drift.py: the evaluator's returns as the distill rows give them, and per set
  of states finite rows; the reference states (the expert's own, or a labels file's held-out ones)
  lie at distance 0 from themselves."""
  out, rows, run, _ = distill_run
  monkeypatch.syspath_prepend(str(ROOT / "experiments"))
  import clone_drift

  returns, drift = clone_drift.drift_rows(mbmf.Expert(run), out, None, jax.random.PRNGKey(0))
  chosen = [r for r in rows if r["stage"] == "distill" and r["chosen"]]
  assert returns.shape == (TINY.eval_episodes,) and abs(float(returns.mean()) - chosen[0]["return_mean"]) < 1e-3
  assert len(drift) == 3 and all(np.isfinite(list(r.values())).all() for r in drift.values())
  assert list(drift.values())[0]["nearest_sq_distance"] == 0.0
  # A labels file's held-out states as the reference set, each set capped at 2 states.
  (labels,) = sorted((out / "labels").glob("round*.npz"))
  _, capped = clone_drift.drift_rows(mbmf.Expert(run), out, None, jax.random.PRNGKey(0), labels=labels, states=2)
  first = next(iter(capped))
  assert first.startswith(labels.name) and capped[first]["nearest_sq_distance"] == 0.0
  assert all(r["states"] == 2 and r["two_plans_mse"] >= 0.0 for r in capped.values())


def test_evaluate_clone_scores_the_chosen_round_as_distillation_did(distill_run, monkeypatch):
  """experiments/evaluate_clone.py: the saved policy on the evaluator's own episodes scores what the
  chosen distill row says; another evaluator seed draws other start states."""
  out, rows, _, _ = distill_run
  monkeypatch.syspath_prepend(str(ROOT / "experiments"))
  import evaluate_clone

  (chosen,) = [r for r in rows if r["stage"] == "distill" and r["chosen"]]
  row = evaluate_clone.score(out, "distill", TINY.eval_episodes, None)
  assert row["eval_seed"] == TINY.seed and abs(row["return_mean"] - chosen["return_mean"]) < 1e-3
  other = evaluate_clone.score(out, "distill", TINY.eval_episodes, TINY.seed + 1)
  assert other["eval_seed"] == TINY.seed + 1 and other["return_mean"] != row["return_mean"]
  with pytest.raises(configs.ConfigError) as e:
    evaluate_clone.score(out, "mf", TINY.eval_episodes, None)  # the fixture ran no MF stage
  assert e.value.field == "policy"


def test_upside_down_reads_the_pitch_and_refuses_another_body(distill_run, monkeypatch):
  """experiments/upside_down.py: upside down is a pitch whose cosine is below 0 (a whole turn is
  upright again); a policy of another body than HalfCheetah is refused by its flag."""
  monkeypatch.syspath_prepend(str(ROOT / "experiments"))
  import upside_down

  pitch = np.array([0.0, 1.0, 2.0, np.pi, -2.5, 2 * np.pi])
  assert upside_down.upside_down(pitch).tolist() == [False, False, True, True, True, False]
  with pytest.raises(SystemExit, match="--policy: .* is sled's"):
    upside_down.policy_rows(distill_run[0], 1)
  with pytest.raises(SystemExit, match="--policy: .* is sled's"):
    upside_down.evaluator_summary(distill_run[0], 2, 0)


def test_upside_down_reads_the_label_planners_episodes_step_by_step(tmp_path, monkeypatch):
  """The teacher's episodes of a labels file are stored step by step (row t * E + e); each one's
  first upside-down step and velocity come back; a file whose data started elsewhere, or another
  body's, has none."""
  monkeypatch.syspath_prepend(str(ROOT / "experiments"))
  import upside_down

  obs = np.zeros((6, 2, 17), np.float32)  # [T, E, O]: episode 1 turns over at step 4
  obs[4:, 1, 1] = np.pi
  obs[:, :, 8] = [[4.0, 1.5]]
  cases = {  # meta -> the teacher episodes read back
    "teacher": ({"env": "halfcheetah", "teacher_episodes": 2, "labels_from": None}, 2),
    "expert": ({"env": "halfcheetah", "teacher_episodes": 0}, 0),
    "hopper": ({"env": "hopper", "teacher_episodes": 2, "labels_from": None}, 0),
  }
  for name, (meta, want) in cases.items():
    np.savez(tmp_path / f"{name}.npz", obs=np.concatenate([obs.reshape(12, 17), obs[0]]), meta=json.dumps(meta))
    assert len(upside_down.teacher_rows(tmp_path / f"{name}.npz", 6)) == want
  assert [
    (r["upside_down"], r["first_upside_down"], r["velocity"])
    for r in upside_down.teacher_rows(tmp_path / "teacher.npz", 6)
  ] == [
    (False, 6, 4.0),
    (True, 4, 1.5),
  ]


@pytest.mark.slow  # the whole pipeline's fixture
def test_a_stage_asked_alone_writes_every_committed_stages_rows(mbmf_run, mb_run):
  """`mbmf --stages mf` where distill and ppo committed before: metrics.csv keeps their rows (the
  seed study runs one stage per call and reads the file after the last)."""
  out, rows = mbmf_run
  again = mbmf.run_stages(mb_run, TINY, stages=("mf",), out=out)
  drop = lambda rows: [{k: v for k, v in r.items() if k != "time_s"} for r in rows]  # noqa: E731
  np.testing.assert_equal(drop(again), drop(rows))  # NaN where a share of the expert means nothing
  assert [r["stage"] for r in reporting.read_metrics_csv(out / "metrics.csv")] == [r["stage"] for r in rows]


def test_finished_stages_are_reused_and_other_configs_refused(distill_run):
  out, rows, run, _ = distill_run
  with captured_logs() as logs:
    again = mbmf.run_stages(run, TINY, stages=("distill",), out=out)
  assert sum("reusing" in line for line in logs) == 1
  assert [r["return_mean"] for r in again] == [r["return_mean"] for r in rows]
  with pytest.raises(ValueError, match="another MB-MF config"):
    mbmf.run_stages(run, configs.replace(TINY, seed=1), stages=("distill",), out=out)


def test_a_rerun_of_the_experts_config_goes_on_from_the_run_distilled(distill_run, tmp_path):
  """expert.json records the expert's returns and what the later stages read of it: a rerun of its
  MB stage whose sums differ (another device; gpu.sh's mbmf task runs the sweep again on a fresh
  machine) goes on from the recorded run once distillation has committed, and replaces the record
  before; another expert is refused, as is a rerun where an older record lacks the MB rows."""
  out, _, run, _ = distill_run
  copy = tmp_path / "distill"
  shutil.copytree(out, copy, ignore=shutil.ignore_patterns(".lock"))
  path = copy / "expert.json"
  record = json.loads(path.read_text())
  assert len(record["returns"]) == len(record["mb_rows"]) == 2  # D_RAND's iteration and the sled run's one
  path.write_text(json.dumps({k: v for k, v in record.items() if k not in ("returns", "mb_rows")}))
  oldest = path.read_text()
  mbmf.run_stages(run, TINY, stages=("distill",), out=copy)  # the oldest form: reused, left as it is
  assert path.read_text() == oldest
  path.write_text(json.dumps({k: v for k, v in record.items() if k != "mb_rows"}))
  mbmf.run_stages(run, TINY, stages=("distill",), out=copy)  # returns, no MB rows: the same run, completed
  assert json.loads(path.read_text()) == record
  first = {**record["mb_rows"][0], "return_mean": 0.0}  # the run distilled from, as the rerun's MB rows are not
  path.write_text(
    json.dumps({**record, "returns": ["0"] + record["returns"][1:], "mb_rows": [first] + record["mb_rows"][1:]})
  )
  with captured_logs() as logs:
    rows = mbmf.run_stages(run, TINY, stages=("distill",), out=copy)
  assert any("go on from the run they were distilled from" in line for line in logs)
  assert rows[0] == first and reporting.read_metrics_csv(copy / "metrics.csv")[0]["return_mean"] == 0.0
  del record["mb_rows"]
  path.write_text(json.dumps({**record, "returns": ["0"] + record["returns"][1:]}))
  with pytest.raises(configs.ConfigError, match="older form"):
    mbmf.run_stages(run, TINY, stages=("distill",), out=copy)
  expert = mbmf.Expert(run)
  fresh = tmp_path / "fresh"  # no stage committed: the record becomes the rerun
  fresh.mkdir()
  (fresh / "config.json").write_text(TINY.to_json())
  (fresh / "expert.json").write_text(json.dumps({**record, "returns": ["0"] * 2}))
  assert mbmf_dir.prepare(fresh, TINY, expert, 0, ("distill",)) == expert.record(0)
  assert json.loads((fresh / "expert.json").read_text()) == expert.record(0)
  (fresh / "expert.json").write_text(json.dumps({**expert.record(0), "iteration": 0}))
  with pytest.raises(configs.ConfigError, match="another expert"):
    mbmf_dir.prepare(fresh, TINY, expert, 0, ("distill",))


def test_the_seed_study_distils_every_run_first(tmp_path, monkeypatch, capsys):
  """mbmf_seeds.py --time-limit distils every run before any run's later stages (distillation alone
  reads the MB directory), so that a call that runs the MB sweep again leaves every run distilled;
  a run whose distillation fails is reported once, still runs its MF, and the others go on."""
  monkeypatch.syspath_prepend(str(ROOT / "experiments"))
  import mbmf_seeds

  done, calls = {}, []

  def fake_mbmf(argv):  # commits the stages asked, fails run 2's distillation, and exits 3 when
    out = argv[argv.index("--out") + 1]  # asked for every stage (no metrics.csv to summarize here)
    stages = argv[argv.index("--stages") + 1 :] if "--stages" in argv else []
    calls.append((Path(out).name, *stages))
    if not stages or (out.endswith("run2") and "distill" in stages):
      return 3 if not stages else 2
    done.setdefault(out, set()).update(stages)
    return 0

  monkeypatch.setattr(mbmf_seeds.cli, "main", fake_mbmf)
  monkeypatch.setattr(mbmf_seeds.mbmf_dir, "committed_stages", lambda out: tuple(done.get(str(out), ())))
  done[str(tmp_path / "run1")] = {"distill"}
  argv = ["mbmf_seeds.py", str(tmp_path / "mb"), "--runs", "0", "1", "2", "--out", str(tmp_path), "--time-limit", "1e6"]
  monkeypatch.setattr(sys, "argv", argv)
  with pytest.raises(SystemExit) as e:
    mbmf_seeds.main()
  assert e.value.code == 3
  assert calls[:2] == [("run0", "distill"), ("run2", "distill")]  # run 1 had distilled
  assert calls[2:] == [("run0", "ppo"), ("run0", "mf"), ("run0",), ("run1", "ppo"), ("run1", "mf"), ("run1",), ("run2", "mf")]  # fmt: skip
  exited = [f"not finished: run {i}'s mbmf exited {c}" for i, c in ((0, 3), (1, 3))]
  waits = [
    "not finished: run 2's ppo stage waits for its distill stage, which failed (exit 2)",
    "not finished: run 2's mbmf exited 2",
  ]
  assert capsys.readouterr().out.splitlines() == exited + waits
  for distilled, code, says in ((False, 1, "2"), (True, 0, "")):  # gpu.sh's check: is the MB sweep needed?
    if distilled:
      done[str(tmp_path / "run2")].add("distill")
    monkeypatch.setattr(
      sys, "argv", ["mbmf_seeds.py", "--runs", "0", "1", "2", "--out", str(tmp_path), "--undistilled"]
    )
    with pytest.raises(SystemExit) as e:
      mbmf_seeds.main()
    assert e.value.code == code and capsys.readouterr().out.strip() == says


def test_an_mbmf_directory_goes_on_from_its_recorded_expert(distill_run, tmp_path, monkeypatch, capsys):
  """Given an MB-MF directory instead of the MB run, `mbmf` goes on in place from the expert that
  its expert.json records, without the run's checkpoints (a fresh machine, gpu.sh's mbmf task),
  once distillation has committed; so does the seed study without its MB directory."""
  out, rows, run, _ = distill_run
  study = tmp_path / "study"
  copy = study / "run0"
  shutil.copytree(out, copy, ignore=shutil.ignore_patterns(".lock", "metrics.csv", "mbmf.png"))
  assert mbmf_dir.output_of(copy, None) == copy and mbmf_dir.output_of(run, None) == run / "mbmf"
  again = api.run_mbmf(copy, TINY, stages=("distill",), run_index=0)
  assert (copy / "metrics.csv").read_text() == (out / "metrics.csv").read_text()
  assert len(again) == len(rows) and [r["stage"] for r in again] == [r["stage"] for r in rows]
  _, params = mbmf_dir.load_policy(copy, "distill")  # its env from the record: no run above it
  _, saved = mbmf_dir.load_policy(out, "distill")
  assert jax.tree.all(jax.tree.map(lambda a, b: np.array_equal(a, b), params, saved))
  for bad, field in (
    (dict(run_index=1), "run_index"),  # the record's run is 0
    (dict(out=tmp_path / "elsewhere"), "out"),  # in place only
  ):
    with pytest.raises(configs.ConfigError) as e:
      api.run_mbmf(copy, TINY, stages=("distill",), **bad)
    assert e.value.field == field
  assert not (tmp_path / "elsewhere").exists()  # refused before a lock made it
  with pytest.raises(configs.ConfigError, match="give the preset and options it was made with"):
    api.run_mbmf(copy, "cpu", stages=("mf",))
  (tmp_path / "mb" / "checkpoints").mkdir(parents=True)  # RUN/mbmf also excludes `mbmf RUN`
  shutil.copytree(copy, tmp_path / "mb" / "mbmf")
  with rundir.lock(tmp_path / "mb"), pytest.raises(rundir.Busy):
    api.run_mbmf(tmp_path / "mb" / "mbmf", TINY, stages=("distill",))
  monkeypatch.syspath_prepend(str(ROOT / "experiments"))
  import mbmf_seeds

  argv = ["mbmf_seeds.py", "--runs", "0", "--out", str(study), "--time-limit", "1", "--stage-s", "ppo=20", "mf=30"]
  monkeypatch.setattr(sys, "argv", argv)
  mbmf_seeds.main()  # distilled: the later stages would go on from the record, were there time
  said = [line.split(",")[0] for line in capsys.readouterr().out.splitlines()]
  assert said == ["not finished: run 0's ppo stage may take 20 s", "not finished: run 0's mf stage may take 30 s"]
  monkeypatch.setattr(sys, "argv", [*argv[:2], "0", "1", *argv[3:]])
  with pytest.raises(SystemExit):  # run 1 has not distilled: the MB directory is needed
    mbmf_seeds.main()
  assert "mb_dir: needed until every run has distilled (runs [1] have not" in capsys.readouterr().err
  fresh = tmp_path / "fresh"  # a record whose distillation has not committed: distill reads the run
  fresh.mkdir()
  for name in ("config.json", "expert.json"):
    shutil.copy(out / name, fresh / name)
  (fresh / "distill").mkdir()  # as an interrupted distillation leaves it: PPO would distil first
  for stages in (("distill",), ("ppo",)):
    with pytest.raises(configs.ConfigError, match="distill reads the MB run") as e:
      api.run_mbmf(fresh, TINY, stages=stages)
    assert e.value.field == "stages"
  (fresh / "expert.json").write_text("{}")
  with pytest.raises(configs.ConfigError, match="not an expert record") as e:
    api.run_mbmf(fresh, TINY, stages=("mf",))
  assert e.value.field == "run_dir"


def test_cli_mbmf_rejects_bad_input(tmp_path, capsys, distill_run, monkeypatch):
  run = distill_run[2]
  assert cli.main(["mbmf", str(tmp_path), "--out", str(run / "mbmf-cli")]) == cli.EXIT_USAGE
  assert "not a run directory" in capsys.readouterr().err
  assert cli.main(["mbmf", str(run), "--stages", "bogus"]) == cli.EXIT_USAGE
  assert "--stages" in capsys.readouterr().err
  assert cli.main(["mbmf", str(run), "--preset", "huge"]) == cli.EXIT_USAGE
  assert "--preset" in capsys.readouterr().err
  assert cli.main(["mbmf", str(run), "--num-envs", "3"]) == cli.EXIT_USAGE  # 32*8 not a multiple of 3
  assert "--num-envs" in capsys.readouterr().err
  for bad, said in (
    ("ppo.init_std=0", "argument --set: ppo.init_std: must be a number in [0.002, 10.0]"),
    (
      "ppo.learning_rate_schedule=cosine",
      "argument --set: ppo.learning_rate_schedule: must be one of none, adaptive_kl",
    ),
    ("critic.episodes=1", "argument --set: critic.episodes"),
    (
      "distill.label_iterations=5",
      "argument --set: distill.label_iterations: the run's planner (rs) has no iterations",
    ),
    ("distill.label_start=hot", "argument --set: distill.label_start: must be one of warm, cold, policy"),
    ("distill.label_candidates=0", "argument --set: distill.label_candidates: must be an integer >= 1"),
    ("distill.teacher_episodes=-1", "argument --set: distill.teacher_episodes: must be an integer >= 0"),
    ("critic.bogus=1", "argument --set: critic.bogus: is not a field of critic"),
  ):
    assert cli.main(["mbmf", str(run), "--set", bad]) == cli.EXIT_USAGE
    assert said in capsys.readouterr().err, bad
  missing = str(tmp_path / "labels" / "round2.npz")  # a path: --set would need it JSON-quoted
  assert cli.main(["mbmf", str(run), "--labels-from", missing, "--out", str(run / "mbmf-cli")]) == cli.EXIT_USAGE
  err = capsys.readouterr().err
  assert "--labels-from" in err and "is not distillation data" in err, err
  assert not (run / "mbmf-cli").exists()
  monkeypatch.chdir(tmp_path)  # a relative path: the config names the file itself, absolute
  assert cli.main(["mbmf", str(run), "--labels-from", "labels/round2.npz", "--out", str(run / "mbmf-cli")]) == 2
  assert f"{missing} is not distillation data" in capsys.readouterr().err


@pytest.mark.slow  # needs the PPO stage of the full pipeline
def test_render_a_stage_policy_through_the_cli(mbmf_run, mb_run, capsys):
  import os

  from mbrl_jax import render

  problem = render.check_gl()
  if problem:
    if os.environ.get("CI"):
      pytest.fail(problem)  # CI installs libosmesa6 (.ci/run): rendering must work there
    pytest.skip(problem)
  assert cli.main(["render", str(mb_run), "--policy", "ppo", "--steps", "6", "--width", "64", "--height", "48"]) == 0
  out = capsys.readouterr().out
  assert "ppo policy episode" in out
  import imageio.v2 as imageio

  frames = [f for f in imageio.get_reader(mb_run / "mbmf" / "videos" / "ppo.mp4")]
  assert len(frames) == 7 and frames[0].shape == (48, 64, 3)
  assert cli.main(["render", str(mb_run), "--policy", "mf", "--iteration", "1"]) == cli.EXIT_USAGE
  assert "--iteration" in capsys.readouterr().err


def test_seeds_compare_finds_the_steps_mf_needs_to_reach_mbmf(tmp_path):
  from mbrl_jax import reporting

  def rows(mf_returns):
    mb = [{"stage": "mb", "iteration": i, "env_steps": 1000 * (i + 1), "return_mean": 100.0 * i} for i in range(3)]
    ppo = [{"stage": "ppo", "env_steps": 3000 + s, "return_mean": 300.0 + s / 100} for s in (0, 1000, 2000)]
    mf = [{"stage": "mf", "env_steps": s, "return_mean": r} for s, r in zip((0, 6000, 12000), mf_returns)]
    return mb + ppo + mf

  table = mbmf_compare.compare({0: rows((0.0, 250.0, 310.0)), 1: rows((0.0, 100.0, 200.0))})
  assert table[0]["mbmf_start"] == 300.0 and table[0]["mbmf_start_steps"] == 3000
  assert table[0]["mf_steps_to_start"] == 12000 and table[0]["ratio"] == 4.0
  assert table[0]["mbmf_final"] == 320.0 and table[0]["mf_final"] == 310.0 and table[0]["mb_best"] == 200.0
  assert table[1]["mf_steps_to_start"] is None and table[1]["ratio_at_least"] == 4.0
  reporting.plot_mbmf_seeds(tmp_path / "f.png", {0: rows((0.0, 250.0, 310.0)), 1: rows((0.0, 100.0, 200.0))}, "t")
  assert (tmp_path / "f.png").stat().st_size > 0
  with pytest.raises(ValueError, match="ppo evaluations are"):  # a seed cut short is not truncated away
    short = [r for r in rows((0.0, 100.0, 200.0)) if r["env_steps"] != 5000 or r["stage"] != "ppo"]
    reporting.plot_mbmf_seeds(tmp_path / "g.png", {0: rows((0.0, 250.0, 310.0)), 1: short}, "t")


def test_mbmf_compare_reads_the_steps_mf_needs_off_the_seed_mean_curves(tmp_path, capsys):
  def rows(ppo_returns):
    mb = [{"stage": "mb", "iteration": 1, "env_steps": 36_000, "return_mean": 300.0}]
    ppo = [{"stage": "ppo", "env_steps": 36_000 + k * 100_000, "return_mean": r} for k, r in enumerate(ppo_returns)]
    mf = [
      {"stage": "mf", "env_steps": k * 100_000, "return_mean": r} for k, r in enumerate([-300.0, 100.0, 500.0, 700.0])
    ]
    return mb + ppo + mf

  by_seed = {0: rows([400.0, 500.0, 600.0]), 1: rows([400.0, 500.0, 800.0])}  # MB-MF mean: 400, 500, 700
  c = mbmf_compare.compare_curves(by_seed)
  reach = [p["mf_steps_to_reach"] for p in c["points"]]
  np.testing.assert_allclose(reach, [175_000, 200_000, 300_000])  # 400 lies 3/4 of the way from 100 to 500
  np.testing.assert_allclose([p["ratio"] for p in c["points"]], [175 / 36, 200 / 136, 300 / 236])
  assert c["mf_final"] == 700.0 and c["mbmf_steps_to_mf_final"] == 236_000
  np.testing.assert_allclose(c["fraction_of_mf_steps"], 236 / 300)
  assert c["clone"] == 400.0 and c["lowest_after_clone"] == 500.0
  dirs = []
  for seed, r in by_seed.items():
    (tmp_path / f"s{seed}").mkdir()
    reporting.write_metrics_csv(tmp_path / f"s{seed}" / "metrics.csv", r)
    dirs.append(str(tmp_path / f"s{seed}"))
  assert cli.main(["mbmf", "compare", *dirs]) == 0
  out = capsys.readouterr().out
  assert "| 36000 | 400.0 | 175000 | 4.86 |" in out and "0.79 of MF's 300000" in out
  assert cli.main(["mbmf", "compare", str(tmp_path)]) == 2  # no metrics.csv there: one line, exit 2
  assert "holds no metrics.csv" in capsys.readouterr().err
  # MF from other directories (one baseline for several experts): here a faster MF of 1 seed
  (tmp_path / "mf").mkdir()
  fast = [{"stage": "mf", "env_steps": k * 100_000, "return_mean": r} for k, r in enumerate([0.0, 800.0])]
  reporting.write_metrics_csv(tmp_path / "mf" / "metrics.csv", fast)
  c = api.compare_mbmf(dirs, mf_dirs=[tmp_path / "mf"])
  assert c["mf_seeds"] == 1 and c["mf_final"] == 800.0 and c["points"][0]["mf_steps_to_reach"] == 50_000
  assert cli.main(["mbmf", "compare", *dirs, "--mf", str(tmp_path / "mf"), "--plot", str(tmp_path / "c.png")]) == 0
  assert (tmp_path / "c.png").stat().st_size > 0
  assert "the mean over 2 seed(s) (MF's over 1 other directories)" in capsys.readouterr().out
  (tmp_path / "mf2").mkdir()  # MF of another budget: its evaluations fall at other steps
  reporting.write_metrics_csv(tmp_path / "mf2" / "metrics.csv", [{**r, "env_steps": 2 * r["env_steps"]} for r in fast])
  (tmp_path / "short").mkdir()  # a seed whose PPO stopped an evaluation early: no mean over the fewest
  reporting.write_metrics_csv(tmp_path / "short" / "metrics.csv", rows([400.0, 500.0]))
  (tmp_path / "longer-mb").mkdir()  # another MB preset before the same PPO: no band over the fewest
  reporting.write_metrics_csv(tmp_path / "longer-mb" / "metrics.csv", [*rows([400.0, 500.0, 600.0])[:1], *by_seed[0]])
  with pytest.raises(ValueError, match="evaluations by seed are"):
    mbmf_compare.compare_curves({0: by_seed[0], 1: rows([400.0, 500.0])})
  assert api.compare_mbmf([*dirs, tmp_path / "longer-mb"])["seeds"] == 3  # no plot: MB rows unread
  for dirs_, kw, field, says in (
    ([*dirs, tmp_path / "short"], {}, "dirs", "has 2 PPO evaluations"),
    ([*dirs, tmp_path / "longer-mb"], dict(plot=tmp_path / "c.png"), "dirs", "has 2 MB iterations"),
    ([tmp_path / "mf"], dict(mf_dirs=dirs), "dirs", "no ppo evaluations"),  # DIRS need PPO, --mf's MF
    (dirs, dict(mf_dirs=[tmp_path]), "mf", "holds no metrics.csv"),
    (dirs, dict(mf_dirs=[]), "mf", "at least one"),
    (dirs, dict(mf_dirs=[tmp_path / "mf", tmp_path / "mf"]), "mf", "given twice"),
    (dirs, dict(mf_dirs=[tmp_path / "mf", tmp_path / "mf2"]), "mf", "evaluates MF at"),
    (dirs, dict(plot=tmp_path / "no" / "c.png"), "plot", "is not a directory"),
  ):
    with pytest.raises(configs.ConfigError, match=says) as e:
      api.compare_mbmf(dirs_, **kw)
    assert e.value.field == field
  assert cli.main(["mbmf", "compare", *dirs, "--mf", str(tmp_path / "mf"), str(tmp_path / "mf2")]) == 2
  assert "--mf" in capsys.readouterr().err  # the CLI's line names the option


def test_brax_steps_is_what_brax_ran():
  # brax rounded the cpu preset's 500 000 up to 512 000 (the study's rows in docs/RESULTS.md) and a
  # --timesteps of 1000 up to 25 600 (a user's run): whole training steps per evaluation interval.
  cpu = configs.MBMF_PRESETS["cpu"]
  assert finetune.brax_steps(cpu.ppo) == 512_000
  assert finetune.brax_steps(configs.replace(cpu, **{"ppo.num_timesteps": 1000}).ppo) == 25_600


def test_the_seed_study_leaves_a_stage_that_would_not_fit(distill_run, tmp_path, monkeypatch, capsys):
  """experiments/mbmf_seeds.py --time-limit (gpu.sh's mbmf task, one device call at a time): a
  stage not yet committed starts only if its expected time fits in what is left, PPO only after
  its distillation; a committed one is skipped, and one left does not stop the others."""
  monkeypatch.syspath_prepend(str(ROOT / "experiments"))
  import mbmf_seeds

  out, _, run, _ = distill_run
  study = tmp_path / "study"
  argv = ["mbmf_seeds.py", str(run), "--runs", "0", "--out", str(study), "--time-limit", "1"]
  monkeypatch.setattr(sys, "argv", argv + ["--stage-s", "distill=10", "ppo=20", "mf=30"])
  mbmf_seeds.main()
  said = [line.split(",")[0] for line in capsys.readouterr().out.splitlines()]  # what is left varies
  assert said == [
    "not finished: run 0's distill stage may take 10 s",
    "not finished: run 0's ppo stage waits for its distill stage",
    "not finished: run 0's mf stage may take 30 s",
  ]
  assert sorted(p.name for p in study.iterdir()) == []  # nothing ran, and no `finished`
  shutil.copytree(out / "distill", study / "run0" / "distill")  # a committed distillation
  assert mbmf_dir.committed_stages(study / "run0") == ("distill",)
  mbmf_seeds.main()
  said = [line.split(",")[0] for line in capsys.readouterr().out.splitlines()]
  assert said == ["not finished: run 0's ppo stage may take 20 s", "not finished: run 0's mf stage may take 30 s"]
  assert not (study / "finished").exists()
  monkeypatch.setattr(sys, "argv", [*argv[:2], "--runs", "1", "0", *argv[4:], "--stage-s", "ppo=20", "mf=30"])
  with pytest.raises(SystemExit) as e:  # run 1 is not in the sled's run: refused, and run 0 still tried
    mbmf_seeds.main()
  said = [line.split(",")[0] for line in capsys.readouterr().out.splitlines()]
  assert said[0].startswith("mbrl-jax mbmf: ") and said[1:] == [  # the first: mbmf's line for run 1
    "not finished: run 1's ppo stage waits for its distill stage",  # which failed: its MF is still tried
    "not finished: run 1's mf stage may take 30 s",
    "not finished: run 1's mbmf exited 2",
    "not finished: run 0's ppo stage may take 20 s",
    "not finished: run 0's mf stage may take 30 s",
  ]
  assert e.value.code == cli.EXIT_USAGE and not (study / "finished").exists()
  for bad, said in (
    (["--time-limit", "0"], "--time-limit: must be > 0"),
    (["--stage-s", "sac=3"], "--stage-s: 'sac=3'"),
  ):
    monkeypatch.setattr(sys, "argv", argv + bad)
    with pytest.raises(SystemExit):
      mbmf_seeds.main()
    assert said in capsys.readouterr().err
