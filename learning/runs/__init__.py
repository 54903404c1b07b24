"""A run's data: the typed records of its iterations, its per-subsystem state, and its folder.

- :mod:`learning.runs.records`: the records of a run's iterations and their JSON (one line each
  of ``log.jsonl``);
- :mod:`learning.runs.progress`: :class:`~learning.runs.progress.SubsystemProgress`, what a run
  keeps per subsystem between iterations;
- :mod:`learning.runs.run_folder`: the run folder (checkpoint, log, trainer zips, policy tables;
  :func:`~learning.runs.run_folder.read_log`) and :class:`~learning.runs.run_folder.RunError`.

May import: :mod:`learning.core`. Imports neither torch, Stable-Baselines3 nor Gymnasium: a run's
log reads without the ``learning`` extra.
"""
