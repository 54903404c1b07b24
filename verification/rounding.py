"""Figures printed so that bounds stay bounds and equal figures print equal.

Python's ``f"{x:.4f}"`` rounds to nearest: the Clopper-Pearson lower bound
0.94999963 prints as 0.9500, a claim the bound does not make. Each printed
figure rounds one way, decided by what it states, from the float's exact
decimal expansion (:class:`decimal.Decimal` of a float is exact):

- lower bounds and guarantees (a certified value, a subsystem's lower bound,
  the low end of an interval) round *down* (towards minus infinity), so the
  printed figure is still a valid lower bound;
- upper bounds, caps and requirements (the high end of an interval, a cap a
  subsystem is held at, a specification p_c a subsystem must reach, what an
  advice says a subsystem needs) round *up*;
- estimates and other point values (a measured rate, a predicted
  probability, a point estimate, a value known exactly) round to nearest
  (ties to even, as Python's format does).

**Equal figures print equal.** A figure printed beside the figure it is
compared with (a specification or a cap beside the estimate or lower bound
of the same subsystem, the *reference*) never prints on the other side of
the reference's printed digits than it lies of the reference itself, with
values within :data:`EQUAL_TOLERANCE` counted as equal (as a specification
the synthesis set to the estimate is): a figure equal to its reference prints
the reference's digits, one below it prints no higher, one above it no
lower (:func:`beside_fixed`). So 0.96296 required of a subsystem whose lower
bound is 0.96296 prints ``0.962 (est 0.962)``, not ``0.963 (est 0.962)``. Where
a lower and an upper bound of one value coincide, the value is known: it is a
point value and both print it to nearest.
"""

from __future__ import annotations

from decimal import ROUND_CEILING, ROUND_FLOOR, ROUND_HALF_EVEN, Context, Decimal
from typing import Literal

Way = Literal["down", "up", "nearest"]
"""How a figure rounds: ``down`` (lower bounds), ``up`` (upper bounds, caps, requirements) or
``nearest`` (estimates and point values)."""

EQUAL_TOLERANCE = 1e-9
"""Figures closer than this count as equal when printed beside each other (:func:`beside_fixed`)."""

_ROUNDING = {"down": ROUND_FLOOR, "up": ROUND_CEILING, "nearest": ROUND_HALF_EVEN}


def _fixed(x: float, places: int, rounding: str) -> str:
    q = Decimal(float(x)).quantize(Decimal(1).scaleb(-places), rounding=rounding)
    return f"{q:f}"


def _significant(x: float, digits: int, rounding: str) -> str:
    d = Context(prec=digits, rounding=rounding).plus(Decimal(float(x)))
    text = f"{d:f}"
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return text


def lower_fixed(x: float, places: int = 4) -> str:
    """A lower bound with ``places`` decimals, rounded down: 0.94999963 -> ``0.9499``."""
    return _fixed(x, places, ROUND_FLOOR)


def upper_fixed(x: float, places: int = 4) -> str:
    """An upper bound with ``places`` decimals, rounded up: 0.90000001 -> ``0.9001``."""
    return _fixed(x, places, ROUND_CEILING)


def nearest_fixed(x: float, places: int = 4) -> str:
    """A point value with ``places`` decimals, rounded to nearest (as ``f"{x:.{places}f}"``)."""
    return _fixed(x, places, ROUND_HALF_EVEN)


def fixed(x: float, way: Way, places: int = 4) -> str:
    """``x`` with ``places`` decimals, rounded ``way`` (:data:`Way`)."""
    return _fixed(x, places, _ROUNDING[way])


def beside_fixed(x: float, way: Way, reference: float, reference_way: Way, places: int = 4) -> str:
    """``x`` rounded ``way``, printed beside ``reference`` (rounded ``reference_way``): never on the
    other side of the reference's printed digits than ``x`` lies of ``reference``.

    ``x`` within :data:`EQUAL_TOLERANCE` of ``reference`` prints exactly the reference's digits; one
    below prints no higher than them, one above no lower. E.g. a specification 0.96296 beside the
    lower bound 0.96296 it equals: ``beside_fixed(0.96296, "up", 0.96296, "down", 3)`` is ``0.962``,
    as ``lower_fixed(0.96296, 3)`` is; 0.9669 beside it is ``0.967``.
    """
    text = fixed(x, way, places)
    ref = fixed(reference, reference_way, places)
    if abs(x - reference) <= EQUAL_TOLERANCE:
        return ref
    if x < reference and Decimal(text) > Decimal(ref):
        return ref
    if x > reference and Decimal(text) < Decimal(ref):
        return ref
    return text


def bounds_fixed(lower: float, upper: float, places: int = 4) -> tuple[str, str]:
    """A lower and an upper bound of one value, rounded down and up; where they coincide (within
    :data:`EQUAL_TOLERANCE`: the value is known) both print the value to nearest, equal digits."""
    if abs(upper - lower) <= EQUAL_TOLERANCE:
        known = nearest_fixed(lower, places)
        return known, known
    return lower_fixed(lower, places), upper_fixed(upper, places)


def lower_sig(x: float, digits: int = 6) -> str:
    """A lower bound with ``digits`` significant digits, rounded down (``.6g`` style, no exponent)."""
    return _significant(x, digits, ROUND_FLOOR)


def upper_sig(x: float, digits: int = 6) -> str:
    """An upper bound with ``digits`` significant digits, rounded up."""
    return _significant(x, digits, ROUND_CEILING)
