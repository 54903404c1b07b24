"""The learning adapter: environments, subsystem training, estimates, and the ICRL loop.

Modules, from the bottom up (each imports only modules above it in this list):

- :mod:`learning.tasks`: :class:`~learning.tasks.SubsystemTask`, a subsystem's entry and exit
  conditions (listed states or regions) and horizon;
- :mod:`learning.config`: the settings of a run (``ICRLConfig``) and of its trainers (``PPOConfig``);
- :mod:`learning.records`, :mod:`learning.progress`, :mod:`learning.run_folder`: the typed records
  of a run's iterations and their JSON, what a run keeps per subsystem, and the run folder
  (checkpoint, log, trainer zips, policy tables; :func:`~learning.run_folder.read_log`);
- :mod:`learning.adapter`: the :class:`~learning.adapter.EnvAdapter` protocol, all ICRL needs from
  an environment, and :class:`~learning.adapter.GymAdapter` for your own;
- :mod:`learning.envs`, :mod:`learning.subtask`, :mod:`learning.estimate`, :mod:`learning.rollouts`,
  :mod:`learning.train`, :mod:`learning.worlds`, :mod:`learning.evaluation`: environments
  (gridworlds, the labyrinth, the continuous labyrinth on PointMaze), a subsystem's training
  environment, policies and their counts or exact values on gridworlds, batched rollouts on any
  adapter, PPO trainers, the built-in adapters, a policy's estimate and the composed system's
  measurement;
- :mod:`learning.report`: a run's live display and closing summary (``hlm-train``'s, and the
  Python API's: :meth:`learning.icrl.ICRLRun.summary`);
- :mod:`learning.looks`, :mod:`learning.icrl`: when a run certifies, and the loop (Algorithm 1);
- :mod:`learning.plots`, :mod:`learning.maze_picture`: a run's figures, from its log; a continuous
  run drawn from above.

Needs the ``learning`` extra (``pip install 'hlm-toolkit[learning]'``) for the environments and
the trainers. Reading a run's log (:mod:`learning.run_folder`, :mod:`learning.records`) and its
plots import neither torch, Stable-Baselines3 nor Gymnasium; :mod:`learning.envs`,
:mod:`learning.subtask` and :mod:`learning.estimate` import no torch.
"""
