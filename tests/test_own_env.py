"""A body the user brings: tests/sled.py's env (a 1-D sled on a rail whose episode ends when it
leaves [-0.3, 0.3]), registered with `envs.register`, then one tiny iteration of run, sweep and
MB-MF's distillation on it (conftest.py's `sled_trained`; the README's "Your own env" section
follows the same steps); the run also checks what terminations do to a real pipeline: lengths,
real steps, datasets."""

import jax
import numpy as np
import pytest
from tiny_runs import SMALL

import mbrl_jax
from mbrl_jax import configs, envs, rollout


def test_an_own_env_runs_trains_and_distils(sled, sled_trained):
  config = sled
  env = envs.make_env(config.env)
  state = jax.jit(env.reset)(jax.random.PRNGKey(0))
  assert state.obs.shape == (2,) and envs.action_bounds(env)[0].tolist() == [-1.0]
  out, result, _, mbmf_rows = sled_trained
  rows = result.history
  assert [r["iteration"] for r in rows] == [0, 1]
  # terminations: random pushes leave the rail within the 50 steps; only real steps are counted
  assert rows[0]["episode_length_min"] < config.env.episode_length
  assert rows[0]["real_steps"] == rows[0]["d_rand_size"]
  steps = rows[1]["episode_length_mean"] * config.data.mpc_episodes
  assert rows[1]["real_steps"] == rows[0]["real_steps"] + steps and rows[1]["d_rl_size"] == steps
  # render's replay of that episode: its own steps only, and the return the run recorded
  from mbrl_jax import render

  episode = render.replay_mpc_episode(out)
  assert episode.qpos.shape[0] == rows[1]["episode_length_mean"] + 1
  np.testing.assert_allclose(episode.replayed_return, rows[1]["return_mean"], rtol=1e-5, atol=1e-4)
  # MB-MF's distillation from it (tests/test_mbmf.py checks what it wrote)
  assert [r["stage"] for r in mbmf_rows] == ["mb", "mb", "expert", "distill", "distill"]


@pytest.mark.slow  # a two-run program of its own
def test_an_own_env_sweeps(sled, tmp_path):
  histories = mbrl_jax.run_sweep(  # a str directory, as the README's example passes it
    sled, str(tmp_path / "sweep"), vary={"dynamics.learning_rate": [1e-3, 3e-4]}
  )
  assert len(histories) == 2 and all(len(h) == 2 for h in histories.values())
  assert (tmp_path / "sweep" / "results" / "summary.md").is_file()


def test_register_refuses_what_is_not_an_env_spec():
  with pytest.raises(TypeError, match="EnvSpec"):
    envs.register("x", object())
  hopper = envs.REGISTRY["hopper"]
  with pytest.raises(ValueError, match="'hopper' is already registered; pass replace=True"):
    envs.register("hopper", hopper._replace(observation_size=3))
  assert envs.REGISTRY["hopper"] is hopper
  envs.register("hopper", hopper, replace=True)  # the same spec back: nothing changes for the other tests
  # a name works where an EnvConfig does
  assert envs.get_reward_fn("hopper") is envs.get_reward_fn(configs.EnvConfig(name="hopper"))
  assert envs.get_termination_fn("halfcheetah") is None and envs.get_objective_fn("hopper") is hopper.reward_fn
  with pytest.raises(mbrl_jax.ConfigError, match="env.name"):  # where the registry is looked up
    mbrl_jax.train(mbrl_jax.replace(SMALL, **{"env.name": "not-registered"}))


def _random_rollout(config, stop_when_all_ended=True):
  env = envs.make_env(config.env)
  low, high = envs.action_bounds(env)
  policy = rollout.random_policy(env.action_size, low, high)
  roll = jax.jit(rollout.make_rollout(env, policy, 60, stop_when_all_ended=stop_when_all_ended))
  return roll(None, envs.reset_batch(env, jax.random.PRNGKey(0), 3), (), jax.random.PRNGKey(1))


@pytest.mark.slow  # a rollout program of its own; the run above checks lengths and real steps by default
def test_a_random_rollout_stops_counting_after_done(sled):
  out = _random_rollout(sled)
  alive = np.asarray(out.transitions.alive)  # [T, N]
  lengths = np.asarray(rollout.episode_lengths(out.transitions))
  assert (lengths < 60).all() and (alive.sum(0) == lengths).all()
  assert all(not alive[n:, i].any() for i, n in enumerate(lengths))  # dead from the end on, never alive again
  reward = np.asarray(out.transitions.reward)
  np.testing.assert_allclose(rollout.episode_returns(out.transitions), np.where(alive, reward, 0.0).sum(0), rtol=1e-6)
  ran = int(lengths.max())
  assert out.qpos.shape == (61, 3, 1)
  np.testing.assert_array_equal(np.asarray(out.qpos[ran + 1 :]), np.asarray(out.qpos[ran:-1]))  # stood still


@pytest.mark.slow  # a second rollout program of its own
def test_a_rollout_stopped_with_its_last_episode_has_the_full_scans_steps(sled):
  out, full = _random_rollout(sled), _random_rollout(sled, stop_when_all_ended=False)
  alive = np.asarray(out.transitions.alive)
  np.testing.assert_array_equal(np.asarray(full.transitions.alive), alive)
  for field in ("obs", "action", "next_obs", "reward"):
    a, b = np.asarray(getattr(out.transitions, field)), np.asarray(getattr(full.transitions, field))
    np.testing.assert_array_equal(a[alive], b[alive])
  assert out.qpos.shape == full.qpos.shape


SLED_MODULE = """
import pathlib
import sled  # tests/sled.py, on PYTHONPATH

sled.NAME = "sledmod"
sled.register(pathlib.Path(__file__).with_name("sledmod.xml"))
"""


@pytest.mark.slow  # two CLI processes compiling a run: ~70 s on the 2-core CPU with a cold cache
def test_the_cli_finds_an_own_env_through_env_module_and_the_run_remembers_it(tmp_path):
  # A user's module, imported by --env-module (and by MBRL_JAX_ENV_MODULES): the run records it in
  # config.json, so that --resume finds the env without the flag. A real process, as a user runs it.
  import json
  import os
  import subprocess
  import sys
  from pathlib import Path

  from tiny_runs import SMALL_SET

  (tmp_path / "sledmod_env.py").write_text(SLED_MODULE)
  tests = Path(__file__).resolve().parent
  env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(tests)]), MBRL_JAX_CACHE="")
  out = tmp_path / "run"
  cli = [sys.executable, "-m", "mbrl_jax", "run", "sledmod"]
  args = ["--iterations", "1", "--no-render", "--out", str(out), "--set", *SMALL_SET]
  done = subprocess.run([*cli, "--env-module", "sledmod_env", *args], env=env, capture_output=True, text=True)
  assert done.returncode == 0, done.stderr[-2000:]
  assert json.loads((out / "config.json").read_text())["env"]["module"] == "sledmod_env"
  again = subprocess.run([*cli, "--resume", "--out", str(out)], env=env, capture_output=True, text=True)
  assert again.returncode == 0, again.stderr[-2000:]
  missing = subprocess.run([*cli, "--out", str(tmp_path / "r2")], env=env, capture_output=True, text=True)
  assert missing.returncode == 2 and "argument env: unknown environment" in missing.stderr


def test_env_module_is_recorded_and_imported_where_the_name_is_looked_up(tmp_path, monkeypatch):
  # In process: a module that registers an env (here HalfCheetah's spec under another name), named
  # by --env-module and by MBRL_JAX_ENV_MODULES; the config records it, and a lookup of the name
  # in a process that has not imported it yet imports it.
  import sys

  from mbrl_jax import cli

  (tmp_path / "cheetah_mod_env.py").write_text(
    "from mbrl_jax import envs\nenvs.register('cheetah-mod', envs.REGISTRY['halfcheetah'])\n"
  )
  monkeypatch.syspath_prepend(str(tmp_path))
  try:
    parse = lambda argv: cli.resolve_config(cli.build_parser().parse_args(argv))
    config = parse(["run", "cheetah-mod", "--env-module", "cheetah_mod_env"])
    assert config.env.name == "cheetah-mod" and config.env.module == "cheetah_mod_env"
    assert parse(["run", "halfcheetah", "--env-module", "cheetah_mod_env"]).env.module is None  # built-in
    saved = configs.MBRLConfig.from_json(config.to_json())
    envs.REGISTRY.pop("cheetah-mod")
    sys.modules.pop("cheetah_mod_env")  # as in a new process (a resume, mbmf, render)
    assert envs.get_spec(saved.env.name, saved.env.module) is envs.REGISTRY["halfcheetah"]
    envs.REGISTRY.pop("cheetah-mod")
    sys.modules.pop("cheetah_mod_env")
    monkeypatch.setenv("MBRL_JAX_ENV_MODULES", "cheetah_mod_env")
    assert parse(["run", "cheetah-mod"]).env.module == "cheetah_mod_env"
  finally:
    envs.REGISTRY.pop("cheetah-mod", None)
    sys.modules.pop("cheetah_mod_env", None)


def test_a_module_that_does_not_import_is_one_line_naming_the_option(tmp_path, capsys):
  from mbrl_jax import cli

  assert cli.main(["run", "x", "--env-module", "no_such_module_here", "--out", str(tmp_path / "r")]) == 2
  err = capsys.readouterr().err.strip().splitlines()
  assert len(err) == 1 and "argument --env-module: cannot import 'no_such_module_here'" in err[0], err
  assert not (tmp_path / "r").exists()


def _sled_spec(xml: str, **changes):
  """The sled's EnvSpec over the XML file `xml`, with `changes` to its fields."""
  import dataclasses

  import jax.numpy as jnp

  from mbrl_jax.envs import locomotion

  task = locomotion.ForwardTask(
    name="sled-check", xml=xml, n_frames=2, observation_size=2, action_size=1, reset_noise_scale=0.05
  )
  make = lambda config: locomotion.make_forward_env(
    dataclasses.replace(task), config, lambda d: jnp.concatenate([d.qpos, d.qvel])
  )
  reward = lambda obs, action, next_obs: next_obs[..., 1]
  return envs.EnvSpec(make, reward, 2, 1)._replace(**changes)


@pytest.mark.parametrize(
  "case, field, text",
  [
    ("observation_size", "spec.observation_size", "must equal what the env gives (2)"),
    ("reward arity", "spec.reward_fn", "fails on obs [3, O]"),
    ("reward shape", "spec.reward_fn", "must return one value per row"),
    ("terminates off", "spec.terminates", "termination_fn is given"),
    ("missing xml", "spec.make", "is not a file"),
    ("no actuator", "spec.make", "no actuator"),
    ("pitch index", "spec.pitch_index", "must be an observation entry in [0, 2)"),
  ],
)
def test_register_names_a_wrong_spec_in_one_line(tmp_path, case, field, text):
  import sled as sled_env

  xml = tmp_path / "sled.xml"
  xml.write_text(sled_env.XML)
  bare = tmp_path / "bare.xml"
  bare.write_text(sled_env.XML.split("<actuator>")[0] + "</mujoco>")
  specs = {
    "observation_size": _sled_spec(str(xml), observation_size=3),
    "reward arity": _sled_spec(str(xml), reward_fn=lambda obs, action: obs[..., 0]),
    "reward shape": _sled_spec(str(xml), reward_fn=lambda obs, action, next_obs: next_obs[..., :1]),
    "terminates off": _sled_spec(str(xml), termination_fn=lambda o, a, n: n[..., 0] > 1),
    "missing xml": _sled_spec(str(tmp_path / "nowhere" / "sled.xml")),
    "no actuator": _sled_spec(str(bare), action_size=0),
    "pitch index": _sled_spec(str(xml), pitch_index=2),
  }
  with pytest.raises(mbrl_jax.ConfigError) as e:
    envs.register("sled-check", specs[case])
  assert e.value.field == field and text in str(e.value), str(e.value)
  assert "sled-check" not in envs.REGISTRY


def test_an_env_built_under_another_name_looks_up_its_own_entry(sled):
  """A task named after another env (here the sled's task calls itself halfcheetah, which never
  terminates) keeps its own registry entry's `terminates`: the env carries the registered name."""
  import dataclasses

  spec = envs.REGISTRY[sled.env.name]
  named_halfcheetah = spec._replace(make=lambda c: dataclasses.replace(spec.make(c), name="halfcheetah"))
  envs.register("sled-named-halfcheetah", named_halfcheetah)
  try:
    env = envs.make_env(configs.EnvConfig(name="sled-named-halfcheetah"))
    assert env.name == "sled-named-halfcheetah" and envs.terminates(env)
  finally:
    envs.REGISTRY.pop("sled-named-halfcheetah")


def test_a_spec_is_checked_once_however_often_it_is_registered(sled):
  """Tracing a body's reset and step takes seconds: a spec that passed the checks (a module
  imported again registers the same one) is not traced again, under any name; a changed one is."""
  spec = envs.REGISTRY[sled.env.name]
  built = []
  counted = spec._replace(make=lambda c: built.append(c.name) or spec.make(c))
  try:
    envs.register("sled-counted", counted)
    envs.register("sled-counted", counted, replace=True)
    envs.register("sled-counted-too", counted)
    assert built == ["sled-counted"]
    with pytest.raises(mbrl_jax.ConfigError, match="spec.observation_size"):
      envs.register("sled-counted", counted._replace(observation_size=3), replace=True)
    assert envs.REGISTRY["sled-counted"] is counted
  finally:
    envs.REGISTRY.pop("sled-counted", None)
    envs.REGISTRY.pop("sled-counted-too", None)
  envs.register("halfcheetah-again", envs.REGISTRY["halfcheetah"])  # a built-in spec: known good, no trace
  envs.REGISTRY.pop("halfcheetah-again")
