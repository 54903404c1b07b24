"""Scale-out on Ray: subsystems trained, and measured, in parallel on one machine or a cluster.

- :mod:`learning.distributed.ray_pool`: :class:`~learning.distributed.ray_pool.RayPool`, the
  workers that run :func:`learning.training.jobs.run_job` and the composed system's measurement.

May import: :mod:`learning.core`, :mod:`learning.runs`, :mod:`learning.adapters`,
:mod:`learning.estimation`, :mod:`learning.training`. Imports Ray only when a pool starts.
"""
