"""The interval product of a task: robust and cooperative values against the product check at
the interval's ends, and against Storm's interval value iteration, on random models and co-safe
formulas (those of :mod:`tests.test_ltl`)."""

from __future__ import annotations

import random

import numpy as np
import pytest

pytest.importorskip("spot", reason="needs Spot: pip install 'hlm-toolkit[ltl]'")

from hlm.errors import ParameterError
from hlm.io import parse_model
from hlm.labelled import build_labelled_hlm
from verification.interval import check_interval_mdp_storm, max_reach_interval_mdp
from verification.product import build_product, check_task
from verification.task_interval import interval_product, interval_task_reach

from .test_ltl import _co_safe_formulas, _random_model


def _cases(n: int, seed: int, top: float = 1.0) -> list[tuple[object, np.ndarray, np.ndarray]]:
    """Random products with bounds l in [0.05, 0.9] and u in [l, min(l + 0.3, top)]."""
    rng = random.Random(seed)
    nrng = np.random.default_rng(seed)
    out = []
    for f in _co_safe_formulas(n, seed=seed):
        product = build_product(build_labelled_hlm(parse_model(_random_model(rng, f))))
        k = len(product.hlm.subsystems)
        lo = nrng.uniform(0.05, 0.9, k)
        out.append((product, lo, np.minimum(top, lo + nrng.uniform(0.0, 0.3, k))))
    return out


def test_the_interval_product_is_the_check_at_its_ends_where_no_failure_satisfies() -> None:
    checked = 0
    for product, lo, up in _cases(120, seed=21):
        if product.failure_satisfies:  # type: ignore[attr-defined]
            continue
        robust = interval_task_reach(product, lo, up, "robust")  # type: ignore[arg-type]
        coop = interval_task_reach(product, lo, up, "cooperative")  # type: ignore[arg-type]
        assert robust.value == pytest.approx(check_task(product, lo).value, abs=1e-9)  # type: ignore[arg-type]
        assert coop.value == pytest.approx(check_task(product, up).value, abs=1e-9)  # type: ignore[arg-type]
        assert robust.value <= coop.value + 1e-12
        checked += 1
    assert checked >= 60


def test_the_interval_product_agrees_with_storm() -> None:
    pytest.importorskip("stormpy", reason="needs stormpy: pip install 'hlm-toolkit[storm]'")
    for product, lo, up in _cases(40, seed=5, top=0.95):  # Storm needs lower bounds > 0
        imdp = interval_product(product, lo, up)  # type: ignore[arg-type]
        target = product.known == 1  # type: ignore[attr-defined]
        for mode in ("robust", "cooperative"):
            ours = max_reach_interval_mdp(imdp, target, mode)  # type: ignore[arg-type]
            storm = check_interval_mdp_storm(imdp, target, mode)  # type: ignore[arg-type]
            assert abs(float(ours.values[0]) - float(storm[0])) <= 1e-5, mode


def test_where_a_failure_satisfies_the_ends_bound_every_shared_parameter() -> None:
    """The rectangular relaxation lets nature choose per product state: its robust value is at most,
    its cooperative at least, the task's value at every shared p in the box."""
    rng = np.random.default_rng(3)
    seen = 0
    for product, lo, up in _cases(200, seed=8):
        if not product.failure_satisfies:  # type: ignore[attr-defined]
            continue
        seen += 1
        with pytest.raises(ParameterError, match="a failure can satisfy this task"):
            interval_task_reach(product, lo, up)  # type: ignore[arg-type]
        imdp = interval_product(product, lo, up)  # type: ignore[arg-type]
        target = product.known == 1  # type: ignore[attr-defined]
        robust = max_reach_interval_mdp(imdp, target, "robust").lower[0]
        coop = max_reach_interval_mdp(imdp, target, "cooperative").upper[0]
        for _ in range(5):
            p = rng.uniform(lo, up)
            assert robust - 1e-12 <= check_task(product, p).value <= coop + 1e-12  # type: ignore[arg-type]
    assert seen >= 5
