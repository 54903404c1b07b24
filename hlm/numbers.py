"""Numbers as the user wrote them: floats that remember the exact rational of their decimal.

A model file's ``success_prob: 0.9`` means 9/10; the binary float nearest
to it is 0.9000000000000000222... . Floating-point arithmetic uses the
float, but exact verdicts at a threshold (:mod:`verification.decide`) must
use 9/10, as Storm and PRISM in exact mode do, or 0.9 x 0.9 >= 0.81 fails.

:class:`Exact` is a float (every float operation works on it and returns a
plain float) carrying the rational it was read as. The YAML loader
(:mod:`hlm.fields`) makes one of every decimal it reads; :func:`parse_decimal`
makes one of command-line text. Numbers the toolkit computes (value
iteration, confidence bounds) stay plain floats: :func:`exact_of` reads a
plain float as the binary rational it is, never as its shortest decimal, so
a bound rounded down stays below what it bounds.
"""

from __future__ import annotations

import math
from fractions import Fraction


class Exact(float):
    """A float read from text, with the exact rational that text denotes.

    Attributes:
        exact: The rational the decimal denotes (``Fraction(9, 10)`` for ``0.9``).
    """

    __slots__ = ("exact",)
    exact: Fraction

    def __new__(cls, value: float, exact: Fraction) -> Exact:
        out = super().__new__(cls, value)
        out.exact = exact
        return out

    def __reduce__(self) -> tuple[type[Exact], tuple[float, Fraction]]:
        return (Exact, (float(self), self.exact))

    __repr__ = float.__repr__
    __str__ = float.__repr__

    def decimal(self) -> str:
        """The number as a decimal that reads back to the same rational (``0.9``).

        The float's shortest repr where that denotes the same rational, else the exact
        decimal expansion (a decimal's denominator divides a power of ten), else the
        float's repr (the rational is then not a decimal, e.g. a success rate 1/3).
        """
        shown = float.__repr__(self)
        if _rational(shown) == self.exact:
            return shown
        return _expansion(self.exact) or shown


def _rational(text: str) -> Fraction | None:
    try:
        return Fraction(text.replace("_", ""))
    except (ValueError, ZeroDivisionError):
        return None


def _expansion(q: Fraction) -> str | None:
    """The finite decimal expansion of q, or None if it has none (or is too long to be useful)."""
    d, twos, fives = q.denominator, 0, 0
    while d % 2 == 0:
        d, twos = d // 2, twos + 1
    while d % 5 == 0:
        d, fives = d // 5, fives + 1
    k = max(twos, fives)
    if d != 1 or k > 400:
        return None
    digits = str(abs(q.numerator) * 10 ** k // q.denominator).rjust(k + 1, "0")
    sign = "-" if q < 0 else ""
    return f"{sign}{digits[:-k]}.{digits[-k:]}" if k else f"{sign}{digits}.0"


def from_text(text: str, value: float) -> float:
    """``value`` (the float of ``text``) as an :class:`Exact` when ``text`` is a finite decimal.

    Texts Fraction cannot read (``.inf``, sexagesimal ``1:30``) give the plain float.
    """
    if not math.isfinite(value):
        return value
    q = _rational(text.strip().lower().lstrip("+"))
    if q is None or float(q) != value:
        return value
    return Exact(value, q)


def parse_decimal(text: str) -> float:
    """A number from text (a command-line argument): an :class:`Exact` of the decimal as written.

    Raises:
        ValueError: The text is no number.
    """
    value = float(text)
    return from_text(text, value)


def exact_of(x: float | int | Fraction | str) -> Fraction:
    """The exact rational of a number.

    An :class:`Exact` gives the rational it was read as; a :class:`~fractions.Fraction`
    itself; an integer itself; text its decimal; any other float its binary value (the
    float is taken as computed, never as its shortest decimal).

    Raises:
        ValueError: Text that is no number, or a float that is infinite or NaN.
    """
    if isinstance(x, Exact):
        return x.exact
    if isinstance(x, Fraction):
        return x
    if isinstance(x, int):
        return Fraction(x)
    if isinstance(x, str):
        q = _rational(x.strip())
        if q is None:
            raise ValueError(f"expected a number, found '{x}'")
        return q
    return Fraction(float(x))


def exact_ratio(numerator: int, denominator: int) -> float:
    """numerator / denominator as an :class:`Exact` (a rate of rollout counts); 0.0 if it is 0."""
    if denominator == 0:
        return 0.0
    q = Fraction(numerator, denominator)
    return Exact(float(q), q)


def as_float(x: float | int | Fraction | str) -> float:
    """A number as a float that keeps what was written: an :class:`Exact` stays one, a Fraction
    or text becomes one, any other number a plain float."""
    if isinstance(x, Exact):
        return x
    if isinstance(x, Fraction | str):
        q = exact_of(x)
        return Exact(float(q), q)
    return float(x)
