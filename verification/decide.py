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

Numbers the user wrote are taken as written: a threshold or factor read from
a file or the command line is an :class:`hlm.numbers.Exact` (or text, or a
Fraction), and 0.81 is then 81/100, not the binary float above it, so
0.9 x 0.9 >= 0.81 holds, as in Storm's and PRISM's exact modes. Numbers the
toolkit computed (bounds, iterates) are plain floats and keep their binary
value (:func:`hlm.numbers.exact_of`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from fractions import Fraction

from hlm.numbers import exact_of

Number = float | Fraction | str
"""A threshold or factor: a float (an :class:`hlm.numbers.Exact` for a number as written), a
Fraction or decimal text."""

NEAR = 1e-9
"""Values closer than this to the threshold are decided in exact rational arithmetic."""


def exact_product(factors: Iterable[Number]) -> Fraction:
    """The exact product of numbers (a plain float is its binary value, an Exact its decimal)."""
    out = Fraction(1)
    for f in factors:
        out *= exact_of(f)
    return out


def at_least(value: float, threshold: Number, exact: Callable[[], Fraction]) -> bool:
    """Whether the quantity whose float value is ``value`` is >= ``threshold``, decided exactly.

    Args:
        value: The quantity as computed in floating point.
        threshold: The threshold T: a float (an :class:`hlm.numbers.Exact` is taken as
            written), a Fraction or decimal text.
        exact: Returns the quantity's exact value; called only when
            ``|value - T| <= NEAR``.
    """
    t = exact_of(threshold)
    if abs(value - float(t)) > NEAR:
        return value >= float(t)
    return exact() >= t


def product_at_least(factors: Iterable[Number], threshold: Number) -> bool:
    """Whether the exact product of ``factors`` is >= ``threshold``."""
    fs = list(factors)
    value = 1.0
    for f in fs:
        value *= float(exact_of(f)) if isinstance(f, str) else float(f)
    return at_least(value, threshold, lambda: exact_product(fs))


def least_meeting(meets: Callable[[float], bool], tol: float = 1e-9) -> float | None:
    """The least x in [0, 1] with ``meets(x)``, for a ``meets`` that is monotone (once true, true for
    every larger x): the upper end of a bisection bracket narrower than ``tol``, so it does meet;
    0 if 0 does, None if even 1 does not. Complexity: O(log(1 / tol)) calls of ``meets``."""
    if not meets(1.0):
        return None
    if meets(0.0):
        return 0.0
    lo, hi = 0.0, 1.0
    while hi - lo > tol:
        mid = (lo + hi) / 2
        if meets(mid):
            hi = mid
        else:
            lo = mid
    return hi
