"""The learning adapter: environments, subsystem training environments, rollouts to counts.

Needs the ``learning`` extra (``pip install 'hlm-toolkit[learning]'``):
Gymnasium and MiniGrid for :mod:`learning.envs` and :mod:`learning.subtask`.
Importing those modules does not import torch.
"""
