"""The built-in environment adapters and one's own: what ``hlm-train --env`` names.

- :mod:`learning.adapters.worlds`: the built-in adapters (gridworlds on a transition table, the
  continuous labyrinth) and :func:`~learning.adapters.worlds.get_world`, which resolves
  ``--env``;
- :mod:`learning.adapters.user_env`: environments of one's own (``--env FILE.py:NAME``,
  ``module:NAME``, ``gym:ID``; a run folder imports no code unasked).

Both implement :class:`learning.core.adapter.EnvAdapter`. May import: :mod:`learning.core`,
:mod:`learning.runs` (for ``RunError``), :mod:`learning.envs`. Imports Gymnasium and an
environment only when an adapter makes one; no torch.
"""
