"""Training a subsystem's policy: the PPO trainer, and one subsystem's training as a job.

- :mod:`learning.training.train`: the trainer protocol and
  :class:`~learning.training.train.SB3PPOTrainer` (Stable-Baselines3 PPO), its checked file
  format and the frozen :class:`~learning.training.train.PolicySnapshot`;
- :mod:`learning.training.jobs`: :class:`~learning.training.jobs.TrainJob`, one subsystem's
  training in an ICRL iteration as a self-contained job (in the driver or on a Ray worker).

May import: :mod:`learning.core`, :mod:`learning.runs`, :mod:`learning.adapters`,
:mod:`learning.estimation`. :mod:`learning.training.train` imports torch and Stable-Baselines3.
"""
