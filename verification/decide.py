"""Threshold verdicts decided exactly where floating point cannot decide them.

A verdict "P >= T" (a specification holds, a certificate meets T, a
specification's product reaches T) compares a value computed in floating
point with T. A product of floats can round *above* the exact product:
0.963998739025604 x 0.9854784674928582 is 0.95 in floats and 4.2e-17 below
0.95 exactly. Every float is an exact rational, so the exact product of the
factors is computable with :class:`fractions.Fraction`, and so is the exact
comparison.

:func:`at_least` compares in floats when the value is farther than
:data:`NEAR` from the threshold (the floating-point value of a product of m
factors in [0, 1] is within m ulps of the exact one, far less than
:data:`NEAR` for any route shorter than 10^6 subsystems) and otherwise asks
for the exact value. Callers pass the exact value lazily, so the rational
arithmetic runs only at the threshold's edge.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from fractions import Fraction

NEAR = 1e-9
"""Values closer than this to the threshold are decided in exact rational arithmetic."""


def exact_product(factors: Iterable[float]) -> Fraction:
    """The exact product of floats (each float is an exact rational)."""
    out = Fraction(1)
    for f in factors:
        out *= Fraction(float(f))
    return out


def at_least(value: float, threshold: float, exact: Callable[[], Fraction]) -> bool:
    """Whether the quantity whose float value is ``value`` is >= ``threshold``, decided exactly.

    Args:
        value: The quantity as computed in floating point.
        threshold: The threshold T (a float, so an exact rational).
        exact: Returns the quantity's exact value; called only when
            ``|value - T| <= NEAR``.
    """
    if abs(value - threshold) > NEAR:
        return value >= threshold
    return exact() >= Fraction(float(threshold))


def product_at_least(factors: Iterable[float], threshold: float) -> bool:
    """Whether the exact product of ``factors`` is >= ``threshold``."""
    fs = [float(f) for f in factors]
    value = 1.0
    for f in fs:
        value *= f
    return at_least(value, threshold, lambda: exact_product(fs))
