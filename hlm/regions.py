"""Regions of a continuous state space: products of closed Euclidean balls and axis-aligned boxes.

A model file may name its state's coordinates (``state: [x, y, vx, vy]``) and
give a condition as a *region*: the intersection of constraints, each a
closed ball ``{z : |z_S - c| <= r}`` (r > 0) or a box
``{z : low <= z_S <= high}`` (low <= high, per coordinate) over the
coordinates S it names. A coordinate appears in at most one constraint of a
region, so a region is the product of its constraints' sets and of the whole
real line in every coordinate no constraint names (those are unbounded).

:meth:`Region.relation` decides how two regions relate (equal, subset,
superset, disjoint, overlap) *exactly*: the floats are converted to
:class:`fractions.Fraction` and every comparison is made in rational
arithmetic, squaring instead of taking square roots. Writing A = prod_K A_K
and B = prod_K B_K over the *components* K (the groups of coordinates that
the two regions' constraints connect) and using that every factor is
non-empty:

* A and B are disjoint iff some A_K and B_K are;
* A is a subset of B iff every A_K is a subset of B_K.

Within a component, A_K is a subset of B_K iff, for every constraint q of B
in it, the projection of A_K onto q's coordinates (a product of projections
of A's constraints: a ball projects to a ball of the same radius, a box to a
box; a coordinate A leaves free makes it unbounded) lies in q. For a box q
that is factor by factor; for a ball q (centre c, radius R) it is
sum_f sup_{z in f} |z - c_f|^2 <= R^2, where a box factor gives its farthest
corner and a ball factor (centre m, radius r) gives (|m - c_f| + r)^2.
Intersection is decided exactly when one side has a single constraint a in
the component (the other side's constraints b_j, projected onto a's
coordinates, then constrain disjoint groups of them): for a box a, each
projection must meet a's; for a ball a (centre m, radius r),
sum_j dist(m, b_j)^2 <= r^2, with a box's clamped distance and a ball's
max(0, |m - c_j| - R_j). Both tests come down to the sign of
sum_i c_i sqrt(x_i) - q over rationals (c_i > 0), decided by squaring for
up to two irrational square roots; with more, the sum is irrational (never
equal to q) and rational bounds on the roots of growing precision decide.
Where neither side has a single constraint in a component, two regions are
disjoint if some pair of constraints has disjoint projections onto their
shared coordinates, and overlap if alternating projections find a common
point that the rational test confirms; otherwise
:class:`~hlm.errors.UndecidableRelationError` names both regions and says
why (for example two balls of one region touching two of the other's at a
single point).

Sampling, distances and membership of many points (:meth:`Region.sample`,
:meth:`Region.distance`, :meth:`Region.contains`) work in floating point,
vectorised; :meth:`Region.contains_exact` decides one point exactly.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from functools import cached_property
from typing import Literal

import numpy as np

from hlm.errors import RegionError, UndecidableRelationError

Relation = Literal["equal", "subset", "superset", "disjoint", "overlap"]
"""How a region A relates to B: A = B, A a proper subset of B, a proper superset, A and B
disjoint, or A and B overlapping with neither containing the other."""

Point = tuple[float, ...]


def _floats(values: Iterable[float], what: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if not all(math.isfinite(v) for v in out):
        raise RegionError(f"{what} must be finite numbers, found {list(out)}")
    return out


def _coords(coords: Iterable[int]) -> tuple[int, ...]:
    out = tuple(int(i) for i in coords)
    if not out:
        raise RegionError("a constraint needs at least one coordinate")
    if min(out) < 0:
        raise RegionError(f"coordinates are indices >= 0, found {list(out)}")
    if len(set(out)) != len(out):
        raise RegionError(f"a constraint names a coordinate twice: {list(out)}")
    return out


@dataclass(frozen=True)
class Ball:
    """The closed Euclidean ball ``{z : |z[coords] - center| <= radius}``.

    Attributes:
        coords: Indices of the coordinates it constrains (into the model's ``state`` list).
        center: Its centre, one number per coordinate.
        radius: Its radius (> 0).
    """

    coords: tuple[int, ...]
    center: tuple[float, ...]
    radius: float

    def __post_init__(self) -> None:
        coords = _coords(self.coords)
        center = _floats(self.center, "a ball's centre")
        radius = float(self.radius)
        if len(center) != len(coords):
            raise RegionError(f"a ball over {len(coords)} coordinates needs a centre of "
                              f"{len(coords)} numbers, found {len(center)}")
        if not (math.isfinite(radius) and radius > 0.0):
            raise RegionError(f"a ball's radius must be a finite number > 0, found {radius}")
        object.__setattr__(self, "coords", coords)
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "radius", radius)


@dataclass(frozen=True)
class Box:
    """The closed axis-aligned box ``{z : low <= z[coords] <= high}``.

    Attributes:
        coords: Indices of the coordinates it constrains.
        low: Lower ends, one per coordinate.
        high: Upper ends (each >= its lower end).
    """

    coords: tuple[int, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self) -> None:
        coords = _coords(self.coords)
        low = _floats(self.low, "a box's low ends")
        high = _floats(self.high, "a box's high ends")
        if len(low) != len(coords) or len(high) != len(coords):
            raise RegionError(f"a box over {len(coords)} coordinates needs {len(coords)} low and high "
                              f"ends, found {len(low)} and {len(high)}")
        for lo, hi in zip(low, high, strict=True):
            if lo > hi:
                raise RegionError(f"a box's low end {lo} exceeds its high end {hi}")
        object.__setattr__(self, "coords", coords)
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)


Constraint = Ball | Box


def _num(v: float) -> str:
    """A number as a model file writes it: ``5.5``, ``0``, ``-1``, ``0.1``."""
    text = repr(float(v))
    return text[:-2] if text.endswith(".0") else text


# -- exact pieces ---------------------------------------------------------------------------


@dataclass(frozen=True)
class _Piece:
    """A ball or box in rational arithmetic: a constraint, or its projection onto some coordinates.

    ``a`` is the ball's centre or the box's low ends, ``b`` the box's high ends (empty for a
    ball), ``r`` the ball's radius (0 for a box).
    """

    ball: bool
    coords: tuple[int, ...]
    a: tuple[Fraction, ...]
    b: tuple[Fraction, ...]
    r: Fraction

    @staticmethod
    def of(con: Constraint) -> _Piece:
        if isinstance(con, Ball):
            return _Piece(True, con.coords, tuple(map(Fraction, con.center)), (), Fraction(con.radius))
        return _Piece(False, con.coords, tuple(map(Fraction, con.low)), tuple(map(Fraction, con.high)),
                      Fraction(0))

    def project(self, keep: frozenset[int] | set[int]) -> _Piece:
        """The projection onto the coordinates in ``keep`` (a ball of the same radius, or a box)."""
        idx = [k for k, i in enumerate(self.coords) if i in keep]
        return _Piece(self.ball, tuple(self.coords[k] for k in idx), tuple(self.a[k] for k in idx),
                      tuple(self.b[k] for k in idx) if not self.ball else (), self.r)


class _Undecided(Exception):
    """Internal: the exact tests cannot decide; carries the reason."""


def _sqrt_rational(x: Fraction) -> Fraction | None:
    """sqrt(x) if it is rational (numerator and denominator perfect squares), else None."""
    n, d = x.numerator, x.denominator
    rn, rd = math.isqrt(n), math.isqrt(d)
    return Fraction(rn, rd) if rn * rn == n and rd * rd == d else None


def _sign(terms: Sequence[tuple[Fraction, Fraction]], q: Fraction) -> int:
    """The sign (-1, 0, 1) of sum_i c_i sqrt(x_i) - q, exactly, for c_i >= 0 and x_i >= 0.

    Rational square roots are folded into q. With S the sum of the irrational ones
    (S > 0): if q <= 0 the sign is +1; else sign(S - q) = sign(S^2 - q^2), which for one
    term is sign(c^2 x - q^2) and for two is the sign of
    2 c_1 c_2 sqrt(x_1 x_2) - (q^2 - c_1^2 x_1 - c_2^2 x_2), one root fewer. For three
    or more, S is irrational and rational bounds on it decide.

    Raises:
        _Undecided: Three or more square roots whose sum agrees with q to 4096 bits.
    """
    irrational: list[tuple[Fraction, Fraction]] = []
    for c, x in terms:
        if c == 0 or x == 0:
            continue
        root = _sqrt_rational(x)
        if root is None:
            irrational.append((c, x))
        else:
            q -= c * root
    if not irrational:
        return (q < 0) - (q > 0)
    if q <= 0:
        return 1
    if len(irrational) == 1:
        c, x = irrational[0]
        d = c * c * x - q * q
        return (d > 0) - (d < 0)
    if len(irrational) == 2:
        (c1, x1), (c2, x2) = irrational
        return _sign([(2 * c1 * c2, x1 * x2)], q * q - c1 * c1 * x1 - c2 * c2 * x2)
    # Three or more: S is irrational (grouped by square-free part, the square roots of distinct
    # square-free integers are linearly independent over the rationals, and every coefficient
    # is positive), so S != q, and rational bounds on S of growing precision separate them.
    for bits in (64, 256, 1024, 4096):
        lo = hi = Fraction(0)
        for c, x in irrational:
            r_lo, r_hi = _sqrt_bounds(x, bits)
            lo += c * r_lo
            hi += c * r_hi
        if lo > q:
            return 1
        if hi < q:
            return -1
    raise _Undecided(f"a sum of {len(irrational)} square roots agrees with a number to 4096 bits")


def _sqrt_bounds(x: Fraction, bits: int) -> tuple[Fraction, Fraction]:
    """Rationals lo <= sqrt(x) <= hi, hi - lo = 2^-bits / denominator(x)."""
    n, d = x.numerator, x.denominator
    scale = 1 << bits
    r = math.isqrt(n * d * scale * scale)  # r <= sqrt(n d) scale < r + 1
    return Fraction(r, d * scale), Fraction(r + 1, d * scale)


def _gap(y: Fraction, lo: Fraction, hi: Fraction) -> Fraction:
    """Distance from y to the interval [lo, hi]."""
    return lo - y if y < lo else y - hi if y > hi else Fraction(0)


def _box_in_box(f: _Piece, q: _Piece) -> bool:
    """Whether the piece f lies in the box q (over f's coordinates, all of them q's)."""
    pos = {i: k for k, i in enumerate(q.coords)}
    for k, i in enumerate(f.coords):
        lo, hi = q.a[pos[i]], q.b[pos[i]]
        f_lo, f_hi = (f.a[k] - f.r, f.a[k] + f.r) if f.ball else (f.a[k], f.b[k])
        if f_lo < lo or f_hi > hi:
            return False
    return True


def _product_in(factors: Sequence[_Piece], q: _Piece) -> bool:
    """Whether the product of the factors (disjoint coordinates covering q's) lies in q.

    A box q: factor by factor. A ball q (centre c, radius R):
    sum_f sup_{z in f} |z - c_f|^2 <= R^2, with sup = the farthest corner for a box and
    (sqrt(D) + r)^2 = D + 2 r sqrt(D) + r^2 for a ball (D = |m - c_f|^2).
    """
    if not q.ball:
        return all(_box_in_box(f, q) for f in factors)
    pos = {i: k for k, i in enumerate(q.coords)}
    rational = Fraction(0)
    terms: list[tuple[Fraction, Fraction]] = []
    for f in factors:
        c = [q.a[pos[i]] for i in f.coords]
        if f.ball:
            d = sum(((m - y) ** 2 for m, y in zip(f.a, c, strict=True)), Fraction(0))
            rational += d + f.r * f.r
            terms.append((2 * f.r, d))
        else:
            corners = (max((lo - y) ** 2, (hi - y) ** 2) for lo, hi, y in zip(f.a, f.b, c, strict=True))
            rational += sum(corners, Fraction(0))
    return _sign(terms, q.r * q.r - rational) <= 0


def _star_meets(center: _Piece, leaves: Sequence[_Piece]) -> bool:
    """Whether the piece ``center`` meets the product of ``leaves`` (disjoint groups of its coordinates).

    A box centre: each leaf must meet the box's projection (intervals overlap; a ball
    leaf's clamped distance <= its radius). A ball centre (centre m, radius r):
    sum_j dist(m_j, leaf_j)^2 <= r^2, a ball leaf's distance being max(0, sqrt(D) - R).
    """
    pos = {i: k for k, i in enumerate(center.coords)}
    if not center.ball:
        for leaf in leaves:
            lo = [center.a[pos[i]] for i in leaf.coords]
            hi = [center.b[pos[i]] for i in leaf.coords]
            if leaf.ball:
                d2 = sum((_gap(y, a, b) ** 2 for y, a, b in zip(leaf.a, lo, hi, strict=True)), Fraction(0))
                if d2 > leaf.r * leaf.r:
                    return False
            elif any(max(a, la) > min(b, lb) for a, b, la, lb in zip(lo, hi, leaf.a, leaf.b, strict=True)):
                return False
        return True
    rational = Fraction(0)
    terms: list[tuple[Fraction, Fraction]] = []
    for leaf in leaves:
        m = [center.a[pos[i]] for i in leaf.coords]
        if leaf.ball:
            d = sum(((x - y) ** 2 for x, y in zip(m, leaf.a, strict=True)), Fraction(0))
            if d <= leaf.r * leaf.r:
                continue
            rational += d + leaf.r * leaf.r  # (sqrt(d) - R)^2 = d - 2 R sqrt(d) + R^2
            terms.append((2 * leaf.r, d))
        else:
            rational += sum((_gap(y, a, b) ** 2 for y, a, b in zip(m, leaf.a, leaf.b, strict=True)),
                            Fraction(0))
    # rational - sum(terms) <= r^2  <=>  sum(terms) - (rational - r^2) >= 0
    return _sign(terms, rational - center.r * center.r) >= 0


# -- floating-point geometry of single constraints ------------------------------------------


def _con_contains(con: Constraint, x: np.ndarray) -> np.ndarray:
    """Membership of the rows of x (n, dim) in the constraint's closed set."""
    z = x[:, list(con.coords)]
    if isinstance(con, Ball):
        d2: np.ndarray = np.sum((z - np.asarray(con.center)) ** 2, axis=1)
        return d2 <= con.radius * con.radius
    inside: np.ndarray = np.all((z >= np.asarray(con.low)) & (z <= np.asarray(con.high)), axis=1)
    return inside


def _con_center(con: Constraint) -> np.ndarray:
    if isinstance(con, Ball):
        return np.asarray(con.center, dtype=np.float64)
    return (np.asarray(con.low, dtype=np.float64) + np.asarray(con.high, dtype=np.float64)) / 2.0


def _con_project(con: Constraint, x: np.ndarray) -> np.ndarray:
    """The nearest point of the constraint's set to x (dim,), other coordinates unchanged."""
    out = x.copy()
    idx = list(con.coords)
    if isinstance(con, Ball):
        c = np.asarray(con.center)
        v = x[idx] - c
        norm = float(np.sqrt(np.sum(v * v)))
        if norm > con.radius:
            out[idx] = c + v * (con.radius / norm)
    else:
        out[idx] = np.clip(x[idx], con.low, con.high)
    return out


def _exact_in(con: Constraint, x: Sequence[float]) -> bool:
    """Exact membership of a point (all coordinates) in one constraint."""
    if isinstance(con, Ball):
        d2 = sum(((Fraction(x[i]) - Fraction(c)) ** 2 for i, c in zip(con.coords, con.center, strict=True)),
                 Fraction(0))
        return d2 <= Fraction(con.radius) ** 2
    return all(Fraction(lo) <= Fraction(x[i]) <= Fraction(hi)
               for i, lo, hi in zip(con.coords, con.low, con.high, strict=True))


def _all_in(cons: Iterable[Constraint], x: Sequence[float]) -> bool:
    return all(_exact_in(c, x) for c in cons)


def _float_in(cons: Iterable[Constraint], x: np.ndarray) -> bool:
    row = x.reshape(1, -1)
    return all(bool(_con_contains(c, row)[0]) for c in cons)


def _deepen(start: np.ndarray, toward: np.ndarray, inside: Iterable[Constraint]) -> np.ndarray:
    """A point of the segment from ``start`` to ``toward`` deeper in ``inside`` than ``start``.

    ``start`` lies in the convex set; the segment's points in it form an interval [0, s_max]
    of the parameter; the result is the point at s_max / 2 (found by bisection in floats).
    """
    cons = list(inside)
    lo, hi = 0.0, 1.0
    if _float_in(cons, toward):
        lo = 1.0
    else:
        for _ in range(60):
            mid = (lo + hi) / 2.0
            if _float_in(cons, start + mid * (toward - start)):
                lo = mid
            else:
                hi = mid
    out: np.ndarray = start + (lo / 2.0) * (toward - start)
    return out


# -- regions --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Region:
    """A product of closed balls and boxes over disjoint groups of coordinates of R^dim.

    Attributes:
        constraints: The balls and boxes; no coordinate appears in two.
        dim: The state's dimension (the length of the model's ``state`` list).
        coordinates: The coordinates' names, for messages (``x0, x1, ...`` when None).
        name: The condition's name, for messages ("" when unnamed).
    """

    constraints: tuple[Constraint, ...]
    dim: int
    coordinates: tuple[str, ...] | None = field(default=None, compare=False)
    name: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        constraints = tuple(self.constraints)
        object.__setattr__(self, "constraints", constraints)
        if isinstance(self.dim, bool) or not isinstance(self.dim, int) or self.dim < 1:
            raise RegionError(f"a region's dimension must be an integer >= 1, found {self.dim!r}")
        if not constraints:
            raise RegionError("a region needs at least one constraint")
        if self.coordinates is not None:
            object.__setattr__(self, "coordinates", tuple(self.coordinates))
            if len(self.coordinates) != self.dim:
                raise RegionError(f"{len(self.coordinates)} coordinate names for dimension {self.dim}")
        seen: dict[int, int] = {}
        for k, con in enumerate(constraints):
            if not isinstance(con, Ball | Box):
                raise RegionError(f"a constraint must be a Ball or a Box, found {type(con).__name__}")
            for i in con.coords:
                if i >= self.dim:
                    raise RegionError(f"coordinate index {i} outside a state of dimension {self.dim}")
                if i in seen:
                    raise RegionError(f"coordinate {self._coordinate(i)} appears in constraints {seen[i]} "
                                      f"and {k}; a coordinate may appear in at most one constraint")
                seen[i] = k

    # -- description ---------------------------------------------------------------------

    def _coordinate(self, i: int) -> str:
        return self.coordinates[i] if self.coordinates is not None else f"x{i}"

    def _names(self, coords: Iterable[int]) -> str:
        return "[" + ", ".join(self._coordinate(i) for i in coords) + "]"

    def describe(self) -> str:
        """The region in words: ``ball [x, y] center [5.5, 2.5] radius 0.5 and box [vx] low [0] high [1]``.

        Coordinates are named by :attr:`coordinates` (``x0``, ``x1``, ... without names).
        """
        parts = []
        for con in self.constraints:
            if isinstance(con, Ball):
                parts.append(f"ball {self._names(con.coords)} center "
                             f"[{', '.join(map(_num, con.center))}] radius {_num(con.radius)}")
            else:
                parts.append(f"box {self._names(con.coords)} low [{', '.join(map(_num, con.low))}] "
                             f"high [{', '.join(map(_num, con.high))}]")
        return " and ".join(parts)

    @property
    def constrained(self) -> tuple[int, ...]:
        """The coordinates some constraint names, ascending."""
        return tuple(sorted(i for con in self.constraints for i in con.coords))

    @property
    def free(self) -> tuple[int, ...]:
        """The coordinates no constraint names (unbounded), ascending."""
        named = set(self.constrained)
        return tuple(i for i in range(self.dim) if i not in named)

    def center(self, coords: Sequence[int] | None = None) -> Point:
        """The centre of the region over ``coords`` (default: all): balls' centres, boxes' midpoints.

        Raises:
            RegionError: A requested coordinate is unconstrained (the region has no centre there).
        """
        want = range(self.dim) if coords is None else coords
        point = self.point()
        free = set(self.free)
        bad = [i for i in want if i in free]
        if bad:
            raise RegionError(f"region {self.describe()} leaves {self._names(bad)} unconstrained: "
                              "it has no centre there")
        return tuple(float(point[i]) for i in want)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The smallest box holding the region: (low, high) per coordinate, -inf/inf where free."""
        low = np.full(self.dim, -np.inf)
        high = np.full(self.dim, np.inf)
        for con in self.constraints:
            idx = list(con.coords)
            if isinstance(con, Ball):
                c = np.asarray(con.center)
                low[idx], high[idx] = c - con.radius, c + con.radius
            else:
                low[idx], high[idx] = con.low, con.high
        return low, high

    def single_point(self) -> Point | None:
        """The region's only point if it is one (every coordinate in a box with low = high), else None."""
        if self.free or any(isinstance(c, Ball) or c.low != c.high for c in self.constraints):
            return None
        out = [0.0] * self.dim
        for con in self.constraints:
            assert isinstance(con, Box)
            for i, v in zip(con.coords, con.low, strict=True):
                out[i] = v
        return tuple(out)

    def point(self) -> np.ndarray:
        """A point of the region as a float array (dim,): balls' centres, boxes' midpoints, 0 where free."""
        x = np.zeros(self.dim)
        for con in self.constraints:
            x[list(con.coords)] = _con_center(con)
        return x

    # -- membership, distance, sampling --------------------------------------------------

    def _rows(self, points: np.ndarray | Sequence[float] | Sequence[Sequence[float]]) -> np.ndarray:
        x = np.asarray(points, dtype=np.float64)
        if x.ndim == 1:
            x = x.reshape(1, -1)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise RegionError(f"expected points of dimension {self.dim} (an (n, {self.dim}) array or one "
                              f"point), found shape {np.shape(points)}")
        return x

    def contains(self, points: np.ndarray | Sequence[float] | Sequence[Sequence[float]]) -> np.ndarray:
        """Which points lie in the (closed) region, in floating point.

        Args:
            points: An (n, dim) array, or one point of dim numbers (giving shape (1,)).

        Returns:
            A boolean array of shape (n,).

        Raises:
            RegionError: The points have the wrong dimension.
        """
        x = self._rows(points)
        out = np.ones(x.shape[0], dtype=bool)
        for con in self.constraints:
            out &= _con_contains(con, x)
        return out

    def contains_exact(self, point: Sequence[float]) -> bool:
        """Whether one point lies in the region, decided in rational arithmetic (the floats as given).

        Raises:
            RegionError: The point has the wrong dimension.
        """
        values = tuple(point)
        if len(values) != self.dim:
            raise RegionError(f"expected a point of dimension {self.dim}, found {len(values)} numbers")
        return _all_in(self.constraints, [float(v) for v in values])

    def distance(self, points: np.ndarray | Sequence[float] | Sequence[Sequence[float]]) -> np.ndarray:
        """Euclidean distance from each point to the region (0 inside).

        The region is a product, so the squared distance is the sum over constraints of
        the squared distance of the point's coordinates to that constraint's set:
        max(0, |z - c| - r)^2 for a ball, the squared clamped gap for a box; free
        coordinates add nothing.

        Returns:
            An array of shape (n,).
        """
        x = self._rows(points)
        total = np.zeros(x.shape[0])
        for con in self.constraints:
            z = x[:, list(con.coords)]
            if isinstance(con, Ball):
                gap = np.maximum(np.sqrt(np.sum((z - np.asarray(con.center)) ** 2, axis=1)) - con.radius, 0.0)
                total += gap * gap
            else:
                g = np.maximum(np.asarray(con.low) - z, 0.0) + np.maximum(z - np.asarray(con.high), 0.0)
                total += np.sum(g * g, axis=1)
        out: np.ndarray = np.sqrt(total)
        return out

    def sample(self, n: int, rng: np.random.Generator, low: Sequence[float] | np.ndarray | None = None,
               high: Sequence[float] | np.ndarray | None = None) -> np.ndarray:
        """n points drawn independently and uniformly from the region (bounded by low/high where free).

        Each ball over k coordinates is drawn uniformly: a direction from k standard normal
        draws, normalised, and a radius r U^(1/k) with U uniform on [0, 1) (a draw that
        rounding puts outside the closed ball is redrawn); each box uniformly per
        coordinate; a coordinate no constraint names uniformly on [low[i], high[i]]. The
        constraints are drawn in order, then the free coordinates, so a seeded ``rng``
        gives the same points every time.

        Args:
            n: Number of points (>= 0).
            rng: The random generator.
            low, high: Per-coordinate bounds (length dim) used for the free coordinates only.

        Returns:
            An (n, dim) float array.

        Raises:
            RegionError: A free coordinate has no finite bounds; the unbounded ones are named.
        """
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise RegionError(f"expected a number of points >= 0, found {n!r}")
        n = int(n)
        free = self.free
        lo_arr = hi_arr = None
        if free:
            unbounded = list(free)
            if low is not None and high is not None:
                lo_arr = np.asarray(low, dtype=np.float64).reshape(-1)
                hi_arr = np.asarray(high, dtype=np.float64).reshape(-1)
                if lo_arr.size != self.dim or hi_arr.size != self.dim:
                    raise RegionError(f"low and high need {self.dim} numbers each (one per coordinate), "
                                      f"found {lo_arr.size} and {hi_arr.size}")
                unbounded = [i for i in free if not (np.isfinite(lo_arr[i]) and np.isfinite(hi_arr[i])
                                                      and lo_arr[i] <= hi_arr[i])]
            if unbounded:
                raise RegionError(f"cannot sample region {self.describe()}: coordinates "
                                  f"{self._names(unbounded)} are unbounded; give finite low and high "
                                  "bounds for them")
        out = np.empty((n, self.dim))
        for con in self.constraints:
            idx = list(con.coords)
            if isinstance(con, Ball):
                out[:, idx] = self._ball_points(con, n, rng)
            else:
                out[:, idx] = rng.uniform(np.asarray(con.low), np.asarray(con.high), size=(n, len(idx)))
        if free:
            assert lo_arr is not None and hi_arr is not None
            f = list(free)
            out[:, f] = rng.uniform(lo_arr[f], hi_arr[f], size=(n, len(f)))
        return out

    @staticmethod
    def _ball_points(ball: Ball, n: int, rng: np.random.Generator) -> np.ndarray:
        k = len(ball.coords)
        c = np.asarray(ball.center)
        out = np.empty((n, k))
        todo = np.arange(n)
        while todo.size:
            g = rng.standard_normal((todo.size, k))
            norm = np.sqrt(np.sum(g * g, axis=1, keepdims=True))
            norm[norm == 0.0] = 1.0  # a zero draw (probability 0): any direction of radius 0 will do
            radius = ball.radius * rng.random((todo.size, 1)) ** (1.0 / k)
            out[todo] = c + g / norm * radius
            todo = todo[np.sum((out[todo] - c) ** 2, axis=1) > ball.radius * ball.radius]
        return out

    # -- exact relations -------------------------------------------------------------------

    @cached_property
    def _pieces(self) -> tuple[_Piece, ...]:
        return tuple(_Piece.of(c) for c in self.constraints)

    def _check_same_space(self, other: Region) -> None:
        if not isinstance(other, Region):
            raise RegionError(f"expected a Region, found {type(other).__name__}")
        if other.dim != self.dim:
            raise RegionError(f"regions of dimensions {self.dim} and {other.dim} cannot be compared")

    def _components(self, other: Region) -> list[tuple[list[int], list[int]]]:
        """Groups of (own constraint indices, other's) connected by shared coordinates."""
        owner_a = {i: k for k, con in enumerate(self.constraints) for i in con.coords}
        owner_b = {i: k for k, con in enumerate(other.constraints) for i in con.coords}
        seen_a: set[int] = set()
        seen_b: set[int] = set()
        out: list[tuple[list[int], list[int]]] = []
        for side, count in (("a", len(self.constraints)), ("b", len(other.constraints))):
            for start in range(count):
                if start in (seen_a if side == "a" else seen_b):
                    continue
                comp_a: list[int] = []
                comp_b: list[int] = []
                stack = [(side, start)]
                (seen_a if side == "a" else seen_b).add(start)
                while stack:
                    s, k = stack.pop()
                    (comp_a if s == "a" else comp_b).append(k)
                    cons = self.constraints if s == "a" else other.constraints
                    owners, seen, t = (owner_b, seen_b, "b") if s == "a" else (owner_a, seen_a, "a")
                    for i in cons[k].coords:
                        j = owners.get(i)
                        if j is not None and j not in seen:
                            seen.add(j)
                            stack.append((t, j))
                out.append((sorted(comp_a), sorted(comp_b)))
        return out

    def _contained(self, mine: Sequence[int], other: Region, theirs: Sequence[int]) -> int | None:
        """Index (into ``theirs``) of a constraint the product of ``mine`` does not project into, or None.

        None means: the part of this region over the component lies in the other's.
        """
        pieces = self._pieces
        for pos, j in enumerate(theirs):
            q = other._pieces[j]
            want = set(q.coords)
            factors = [pieces[k].project(want) for k in mine if want & set(pieces[k].coords)]
            covered = {i for f in factors for i in f.coords}
            if covered != want or not _product_in(factors, q):
                return pos
        return None

    def _meets(self, mine: Sequence[int], other: Region, theirs: Sequence[int]) -> bool:
        """Whether the component's parts of the two regions intersect (raises _Undecided)."""
        if not mine or not theirs:
            return True
        pa, pb = self._pieces, other._pieces
        if len(mine) == 1 or len(theirs) == 1:
            center, leaves = (pa[mine[0]], [pb[j] for j in theirs]) if len(mine) == 1 else \
                (pb[theirs[0]], [pa[k] for k in mine])
            keep = set(center.coords)
            return _star_meets(center, [leaf.project(keep) for leaf in leaves])
        for k in mine:
            for j in theirs:
                shared = set(pa[k].coords) & set(pb[j].coords)
                if shared and not _star_meets(pa[k].project(shared), [pb[j].project(shared)]):
                    return False
        if self._alternating(mine, other, theirs) is not None:
            return True
        names = self._names(sorted({i for k in mine for i in self.constraints[k].coords}
                                   | {i for j in theirs for i in other.constraints[j].coords}))
        raise _Undecided(
            f"over the coordinates {names} both regions have several constraints that overlap each "
            "other's coordinates; neither contains the other, no pair of constraints has disjoint "
            "projections and no common point was found (group the coordinates the same way in both)")

    def _alternating(self, mine: Sequence[int], other: Region, theirs: Sequence[int]) -> np.ndarray | None:
        """A common point of the component's parts found by alternating projections and confirmed
        exactly, or None.

        Both regions' points are tried as starts, each projected first onto either side, so
        that the answer does not depend on which region asks.
        """
        a = [self.constraints[k] for k in mine]
        b = [other.constraints[j] for j in theirs]
        for start in (self.point(), other.point()):
            for first, second in ((b, a), (a, b)):
                x = start
                for _ in range(100):
                    for cons in (first, second):
                        for con in cons:
                            x = _con_project(con, x)
                        values = x.tolist()
                        if _all_in(a, values) and _all_in(b, values):
                            return x
        return None

    def _undecidable(self, other: Region, exc: _Undecided) -> UndecidableRelationError:
        return UndecidableRelationError(self.name, other.name, str(exc))

    def relation(self, other: Region) -> Relation:
        """How this region relates to ``other``, decided exactly (see the module docstring).

        Returns:
            ``equal``, ``subset`` (a proper subset of other), ``superset``, ``disjoint`` or
            ``overlap`` (they meet and neither contains the other).

        Raises:
            RegionError: The dimensions differ.
            UndecidableRelationError: The exact tests cannot decide (names both regions, says why).
        """
        self._check_same_space(other)
        sub = sup = True
        undecided: _Undecided | None = None
        # Every component is tried, so that one found disjoint settles the answer even where
        # another cannot be decided.
        for mine, theirs in self._components(other):
            inside = outside = meets = None
            try:
                inside = self._contained(mine, other, theirs) is None
            except _Undecided as exc:
                undecided = undecided or exc
            try:
                outside = other._contained(theirs, self, mine) is None
            except _Undecided as exc:
                undecided = undecided or exc
            if inside or outside:
                meets = True  # one part contains the other, and both are non-empty
            else:
                try:
                    meets = self._meets(mine, other, theirs)
                except _Undecided as exc:
                    undecided = undecided or exc
            if meets is False:
                return "disjoint"
            sub = sub and bool(inside)
            sup = sup and bool(outside)
        if undecided is not None:
            raise self._undecidable(other, undecided)
        if sub and sup:
            return "equal"
        if sub:
            return "subset"
        if sup:
            return "superset"
        return "overlap"

    def relation_to_points(self, points: Iterable[Sequence[float]]) -> Relation:
        """How this region relates to a finite, non-empty set of points (exact membership).

        A region is infinite unless it is a single point (:meth:`single_point`), so it is
        never a subset of the points otherwise.

        Raises:
            RegionError: No points, or a point of the wrong dimension.
        """
        pts = [tuple(float(v) for v in p) for p in points]
        if not pts:
            raise RegionError("expected a non-empty set of points")
        inside = [self.contains_exact(p) for p in pts]
        only = self.single_point()
        if only is not None:
            if not any(inside):
                return "disjoint"
            return "equal" if all(inside) else "subset"  # the region is {only}, a point of the set
        if all(inside):
            return "superset"
        return "overlap" if any(inside) else "disjoint"

    def witness_intersection(self, other: Region) -> Point | None:
        """A point in both regions, or None if they are disjoint (for messages; floats, deep inside
        where the regions have room).

        Raises:
            UndecidableRelationError: As :meth:`relation`.
        """
        if self.relation(other) == "disjoint":
            return None
        x = np.zeros(self.dim)
        for mine, theirs in self._components(other):
            self._meet_point(mine, other, theirs, x)
        return tuple(float(v) for v in x)

    def _meet_point(self, mine: Sequence[int], other: Region, theirs: Sequence[int], x: np.ndarray) -> None:
        """Write into x a point of the component's intersection (known to be non-empty)."""
        a = [self.constraints[k] for k in mine]
        b = [other.constraints[j] for j in theirs]
        if not a or not b:
            for con in a or b:
                x[list(con.coords)] = _con_center(con)
            return
        if len(a) > 1 and len(b) > 1:
            found = self._alternating(mine, other, theirs)
            assert found is not None
            idx = sorted({i for con in (*a, *b) for i in con.coords})
            x[idx] = found[idx]
            return
        center, leaves = (a[0], b) if len(a) == 1 else (b[0], a)
        idx = list(center.coords)
        keep = set(idx)
        start = np.zeros(self.dim)
        start[idx] = _con_center(center)
        toward = start.copy()
        for leaf in leaves:
            shared = [i for i in leaf.coords if i in keep]
            other_coords = [i for i in leaf.coords if i not in keep]
            full = _con_center(leaf)
            pos = {i: k for k, i in enumerate(leaf.coords)}
            if isinstance(center, Ball):  # the leaf's nearest point to the ball's centre
                probe = np.zeros(self.dim)
                probe[list(leaf.coords)] = full
                probe[shared] = start[shared]
                start[shared] = _con_project(leaf, probe)[shared]
            else:  # the box's nearest point to the leaf's centre
                start[shared] = np.clip(full[[pos[i] for i in shared]],
                                        [center.low[idx.index(i)] for i in shared],
                                        [center.high[idx.index(i)] for i in shared])
            toward[shared] = full[[pos[i] for i in shared]]
            start[other_coords] = toward[other_coords] = full[[pos[i] for i in other_coords]]
        point = _deepen(start, toward, [center])
        cover = sorted(keep | {i for leaf in leaves for i in leaf.coords})
        x[cover] = point[cover]

    def witness_difference(self, other: Region) -> Point | None:
        """A point in this region and not in ``other``, or None if this region is a subset (for
        messages; floats).

        Raises:
            UndecidableRelationError: As :meth:`relation`.
        """
        try:
            found = None
            for mine, theirs in self._components(other):
                pos = self._contained(mine, other, theirs)
                if pos is not None:
                    found = (mine, other.constraints[theirs[pos]])
                    break
        except _Undecided as exc:
            raise self._undecidable(other, exc) from None
        if found is None:
            return None
        mine, q = found
        rep = self.point()
        if not _float_in([q], rep):
            return tuple(float(v) for v in rep)
        far = rep.copy()
        own = {i: self.constraints[k] for k in mine for i in self.constraints[k].coords}
        qi = {i: k for k, i in enumerate(q.coords)}
        loose = [i for i in q.coords if i not in own]
        if loose:  # q bounds a coordinate this region leaves free: go past q's extent there
            i = loose[0]
            edge = q.center[qi[i]] + q.radius if isinstance(q, Ball) else q.high[qi[i]]
            far[i] = edge + 1.0 + abs(edge)
            return tuple(float(v) for v in far)
        factors = [self.constraints[k] for k in mine if set(self.constraints[k].coords) & set(q.coords)]
        if isinstance(q, Box):  # some factor reaches past a face of q
            lo_q, hi_q = np.asarray(q.low), np.asarray(q.high)
            for con in factors:
                for k, i in enumerate(con.coords):
                    if i not in qi:
                        continue
                    if isinstance(con, Ball):
                        lo, hi = con.center[k] - con.radius, con.center[k] + con.radius
                    else:
                        lo, hi = con.low[k], con.high[k]
                    if lo < lo_q[qi[i]] or hi > hi_q[qi[i]]:
                        far[i] = lo if lo < lo_q[qi[i]] else hi
                        if isinstance(con, Ball):  # the ball's extreme point along axis i
                            rest = [j for j in con.coords if j != i]
                            far[rest] = np.asarray([con.center[con.coords.index(j)] for j in rest])
                        return self._outside(far, rep, q)
            return tuple(float(v) for v in far)
        c = {i: q.center[k] for k, i in enumerate(q.coords)}
        for con in factors:  # the farthest point of each factor from q's centre
            idx = [i for i in con.coords if i in qi]
            cq = np.asarray([c[i] for i in idx])
            sel = [con.coords.index(i) for i in idx]
            if isinstance(con, Ball):
                m = np.asarray(con.center)[sel]
                v = m - cq
                norm = float(np.sqrt(np.sum(v * v)))
                u = v / norm if norm > 0 else np.eye(len(idx))[0]
                far[idx] = m + con.radius * u
            else:
                lows, highs = np.asarray(con.low)[sel], np.asarray(con.high)[sel]
                far[idx] = np.where(np.abs(lows - cq) > np.abs(highs - cq), lows, highs)
        return self._outside(far, rep, q)

    @staticmethod
    def _outside(far: np.ndarray, rep: np.ndarray, q: Constraint) -> Point:
        """Between ``rep`` (in q) and ``far`` (outside q, in the region): the point halfway from
        where the segment leaves q to ``far``, so that it lies clearly outside q and inside the region."""
        lo, hi = 0.0, 1.0
        for _ in range(60):
            mid = (lo + hi) / 2.0
            if _float_in([q], rep + mid * (far - rep)):
                lo = mid
            else:
                hi = mid
        s = (hi + 1.0) / 2.0
        return tuple(float(v) for v in rep + s * (far - rep))
