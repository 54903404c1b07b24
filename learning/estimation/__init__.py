"""A subsystem policy's success and the composed system's: training environment, rollouts, values.

- :mod:`learning.estimation.subtask`: :class:`~learning.estimation.subtask.SubtaskEnv`, a
  subsystem's training environment (start at an entry state, succeed at an exit state);
- :mod:`learning.estimation.estimate`: rollout counts per entry state, and exact values where
  the MDP is known (gridworlds);
- :mod:`learning.estimation.rollouts`: batched rollouts on any adapter, a subsystem's and the
  composed system's;
- :mod:`learning.estimation.evaluation`: a policy's estimate for ICRL and the composed system's
  measurement.

May import: :mod:`learning.core`, :mod:`learning.envs`, :mod:`learning.adapters`. Imports no
torch (a policy is any callable).
"""
