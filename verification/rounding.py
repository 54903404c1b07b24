"""Bounds printed in the direction that keeps them bounds.

Python's ``f"{x:.4f}"`` rounds to nearest: the Clopper-Pearson lower bound
0.94999963 prints as 0.9500, a claim the bound does not make. Every printed
lower bound is rounded *down* (towards minus infinity) and every printed
upper bound *up*, from the float's exact decimal expansion
(:class:`decimal.Decimal` of a float is exact), so the printed figure is
still a valid bound.
"""

from __future__ import annotations

from decimal import ROUND_CEILING, ROUND_FLOOR, Context, Decimal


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


def lower_sig(x: float, digits: int = 6) -> str:
    """A lower bound with ``digits`` significant digits, rounded down (``.6g`` style, no exponent)."""
    return _significant(x, digits, ROUND_FLOOR)


def upper_sig(x: float, digits: int = 6) -> str:
    """An upper bound with ``digits`` significant digits, rounded up."""
    return _significant(x, digits, ROUND_CEILING)
