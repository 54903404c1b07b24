"""A run's figures, drawn from its run folder.

- :mod:`learning.plots.figures`: :func:`~learning.plots.figures.plot_run`, the PNGs of a run from
  its ``log.jsonl`` (task success, estimates, steps), without torch;
- :mod:`learning.plots.maze_picture`: a continuous run's maze from above (``maze.png``), the
  composed system's rollouts drawn on the map (reopens the run: torch, Stable-Baselines3, MuJoCo).

May import: every other subpackage. Imports matplotlib only when a figure is drawn.
"""
