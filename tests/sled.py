"""A body the user brings, defined in the tests: a 1-D sled on a rail whose episode ends when it
leaves [-0.3, 0.3], registered with `envs.register` (the README's "Your own env" section follows
the same steps). Its programs compile in a fraction of HalfCheetah's time, so the MB-MF tests run
their pipeline on it too (conftest.py's `sled` and `sled_trained`)."""

import jax.numpy as jnp

from mbrl_jax import configs, envs
from mbrl_jax.envs import locomotion

NAME = "sled"

XML = """
<mujoco model="sled">
  <option timestep="0.02"/>
  <worldbody>
    <body name="sled">
      <joint name="x" type="slide" axis="1 0 0" damping="1"/>
      <geom type="box" size="0.2 0.1 0.05" mass="1"/>
    </body>
  </worldbody>
  <actuator><motor joint="x" ctrlrange="-1 1" ctrllimited="true" gear="5"/></actuator>
</mujoco>
"""

# The MB-MF config of the tests: one DAgger round of two episodes, a critic fit on two episodes, a PPO
# of a few hundred steps.
MBMF = configs.MBMFConfig(
  distill=configs.DistillConfig(
    hidden_sizes=(16,),
    value_hidden_sizes=(8,),
    epochs=20,
    batch_size=32,
    dagger_rounds=1,
    dagger_episodes=2,
  ),
  critic=configs.CriticConfig(rounds=1, episodes=2, epochs=1, batch_size=32),
  ppo=configs.PPOConfig(
    num_timesteps=400,
    num_envs=4,
    batch_size=4,
    num_minibatches=2,
    unroll_length=5,
    num_updates_per_batch=1,
    num_evals=2,
  ),
  eval_episodes=2,
)


def register(xml_path) -> None:
  """Writes the model XML to `xml_path` and registers the sled env under NAME."""
  xml_path.write_text(XML)
  task = locomotion.ForwardTask(
    name=NAME,
    xml=str(xml_path),
    n_frames=2,
    observation_size=2,
    action_size=1,
    reset_noise_scale=0.05,
    forward_reward_weight=1.0,
    ctrl_cost_weight=0.1,
    healthy_reward=1.0,
    terminate_when_unhealthy=True,
  )

  def make(config):  # observation: position and velocity; reward: forward velocity + 1 - 0.1 |a|^2
    return locomotion.make_forward_env(
      task,
      config,
      lambda d: jnp.concatenate([d.qpos, d.qvel]),
      healthy=lambda d: jnp.abs(d.qpos[0]) < 0.3,
      x_position=lambda d: d.qpos[0],
    )

  def reward(obs, action, next_obs):
    return 0.5 * (obs[..., 1] + next_obs[..., 1]) + 1.0 - 0.1 * jnp.sum(jnp.square(action), axis=-1)

  def termination(obs, action, next_obs):
    return jnp.abs(next_obs[..., 0]) >= 0.3

  envs.register(NAME, envs.EnvSpec(make, reward, 2, 1, termination, terminates=True))


def unregister() -> None:
  envs.REGISTRY.pop(NAME, None)
