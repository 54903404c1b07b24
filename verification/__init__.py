"""Verification back ends over the high-level model.

``reachability`` and ``prism`` need only numpy and scipy; ``storm`` imports
stormpy lazily and names the missing extra when it is not installed.
"""
