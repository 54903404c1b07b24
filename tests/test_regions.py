"""hlm.regions: exact relations, witnesses, sampling, distance; region models through hlm-check,
PRISM and Storm."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from hlm import build_hlm, load_hlm, load_model, parse_model
from hlm.errors import RegionError, UndecidableRelationError
from hlm.model import RolloutCounts
from hlm.regions import Ball, Box, Region
from hlm_cli.check import main
from tests.conftest import MODELS, requires_storm
from verification.prism import to_prism
from verification.reachability import max_reach_graph

CONTINUOUS = MODELS / "continuous_labyrinth.yaml"


def ball(center: tuple[float, ...], radius: float, coords: tuple[int, ...] | None = None) -> Ball:
    return Ball(coords if coords is not None else tuple(range(len(center))), center, radius)


def box(low: tuple[float, ...], high: tuple[float, ...], coords: tuple[int, ...] | None = None) -> Box:
    return Box(coords if coords is not None else tuple(range(len(low))), low, high)


def region(*constraints: Ball | Box, dim: int = 2, name: str = "") -> Region:
    return Region(constraints, dim, name=name)


UNIT = region(ball((0.0, 0.0), 1.0))


# -- relations, each solved by hand -----------------------------------------------------------


def test_nested_balls() -> None:
    big = region(ball((0.0, 0.0), 2.0))
    assert UNIT.relation(big) == "subset" and big.relation(UNIT) == "superset"
    # centre distance 1 = 2 - 1: internally tangent, still inside (closed balls)
    assert region(ball((1.0, 0.0), 1.0)).relation(big) == "subset"
    # a little further out: d^2 = 1.0201 > (r2 - r1)^2 = 1, and the balls meet
    off = region(ball((1.01, 0.0), 1.0))
    assert off.relation(big) == "overlap"
    outside = off.witness_difference(big)
    assert outside is not None and off.contains(outside)[0] and not big.contains(outside)[0]


def test_tangent_balls_overlap_in_one_point() -> None:
    other = region(ball((2.0, 0.0), 1.0))
    assert UNIT.relation(other) == other.relation(UNIT) == "overlap"
    assert UNIT.witness_intersection(other) == pytest.approx((1.0, 0.0), abs=1e-12)
    assert UNIT.contains_exact((1.0, 0.0)) and other.contains_exact((1.0, 0.0))


def test_disjoint_balls() -> None:
    other = region(ball((2.5, 0.0), 1.0))
    assert UNIT.relation(other) == "disjoint"
    assert UNIT.witness_intersection(other) is None
    assert UNIT.witness_difference(other) == (0.0, 0.0)


def test_touching_decided_exactly_not_in_floats() -> None:
    # 0.1 + 0.2 rounds to the centre distance 0.30000000000000004, but exactly the radii sum
    # to 0.3000000000000000166..., less than that distance: the balls are disjoint.
    d = 0.1 + 0.2
    a, b = Region((ball((0.0,), 0.1),), 1), Region((ball((d,), 0.2),), 1)
    assert abs(a.center()[0] - b.center()[0]) <= 0.1 + 0.2  # what floats say: they touch
    assert a.relation(b) == "disjoint"


def test_box_inside_ball_and_corner_on_the_sphere() -> None:
    assert region(box((-0.7, -0.7), (0.7, 0.7))).relation(UNIT) == "subset"  # corner^2 = 0.98
    assert UNIT.relation(region(box((-0.7, -0.7), (0.7, 0.7)))) == "superset"
    # 3-4-5: the corner (0.75, 1) lies exactly on the sphere of radius 1.25 (closed: inside)
    rect = region(box((-0.75, -1.0), (0.75, 1.0)))
    assert rect.relation(region(ball((0.0, 0.0), 1.25))) == "subset"
    assert rect.relation(region(ball((0.0, 0.0), math.nextafter(1.25, 0.0)))) == "overlap"


def test_box_corner_just_outside_a_ball() -> None:
    sq = region(box((-0.71, -0.71), (0.71, 0.71)))  # corner^2 = 1.0082 > 1, faces inside
    assert sq.relation(UNIT) == "overlap" and UNIT.relation(sq) == "overlap"
    corner = sq.witness_difference(UNIT)
    assert corner is not None and sq.contains(corner)[0] and not UNIT.contains(corner)[0]
    assert corner[0] > 0.7 and corner[1] > 0.7  # near the corner (0.71, 0.71)
    rim = UNIT.witness_difference(sq)
    assert rim is not None and UNIT.contains(rim)[0] and not sq.contains(rim)[0]


def test_ball_crossing_a_box_face() -> None:
    slab = region(box((0.0, -1.0), (1.0, 1.0)))
    disc = region(ball((1.0, 0.0), 0.5))
    assert disc.relation(slab) == "overlap"
    both = disc.witness_intersection(slab)
    only = disc.witness_difference(slab)
    assert both is not None and disc.contains(both)[0] and slab.contains(both)[0]
    assert only is not None and disc.contains(only)[0] and not slab.contains(only)[0]
    # moved inside the slab, it is a subset; past the face by more than its radius, disjoint
    assert region(ball((0.5, 0.0), 0.5)).relation(slab) == "subset"
    assert region(ball((1.6, 0.0), 0.5)).relation(slab) == "disjoint"


def test_equal_regions() -> None:
    a = Region((ball((5.5, 2.5), 0.5, (0, 1)), ball((0.0, 0.0), 0.5, (2, 3))), 4)
    b = Region((ball((0.0, 0.0), 0.5, (2, 3)), ball((5.5, 2.5), 0.5, (0, 1))), 4)  # other order
    assert a.relation(b) == "equal"
    # in one coordinate a ball is an interval
    assert Region((ball((0.0,), 1.0),), 1).relation(Region((box((-1.0,), (1.0,)),), 1)) == "equal"
    assert a.witness_difference(b) is None


def test_constraints_over_different_coordinate_groups() -> None:
    door = Region((ball((5.5, 2.5), 0.5, (0, 1)), ball((0.0, 0.0), 0.5, (2, 3))), 4)
    # a box per position coordinate and a velocity box: the door's ball lies in [5, 6] x [2, 3]
    cell = Region((box((5.0,), (6.0,), (0,)), box((2.0,), (3.0,), (1,)),
                   box((-1.0, -1.0), (1.0, 1.0), (2, 3))), 4)
    assert door.relation(cell) == "subset" and cell.relation(door) == "superset"
    # the positions meet, the velocities do not: disjoint
    fast = Region((box((5.0, 2.0), (6.0, 3.0), (0, 1)), ball((2.0, 0.0), 1.0, (2, 3))), 4)
    assert door.relation(fast) == "disjoint"
    # a ball over three coordinates against a box and a ball over parts of them: the squared
    # distances add, 0.6^2 + (0.6 - 0.1)^2 = 0.61 <= 1 (meet), 0.9^2 + 0.5^2 = 1.06 > 1 (not)
    sphere = Region((ball((0.0, 0.0, 0.0), 1.0),), 3)
    near = Region((box((0.6,), (2.0,), (0,)), ball((0.6, 0.0), 0.1, (1, 2))), 3)
    far = Region((box((0.9,), (2.0,), (0,)), ball((0.6, 0.0), 0.1, (1, 2))), 3)
    assert sphere.relation(near) == "overlap" and sphere.relation(far) == "disjoint"
    point = sphere.witness_intersection(near)
    assert point is not None and sphere.contains(point)[0] and near.contains(point)[0]


def test_two_balls_inside_one_ball() -> None:
    # sup of |z|^2 over the product = (|m1| + r1)^2 + (|m2| + r2)^2, with irrational |m1|
    pair = Region((ball((0.3, 0.1), 0.3, (0, 1)), ball((0.2,), 0.2, (2,))), 3)
    sphere = Region((ball((0.0, 0.0, 0.0), 1.0),), 3)
    assert (math.hypot(0.3, 0.1) + 0.3) ** 2 + 0.4**2 < 1  # 0.532...
    assert pair.relation(sphere) == "subset"
    wide = Region((ball((0.5, 0.1), 0.5, (0, 1)), ball((0.2,), 0.5, (2,))), 3)
    assert (math.hypot(0.5, 0.1) + 0.5) ** 2 + 0.7**2 > 1
    assert wide.relation(sphere) == "overlap"


def test_three_balls_inside_one_ball() -> None:
    # three irrational square roots: decided by rational bounds on them
    three = Region((ball((0.1, 0.1), 0.2, (0, 1)), ball((0.1, 0.2), 0.2, (2, 3)),
                    ball((0.2, 0.3), 0.2, (4, 5))), 6)
    sup = sum((math.hypot(*c) + 0.2) ** 2 for c in ((0.1, 0.1), (0.1, 0.2), (0.2, 0.3)))
    assert sup == pytest.approx(0.34142**2 + 0.42361**2 + 0.56056**2, abs=1e-4)  # 0.6102
    inside = Region((ball((0.0,) * 6, math.sqrt(sup) + 1e-9),), 6)
    outside = Region((ball((0.0,) * 6, math.sqrt(sup) - 1e-9),), 6)
    assert three.relation(inside) == "subset"
    assert three.relation(outside) == "overlap"


def test_unbounded_coordinate() -> None:
    position = Region((ball((5.5, 2.5), 0.5, (0, 1)),), 4)  # the velocity is free
    door = Region((ball((5.5, 2.5), 0.5, (0, 1)), ball((0.0, 0.0), 0.5, (2, 3))), 4)
    assert door.relation(position) == "subset" and position.relation(door) == "superset"
    fast = position.witness_difference(door)
    assert fast is not None and position.contains(fast)[0] and not door.contains(fast)[0]
    # a strip, free in y, is no subset of a ball however large
    strip = region(box((0.0,), (1.0,), (0,)))
    assert strip.relation(region(ball((0.0, 0.0), 100.0))) == "overlap"
    assert strip.free == (1,) and strip.constrained == (0,)


def test_undecidable_relation_names_both_conditions() -> None:
    # A = {x^2 + y^2 <= 1, z^2 + w^2 <= 1} and B = {(y - 2)^2 + (z - 0.5)^2 <= 1,
    # w^2 + (x - 0.5)^2 <= 1} meet only where y = 1, x = 0, z = 0.5: each has two balls over the
    # other's coordinates, no pair of projections is disjoint, and alternating projections only
    # approach the common points.
    a = Region((ball((0.0, 0.0), 1.0, (0, 1)), ball((0.0, 0.0), 1.0, (2, 3))), 4, name="left")
    b = Region((ball((2.0, 0.5), 1.0, (1, 2)), ball((0.0, 0.5), 1.0, (3, 0))), 4, name="right")
    assert a.contains_exact((0.0, 1.0, 0.5, 0.0)) and b.contains_exact((0.0, 1.0, 0.5, 0.0))
    with pytest.raises(UndecidableRelationError, match=re.escape(
            "cannot decide exactly how 'left' and 'right' relate (subset, disjoint or partly "
            "overlapping): over the coordinates [x0, x1, x2, x3] both regions have several "
            "constraints")) as info:
        a.relation(b)
    assert info.value.first == "left" and info.value.second == "right"
    # moved apart in x (B's second ball), the projections onto x are disjoint: decided
    c = Region((ball((2.0, 0.5), 1.0, (1, 2)), ball((0.0, 3.0), 1.0, (3, 0))), 4)
    assert a.relation(c) == "disjoint"


def test_points_relation_and_single_points() -> None:
    assert UNIT.relation_to_points([(0.0, 0.0), (0.5, 0.5)]) == "superset"
    assert UNIT.relation_to_points([(0.0, 0.0), (2.0, 0.0)]) == "overlap"
    assert UNIT.relation_to_points([(2.0, 0.0)]) == "disjoint"
    dot = region(box((1.0, 2.0), (1.0, 2.0)))
    assert dot.single_point() == (1.0, 2.0) and UNIT.single_point() is None
    assert dot.relation_to_points([(1, 2)]) == "equal"
    assert dot.relation_to_points([(1, 2), (0, 0)]) == "subset"


def _random_region(rng: np.random.Generator, dim: int) -> Region:
    """Balls and boxes (two-decimal data) over a random grouping of some of the coordinates."""
    order = [int(i) for i in rng.permutation(dim)]
    used = order[:max(1, dim - int(rng.integers(0, dim + 1)))]
    cons: list[Ball | Box] = []
    i = 0
    while i < len(used):
        size = int(rng.integers(1, len(used) - i + 1))
        coords, i = tuple(used[i:i + size]), i + size
        if rng.random() < 0.5:
            cons.append(Ball(coords, tuple(np.round(rng.uniform(-2, 2, size), 2)),
                             float(np.round(rng.uniform(0.2, 2), 2))))
        else:
            low = np.round(rng.uniform(-2, 2, size), 2)
            cons.append(Box(coords, tuple(low), tuple(low + np.round(rng.uniform(0, 3, size), 2))))
    return Region(tuple(cons), dim)


def test_relations_agree_with_samples_and_witnesses() -> None:
    """Random pairs: the exact relation is symmetric, samples of A never contradict it, and the
    witnesses lie where they should (up to rounding)."""
    rng = np.random.default_rng(0)
    seen: dict[str, int] = {}
    flip = {"subset": "superset", "superset": "subset"}
    for t in range(1000):
        dim = int(rng.integers(1, 5))
        a, b = _random_region(rng, dim), _random_region(rng, dim)
        try:
            rel = a.relation(b)
        except UndecidableRelationError:
            continue
        seen[rel] = seen.get(rel, 0) + 1
        assert b.relation(a) == flip.get(rel, rel)
        in_b = b.contains(a.sample(200, np.random.default_rng(t), [-6.0] * dim, [6.0] * dim))
        both, only = a.witness_intersection(b), a.witness_difference(b)
        if rel == "disjoint":
            assert not in_b.any() and both is None
        elif rel in ("subset", "equal"):
            assert in_b.all() and only is None
        else:
            assert both is not None and only is not None
            assert a.distance(both)[0] <= 1e-9 and b.distance(both)[0] <= 1e-9
            assert a.distance(only)[0] <= 1e-9 and b.distance(only)[0] > 0
    assert set(seen) == {"overlap", "disjoint", "subset", "superset"} and min(seen.values()) >= 50


# -- membership, distance, description, sampling ---------------------------------------------


def test_contains_closed_and_shapes() -> None:
    door = Region((ball((5.5, 2.5), 0.5, (0, 1)), ball((0.0, 0.0), 0.5, (2, 3))), 4)
    pts = np.array([[5.5, 2.5, 0.0, 0.0], [6.0, 2.5, 0.0, 0.5], [6.0, 2.5, 0.0, 0.51], [5.0, 3.0, 0, 0]])
    assert door.contains(pts).tolist() == [True, True, False, False]
    assert door.contains([5.5, 2.5, 0.3, 0.3]).shape == (1,)
    with pytest.raises(RegionError, match=re.escape("expected points of dimension 4")):
        door.contains([1.0, 2.0])


def test_distance_is_separable() -> None:
    door = Region((ball((0.0, 0.0), 1.0, (0, 1)), box((-1.0,), (1.0,), (2,))), 4)
    pts = np.array([[3.0, 0.0, 0.0, 9.0], [0.0, 0.0, 3.0, 0.0], [3.0, 0.0, -2.0, 0.0], [0.5, 0.5, 1.0, 7.0]])
    assert door.distance(pts) == pytest.approx([2.0, 2.0, math.sqrt(2.0**2 + 1.0**2), 0.0])


def test_describe_and_center() -> None:
    door = Region((ball((5.5, 2.5), 0.5, (0, 1)), ball((0.0, 0.0), 0.5, (2, 3))), 4,
                  coordinates=("x", "y", "vx", "vy"))
    assert door.describe() == ("ball [x, y] center [5.5, 2.5] radius 0.5 and "
                               "ball [vx, vy] center [0, 0] radius 0.5")
    assert Region((box((9.0, 16.0), (11.0, 18.0), (0, 1)),), 4, coordinates=("x", "y", "vx", "vy")
                  ).describe() == "box [x, y] low [9, 16] high [11, 18]"
    assert door.center((0, 1)) == (5.5, 2.5)
    with pytest.raises(RegionError, match=re.escape("leaves [vx] unconstrained")):
        Region((ball((5.5, 2.5), 0.5, (0, 1)),), 4, coordinates=("x", "y", "vx", "vy")).center((2,))


@pytest.mark.parametrize("k", [1, 2, 3])
def test_sampling_is_uniform_in_a_ball(k: int) -> None:
    outer = Region((ball((1.0,) * k, 2.0),), k)
    inner = Region((ball((1.0,) * k, 1.0),), k)
    n = 20_000
    pts = outer.sample(n, np.random.default_rng(7))
    assert pts.shape == (n, k) and outer.contains(pts).all()
    # P(inside the half-radius ball) = (1/2)^k; the count is binomial
    p = 0.5**k
    hits = int(inner.contains(pts).sum())
    assert abs(hits - n * p) <= 4 * math.sqrt(n * p * (1 - p))
    # and each coordinate's mean is the centre's
    assert np.abs(pts.mean(axis=0) - 1.0).max() <= 4 * 2.0 / math.sqrt(n)


def test_sampling_a_product_with_free_coordinates() -> None:
    r = Region((box((0.0,), (2.0,), (0,)), ball((0.0, 0.0), 0.5, (2, 3))), 4)
    low, high = [0, -3.0, 0, 0], [0, 3.0, 0, 0]
    a = r.sample(5000, np.random.default_rng(1), low, high)
    b = r.sample(5000, np.random.default_rng(1), low, high)
    assert np.array_equal(a, b)  # seeded: the same points
    assert r.contains(a).all() and a[:, 1].min() >= -3.0 and a[:, 1].max() <= 3.0
    assert stats.kstest(a[:, 0], stats.uniform(0.0, 2.0).cdf).pvalue > 1e-3
    assert stats.kstest(a[:, 1], stats.uniform(-3.0, 6.0).cdf).pvalue > 1e-3
    with pytest.raises(RegionError, match=re.escape("coordinates [x1] are unbounded")):
        r.sample(3, np.random.default_rng(1))


def test_malformed_regions() -> None:
    with pytest.raises(RegionError, match=re.escape("radius must be a finite number > 0, found 0.0")):
        Ball((0,), (0.0,), 0.0)
    with pytest.raises(RegionError, match=re.escape("low end 2.0 exceeds its high end 1.0")):
        Box((0,), (2.0,), (1.0,))
    with pytest.raises(RegionError, match=re.escape("coordinate x0 appears in constraints 0 and 1")):
        Region((ball((0.0, 0.0), 1.0), box((0.0,), (1.0,), (0,))), 2)
    with pytest.raises(RegionError, match=re.escape("regions of dimensions 2 and 3 cannot be compared")):
        UNIT.relation(Region((ball((0.0,), 1.0),), 3))


# -- bounds from counts at region entry sets --------------------------------------------------


def test_region_entry_counts_bound_an_average_only() -> None:
    from verification.bounds import lower_bound, upper_bound
    from verification.subsystem_bounds import subsystem_bound

    rs = (RolloutCounts(95, 100, (1.5, 1.5, 0.0, 0.0)), RolloutCounts(190, 200))  # a point and pooled
    b = subsystem_bound("c1", rs, 0.01, entry_regions=["start"])
    assert b.scope == "pooled" and b.lower == 0.0 and b.entry_regions == ("start",)
    assert b.average_lower == pytest.approx(lower_bound(285, 300, 0.99))
    assert b.upper == pytest.approx(upper_bound(285, 300, 0.99))
    assert "averaged over the sampled entry distribution" in b.note and "lower bound 0" in b.note
    ok = subsystem_bound("c1", rs, 0.01, entry_regions=["start"], accept_pooled=True)
    assert ok.lower == pytest.approx(lower_bound(285, 300, 0.99)) and "not on the minimum" in ok.note


def test_successes_needed_at_a_region_entry(tmp_path: Path) -> None:
    from verification.certify import certify_hlm, successes_needed

    path = _with(tmp_path, {n: "rollouts: {successes: 300, trials: 300}" for n in PAPER})
    hlm = load_hlm(str(path))
    assert successes_needed(certify_hlm(hlm, 0.99), "c1", 0.99) == ((None, None),)
    accepted = successes_needed(certify_hlm(hlm, 0.99, accept_pooled=True), "c1", 0.99)
    assert len(accepted) == 1 and accepted[0][0] is None and isinstance(accepted[0][1], int)


# -- region models: the continuous labyrinth and hlm-check ------------------------------------

# The discrete labyrinth's second Table 1 situation: the safe route c1 -> c3 -> c8 -> c10 -> c11.
PAPER = {"c0": 0.95, "c1": 0.99, "c2": 0.0, "c3": 0.99, "c4": 0.88, "c5": 1.0, "c6": 0.0, "c7": 0.0,
         "c8": 0.99, "c9": 1.0, "c10": 0.99, "c11": 0.99}


def _with(tmp_path: Path, values: dict[str, str]) -> Path:
    """A copy of the continuous labyrinth with extra subsystem fields (YAML flow text) per name."""
    lines = []
    for line in CONTINUOUS.read_text().splitlines():
        m = re.match(r"  (c\d+): \{(.*)\}$", line)
        if m and m.group(1) in values:
            line = f"  {m.group(1)}: {{{m.group(2)}, {values[m.group(1)]}}}"
        lines.append(line)
    path = tmp_path / "continuous.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_continuous_labyrinth_loads_and_builds() -> None:
    spec = load_model(CONTINUOUS)
    assert spec.coordinates == ("x", "y", "vx", "vy") and spec.initial == (1.5, 1.5, 0.0, 0.0)
    assert spec.threshold == 0.95 and all(s.horizon == 600 for s in spec.subsystems)
    door = spec.conditions["start_east_door"]
    assert door.states == () and door.region is not None
    assert door.region.describe() == ("ball [x, y] center [5.5, 2.5] radius 0.5 and "
                                      "ball [vx, vy] center [0, 0] radius 0.5")
    assert door.contains_state((5.9, 2.5, 0.0, -0.4)) and not door.contains_state((5.5, 2.5, 0.6, 0.0))
    goal = spec.conditions["goal"].region
    assert goal is not None and goal.center((0, 1)) == (1.5, 18.5)
    hlm = build_hlm(spec)  # composable: it builds
    assert hlm.n_states == 12 and sum(s.kind == "inner" for s in hlm.states) == 10
    init = hlm.states[hlm.initial]
    assert init.env_states == ((1.5, 1.5, 0.0, 0.0),) and init.label == "{c0,c1}"
    idx = hlm.index
    # c6 <-> c7 is a real cycle: c7 ends in c6's entry set
    assert hlm.succ[idx["c7"]] == hlm.states.index(next(s for s in hlm.states if s.label == "{c6}"))
    assert hlm.succ[idx["c6"]] == hlm.states.index(next(s for s in hlm.states if s.label == "{c7}"))
    assert hlm.succ[idx["c9"]] == hlm.succ[idx["c11"]] == hlm.goal
    assert hlm.states[hlm.goal].conditions == ("goal",)
    assert hlm.states[hlm.succ[idx["c1"]]].conditions == ("start_east_door",)
    assert hlm.states[hlm.fail].conditions == () and hlm.states[hlm.fail].env_states == ()


def test_continuous_labyrinth_without_estimates_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([str(CONTINUOUS)]) == 2
    assert "no success_prob, exact_values or rollouts for c0, c1" in capsys.readouterr().err


def test_check_on_the_continuous_labyrinth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _with(tmp_path, {n: f"success_prob: {p}" for n, p in PAPER.items()})
    assert main([str(path), "--json"]) == 0
    check = json.loads(capsys.readouterr().out)["check"]
    assert check["route"] == ["c1", "c3", "c8", "c10", "c11"]
    assert check["max_probability"] == pytest.approx(0.99**5, abs=1e-15)  # 0.9509900499
    assert main([str(path), "--threshold", "0.96"]) == 1  # 0.951 < 0.96
    out = capsys.readouterr().out
    assert "route: c1 -> c3 -> c8 -> c10 -> c11" in out and "does not hold" in out
    # with c0 and c4 at 0.99 the lava route wins: 0.99 * 0.99 * 1 * 1 = 0.9801
    lava = _with(tmp_path, {n: f"success_prob: {PAPER[n] if n not in ('c0', 'c4') else 0.99}"
                            for n in PAPER})
    assert main([str(lava)]) == 0
    out = capsys.readouterr().out
    assert "route: c0 -> c4 -> c5 -> c9" in out and "'goal': 0.9801 (exact graph method)" in out


def test_synthesis_on_the_continuous_labyrinth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _with(tmp_path, {n: f"success_prob: {p}" for n, p in PAPER.items()})
    assert main([str(path), "--synthesize", "--threshold", "0.99", "--json"]) == 0
    syn = json.loads(capsys.readouterr().out)["synthesis"]
    # the smallest raise of the estimates that reaches 0.99: the safe route's five subsystems
    # from 0.99 to 0.99^(1/5) (5 x 0.008 in all) rather than the lava route's c0 and c4 to
    # sqrt(0.99) (0.045 + 0.115)
    assert syn["route"] == ["c1", "c3", "c8", "c10", "c11"]
    rows = {r["name"]: r for r in syn["subsystems"]}
    for name in syn["route"]:
        assert rows[name]["required"] == pytest.approx(0.99 ** (1 / 5), abs=1e-9)
    assert rows["c0"]["required"] == pytest.approx(0.95)
    assert syn["objective"] == pytest.approx(5 * (0.99 ** (1 / 5) - 0.99), abs=1e-9)


def test_confidence_on_the_continuous_labyrinth(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _with(tmp_path, {n: "rollouts: {successes: 3000, trials: 3000}" for n in PAPER})
    # counts from region entry sets bound averages only: lower bound 0 by default
    assert main([str(path), "--confidence", "0.99"]) == 1
    out = capsys.readouterr().out
    assert "counts from region entry sets (c0, c1, c3, c4, c5, c8, c9, c10, c11) certify nothing" in out
    assert "averaged over the sampled entry distribution" in out
    assert main([str(path), "--confidence", "0.99", "--accept-pooled", "--json"]) == 0
    cert = json.loads(capsys.readouterr().out)["certificate"]
    share = 0.01 / 9  # c2, c6, c7 cannot lie on a route to the goal
    lower = share ** (1 / 3000)  # Clopper-Pearson with no failure: alpha^(1/n)
    rows = {r["name"]: r for r in cert["subsystems"]}
    assert rows["c4"]["scope"] == "pooled" and rows["c4"]["lower"] == pytest.approx(lower, rel=1e-12)
    assert rows["c4"]["entry_regions"] == ["start_south_door"]
    assert "averaged over the sampled entry distribution" in rows["c4"]["note"]
    assert "minimum" in rows["c4"]["note"] and "infimum" not in cert["statement"]
    assert cert["route"] == ["c0", "c4", "c5", "c9"]  # four steps beat five at equal bounds
    assert cert["value"] == pytest.approx(lower**4, rel=1e-12) and cert["kind"] == "pooled"
    assert cert["value"] >= 0.95 and cert["certified"] is True  # 0.9910
    assert "averaged over the sampled entry distribution" in cert["statement"]


def test_region_cli_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = CONTINUOUS.read_text().replace("center: [5.5, 2.5], radius: 0.5", "center: [5.5, 2.5], radius: 0")
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    assert main([str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert re.search(re.escape(f"hlm-check: error: {path}:") + r"\d+: " + re.escape(
        "conditions.start_east_door.region[0].radius: expected a radius > 0, found 0"), err), err


def test_region_cli_not_composable_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # c11 enters a corridor ball 0.75 m west of the one c10 ends in: c10's exit set partly
    # overlaps c11's entry set (centre distance 0.75 < 0.5 + 0.5).
    text = CONTINUOUS.read_text().replace(
        "  c11: {entry: corridor,", "  c11: {entry: corridor_west,").replace(
        "subsystems:\n", "  corridor_west:\n    region:\n"
        "      - {ball: [x, y], center: [9.75, 17.5], radius: 0.5}\n"
        "      - {ball: [vx, vy], center: [0, 0], radius: 0.5}\nsubsystems:\n")
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    assert main([str(path)]) == 2
    err = capsys.readouterr().err
    assert "subsystems.c10.exit: 'c10' and 'c11' are not composable: the exit set of 'c10' ('corridor') " \
           "partly overlaps the entry set of 'c11' (state [" in err
    points = re.findall(r"\[([^\]]+)\]", err.split("not composable")[1])
    both, only = (tuple(float(v) for v in p.split(", ")) for p in points[:2])
    spec = load_model(path)
    corridor, west = spec.conditions["corridor"], spec.conditions["corridor_west"]
    assert corridor.contains(both)[0] and west.contains(both)[0]
    assert corridor.contains(only)[0] and not west.contains(only)[0]


def test_prism_export_of_a_region_model(tmp_path: Path) -> None:
    path = _with(tmp_path, {n: f"success_prob: {p}" for n, p in PAPER.items()})
    hlm = load_hlm(str(path))
    export = to_prism(hlm, threshold=0.95)
    text = export.model
    assert export.parametric and text.count("const double p_") == 12
    assert "//   hlm_s=0: {c0,c1}  [1.5, 1.5, 0.0, 0.0]\n" in text
    assert "//   hlm_s=2: {c2,c3}  conditions start_east_door\n" in text
    assert "//   hlm_s=10: goal  conditions goal\n" in text
    assert "  [c1] hlm_s=0 -> p_c1 : (hlm_s'=2) + (1 - p_c1) : (hlm_s'=11);" in text
    # the cycle: c6 from the middle door's class to the bottom's, c7 back
    assert "  [c6] hlm_s=3 -> p_c6 : (hlm_s'=7) + (1 - p_c6) : (hlm_s'=11);" in text
    assert "  [c7] hlm_s=7 -> p_c7 : (hlm_s'=3) + (1 - p_c7) : (hlm_s'=11);" in text


@requires_storm
def test_storm_agrees_on_a_region_model(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from verification.storm import check_prism

    path = _with(tmp_path, {n: f"success_prob: {p}" for n, p in PAPER.items()})
    hlm = load_hlm(str(path))
    p = hlm.estimates()
    model_path, _ = to_prism(hlm, p, threshold=0.95).write(tmp_path / "c.prism")
    result = check_prism(model_path)
    assert result.value == pytest.approx(0.99**5, abs=1e-9)
    assert result.value == pytest.approx(max_reach_graph(hlm, p).value, abs=1e-9)
    assert result.policy[hlm.initial] == "c1"
    assert main([str(path), "--storm"]) == 0
    out = capsys.readouterr().out
    assert "storm (sound floating point): 0.9509900499" in out and ": agrees" in out


def test_region_and_listed_conditions_together() -> None:
    text = """\
version: 1
state: [x, y]
initial: [0, 0]
target: goal
conditions:
  home: [[0, 0]]
  pad:
    region:
      - {ball: [x, y], center: [3, 0], radius: 1}
  spot: [[3.5, 0]]
  goal:
    region:
      - {box: [x, y], low: [9, -1], high: [11, 1]}
subsystems:
  go: {entry: home, exit: spot, horizon: 5, success_prob: 0.9}
  finish: {entry: pad, exit: goal, horizon: 5, success_prob: 0.8}
"""
    hlm = build_hlm(parse_model(text))
    # 'spot' (a listed state) lies in the region 'pad': it is in finish's entry set
    assert [s.label for s in hlm.states] == ["{go}", "{finish}", "goal", "fail"]
    assert hlm.states[1].env_states == ((3.5, 0),) and hlm.states[1].conditions == ("spot",)
    assert max_reach_graph(hlm, hlm.estimates()).value == pytest.approx(0.72)
