"""Interval MDPs: a hand-solved cycle, our robust value iteration against Storm's, and the
interval HLM against the graph method at its lower and upper bounds."""

from __future__ import annotations

import re

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from hlm import build_hlm, load_hlm
from hlm.errors import BackendError, ParameterError
from tests.conftest import MODELS, requires_storm
from tests.strategies import random_specs
from verification.interval import (
    IntervalMDP,
    check_interval_hlm_storm,
    check_interval_mdp_storm,
    interval_hlm,
    interval_hlm_reach,
    max_reach_interval_mdp,
)
from verification.reachability import max_reach_graph

TOL = 1e-9


def _imdp(n: int, rows: list[tuple[int, dict[int, tuple[float, float]]]]) -> IntervalMDP:
    """An interval MDP from (state, {successor: (lower, upper)}) rows, grouped by state in order."""
    r, c, lo, up = [], [], [], []
    for i, (_, entries) in enumerate(rows):
        for t, (a, b) in sorted(entries.items()):
            r.append(i)
            c.append(t)
            lo.append(a)
            up.append(b)
    shape = (len(rows), n)
    lmat = sp.csr_matrix((lo, (r, c)), shape=shape)
    umat = sp.csr_matrix((up, (r, c)), shape=shape)
    states = [s for s, _ in rows]
    group = np.searchsorted(states, np.arange(n + 1)).astype(np.int64)
    return IntervalMDP(lower=lmat, upper=umat, row_group=group)


# States 0, 1; goal 2; failure 3. From 1 nature may send mass back to 0, to the goal or to failure.
CYCLE = [(0, {1: (0.99, 0.999), 3: (0.001, 0.01)}),
         (1, {0: (0.98, 0.998), 2: (0.001, 0.002), 3: (0.001, 0.019)})]
TARGET = np.array([False, False, True, False])


def test_cycle_by_hand() -> None:
    imdp = _imdp(4, CYCLE)
    # Robust: nature fills failure first. v0 = 0.99 v1, v1 = 0.98 v0 + 0.001.
    robust = max_reach_interval_mdp(imdp, TARGET, "robust")
    v1 = 0.001 / (1 - 0.98 * 0.99)
    assert robust.values[1] == pytest.approx(v1, abs=TOL)
    assert robust.values[0] == pytest.approx(0.99 * v1, abs=TOL)
    assert robust.gap <= 1e-12
    # Cooperative: nature fills the goal, then state 0. v0 = 0.999 v1, v1 = 0.997 v0 + 0.002.
    coop = max_reach_interval_mdp(imdp, TARGET, "cooperative")
    w1 = 0.002 / (1 - 0.997 * 0.999)
    assert coop.values[1] == pytest.approx(w1, abs=TOL)
    assert coop.values[0] == pytest.approx(0.999 * w1, abs=TOL)


def test_nature_can_cut_a_zero_lower_bound() -> None:
    """A self-loop in [0, 1] beside the goal in [0, 1]: robust value 0, cooperative 1."""
    imdp = _imdp(2, [(0, {0: (0.0, 1.0), 1: (0.0, 1.0)})])
    target = np.array([False, True])
    assert max_reach_interval_mdp(imdp, target, "robust").upper[0] <= 1e-12
    assert max_reach_interval_mdp(imdp, target, "cooperative").lower[0] >= 1 - 1e-12


@requires_storm
def test_storm_rejects_zero_lower_bounds() -> None:
    imdp = _imdp(2, [(0, {0: (0.0, 1.0), 1: (0.0, 1.0)})])
    with pytest.raises(BackendError, match=re.escape("needs every transition's lower bound > 0")):
        check_interval_mdp_storm(imdp, np.array([False, True]))
    hlm = load_hlm(str(MODELS / "two_rooms_cycle.yaml"))
    with pytest.raises(BackendError, match=re.escape("not so for a_to_b")):
        check_interval_hlm_storm(hlm, [0.0, 0.5, 0.3, 0.4], [0.9, 0.8, 0.4, 0.5])


@requires_storm
def test_cycle_agrees_with_storm() -> None:
    imdp = _imdp(4, CYCLE)
    for mode in ("robust", "cooperative"):
        ours = max_reach_interval_mdp(imdp, TARGET, mode)  # type: ignore[arg-type]
        storm = check_interval_mdp_storm(imdp, TARGET, mode)  # type: ignore[arg-type]
        assert np.max(np.abs(ours.values - storm)) <= TOL


def _random_imdp(rng: np.random.Generator, n: int) -> tuple[IntervalMDP, np.ndarray]:
    """n states (the last two absorbing: goal, failure), 1-3 choices each, 2-4 successors per
    choice with 0 < lower <= upper < 1 around a random distribution."""
    rows: list[tuple[int, dict[int, tuple[float, float]]]] = []
    for s in range(n - 2):
        for _ in range(int(rng.integers(1, 4))):
            succ = rng.choice(n, size=int(rng.integers(2, 5)), replace=False)
            p = rng.dirichlet(np.ones(succ.size))
            width = rng.uniform(0, 0.5, succ.size) * p
            rows.append((s, {int(t): (float(q - w / 2 + 1e-3), float(min(q + w / 2, 0.999)))
                             for t, q, w in zip(succ, p, width, strict=True)}))
    rows.sort(key=lambda row: row[0])
    # Make the intervals feasible: scale the lower bounds so they sum to at most 1.
    fixed = []
    for s, entries in rows:
        total = sum(a for a, _ in entries.values())
        scale = min(1.0, 0.999 / total)
        entries = {t: (a * scale, max(b, a * scale)) for t, (a, b) in entries.items()}
        if sum(b for _, b in entries.values()) < 1:
            t0 = next(iter(entries))
            a, b = entries[t0]
            entries[t0] = (a, min(0.999, b + 1 - sum(b2 for _, b2 in entries.values())))
        fixed.append((s, entries))
    target = np.zeros(n, dtype=bool)
    target[n - 2] = True
    return _imdp(n, fixed), target


@requires_storm
@pytest.mark.parametrize("seed", range(6))
def test_random_interval_mdps_agree_with_storm(seed: int) -> None:
    rng = np.random.default_rng(seed)
    imdp, target = _random_imdp(rng, int(rng.integers(4, 25)))
    for mode in ("robust", "cooperative"):
        ours = max_reach_interval_mdp(imdp, target, mode)  # type: ignore[arg-type]
        storm = check_interval_mdp_storm(imdp, target, mode)  # type: ignore[arg-type]
        assert ours.gap <= 1e-12
        assert np.max(np.abs(ours.values - storm)) <= TOL


def _bounds(rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray]:
    lo = rng.uniform(0.05, 0.95, k)
    return lo, np.minimum(lo + rng.uniform(0.0, 0.1, k), 0.99)


@pytest.mark.parametrize("model", ["labyrinth", "labyrinth_lava", "shared_entry", "two_rooms_cycle"])
def test_interval_hlm_is_the_hlm_at_its_bounds(model: str) -> None:
    hlm = load_hlm(str(MODELS / f"{model}.yaml"))
    lo, up = _bounds(np.random.default_rng(1), len(hlm.subsystems))
    robust = interval_hlm_reach(hlm, lo, up, "robust")
    coop = interval_hlm_reach(hlm, lo, up, "cooperative")
    assert np.max(np.abs(robust.values - max_reach_graph(hlm, lo).values)) <= TOL
    assert np.max(np.abs(coop.values - max_reach_graph(hlm, up).values)) <= TOL
    assert robust.value <= coop.value


@requires_storm
@pytest.mark.parametrize("model", ["labyrinth", "labyrinth_lava", "shared_entry", "two_rooms_cycle"])
def test_interval_hlm_agrees_with_storm_robust(model: str) -> None:
    hlm = load_hlm(str(MODELS / f"{model}.yaml"))
    lo, up = _bounds(np.random.default_rng(2), len(hlm.subsystems))
    for mode in ("robust", "cooperative"):
        ours = interval_hlm_reach(hlm, lo, up, mode)  # type: ignore[arg-type]
        storm = check_interval_hlm_storm(hlm, lo, up, mode)  # type: ignore[arg-type]
        assert np.max(np.abs(ours.values - storm)) <= TOL


@settings(max_examples=25, deadline=None)
@given(random_specs(), st.integers(0, 2**32 - 1))
def test_random_interval_hlms(spec: object, seed: int) -> None:
    hlm = build_hlm(spec)  # type: ignore[arg-type]
    lo, up = _bounds(np.random.default_rng(seed), len(hlm.subsystems))
    robust = interval_hlm_reach(hlm, lo, up, "robust")
    coop = interval_hlm_reach(hlm, lo, up, "cooperative")
    assert np.all((robust.values >= -TOL) & (robust.values <= coop.values + TOL) & (coop.values <= 1 + TOL))


def test_interval_hlm_validation() -> None:
    hlm = load_hlm(str(MODELS / "two_rooms_cycle.yaml"))
    message = "lower bound of 'b_to_a' (0.9) exceeds its upper bound (0.8)"
    with pytest.raises(ParameterError, match=re.escape(message)):
        interval_hlm(hlm, [0.5, 0.9, 0.3, 0.4], [0.9, 0.8, 0.4, 0.5])
    with pytest.raises(ParameterError, match="admit no distribution"):
        _imdp(2, [(0, {0: (0.1, 0.2), 1: (0.1, 0.2)})])
