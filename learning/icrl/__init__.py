"""Iterative compositional RL: the loop (Algorithm 1), when it certifies, and how it reports.

- :mod:`learning.icrl.loop`: :class:`~learning.icrl.loop.ICRLRun`, Algorithm 1 and its parallel
  variant, with its checkpoint and resume;
- :mod:`learning.icrl.looks`: when a run certifies, and the end-to-end certificate;
- :mod:`learning.icrl.advice`: what to try when a run ends infeasible;
- :mod:`learning.icrl.library`: a run's subsystem library, its export, reuse and environment
  identity;
- :mod:`learning.icrl.report`, :mod:`learning.icrl.tensorboard`: the reporters, a run's live
  display and closing summary (``hlm-train``'s and the Python API's), and its figures for
  TensorBoard.

May import: every other subpackage but :mod:`learning.plots`. Importing this package imports
nothing; :mod:`learning.icrl.report` (which ``hlm-train`` imports at start) imports no torch, and
:mod:`learning.icrl.loop` imports the trainer (torch, Stable-Baselines3).
"""
