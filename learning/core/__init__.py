"""What every part of the learning stack shares: the settings, a subsystem as a task, the
environment protocol and the high level.

- :mod:`learning.core.config`: the settings of a run (``ICRLConfig``) and of its trainers
  (``PPOConfig``), and the observation kinds;
- :mod:`learning.core.tasks`: :class:`~learning.core.tasks.SubsystemTask`, a subsystem's entry,
  exit and avoid conditions as environment states, and its horizon;
- :mod:`learning.core.adapter`: the :class:`~learning.core.adapter.EnvAdapter` protocol, all
  ICRL needs from an environment, and :class:`~learning.core.adapter.GymAdapter` for your own;
- :mod:`learning.core.planning`: what a run plans on, the HLM of a ``target:`` model or the
  product of a ``task:`` model (the best meta-policy, the decomposition, the certificate).

May import: ``hlm`` and ``verification``, nothing of ``learning``. Imports neither torch nor
Gymnasium, so every other subpackage may import it.
"""
