"""MBPO (Janner et al. 2019, "When to Trust Your Model"): SAC on short model rollouts branched from
real states, jitted end to end and packed over seeds.

- `stages`: the pure stages of one run (init, epoch, evaluate) and `make_mbpo(config)`;
- `sac`: brax's SAC networks, losses and update step;
- `buffer`: the ring buffer of SAC transitions that takes masked batches;
- `run`: the run directory (checkpoints, metrics.csv, resume) and `train`.
"""

from mbrl_jax.mbpo.run import Result, train
from mbrl_jax.mbpo.stages import MBPO, MBPOState, make_mbpo, rollout_length

__all__ = ["MBPO", "MBPOState", "Result", "make_mbpo", "rollout_length", "train"]
