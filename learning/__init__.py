"""The learning adapter: environments, subsystem training, estimates, and the ICRL loop.

Subpackages, from the bottom up; each imports only those before it in this list, never a later
one (``tests/test_architecture.py`` holds the allowed imports and checks them):

- :mod:`learning.core`: the settings (``ICRLConfig``, ``PPOConfig``), a subsystem as a training
  task (:class:`~learning.core.tasks.SubsystemTask`), the
  :class:`~learning.core.adapter.EnvAdapter` protocol, and what a run plans on (the HLM or the
  task's product); imports nothing of ``learning``;
- :mod:`learning.runs`: a run's typed records and their JSON, its per-subsystem progress and its
  run folder (checkpoint, log, trainer zips, policy tables;
  :func:`~learning.runs.run_folder.read_log`); imports ``core``;
- :mod:`learning.envs`: the environments (gridworlds, the labyrinth, the continuous labyrinth on
  PointMaze), registered with Gymnasium; imports ``core``;
- :mod:`learning.adapters`: the built-in adapters and one's own (``hlm-train --env``); imports
  ``core``, ``runs``, ``envs``;
- :mod:`learning.estimation`: a subsystem's training environment, rollout counts and exact values,
  batched rollouts, a policy's estimate and the composed system's measurement; imports ``core``,
  ``envs``, ``adapters``;
- :mod:`learning.training`: the PPO trainer and one subsystem's training as a job; imports
  ``core``, ``runs``, ``adapters``, ``estimation``;
- :mod:`learning.distributed`: Ray, parallel training and measurement; imports ``adapters``,
  ``estimation``, ``training`` (and those below);
- :mod:`learning.icrl`: the loop (Algorithm 1, :class:`learning.icrl.loop.ICRLRun`), when it
  certifies, the advice for an infeasible end, the subsystem library, the live display and
  summary, TensorBoard; imports all of the above;
- :mod:`learning.plots`: a run's figures from its log, and a continuous run drawn from above.

Needs the ``learning`` extra (``pip install 'hlm-toolkit[learning]'``) for the environments and
the trainers. ``import learning`` imports no subpackage. Reading a run's log (:mod:`learning.runs`)
and its plots import neither torch, Stable-Baselines3 nor Gymnasium; :mod:`learning.envs`,
:mod:`learning.adapters` and :mod:`learning.estimation` import no torch.
"""
