"""verification.certify: the union-bound certificate (Theorem 1 at the lower bounds), coverage of
a data-chosen meta-policy, successes needed, and the look policy's error spending."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from scipy import stats

from hlm import build_hlm, load_model, parse_model
from hlm.errors import ParameterError
from hlm.model import RolloutCounts
from tests.conftest import MODELS
from verification.bounds import (
    consecutive_successes_needed,
    lower_bound,
)
from verification.certify import (
    certify,
    certify_hlm,
    look_confidence,
    relevant_subsystems,
    successes_needed,
)
from verification.rounding import lower_sig
from verification.whitebox import exact_subsystem_value, explicit_mdp, simulate_rollouts

# -- bounds: closed forms -----------------------------------------------------
# -- per-state bounds in a certificate ---------------------------------------

def _two_state_subsystem(rng: np.random.Generator) -> tuple[RolloutCounts, RolloutCounts, float]:
    """1,000 simulated rollouts from each entry state of a white-box subsystem (0.999 and 0.85)."""
    mdp = explicit_mdp({"east": {"go": {"exit": 0.999, "lava": 0.001}},
                        "west": {"go": {"exit": 0.85, "lava": 0.15}}}, failure=["lava"])
    policy = {"east": "go", "west": "go"}
    exact = exact_subsystem_value(mdp, policy, ["east", "west"], ["exit"], horizon=5)
    east = simulate_rollouts(mdp, policy, "east", ["exit"], 5, 1000, rng)
    west = simulate_rollouts(mdp, policy, "west", ["exit"], 5, 1000, rng)
    return east, west, exact.value


TWO_ENTRY = """\
version: 1
initial: east
target: goal
conditions: {{east: [east], west: [west], goal: [goal]}}
subsystems:
  cross:
    entry: [east, west]
    exit: goal
    horizon: 5
    rollouts: {rollouts}
  walk: {{entry: east, exit: west, horizon: 5, rollouts: {{successes: 100000, trials: 100000}}}}
"""


def test_infimum_over_entry_states_is_not_certified_where_the_pooled_estimate_passes() -> None:
    east, west, exact = _two_state_subsystem(np.random.default_rng(7))
    assert exact == pytest.approx(0.85, abs=1e-15)
    per_state = (f"[{{state: east, successes: {east.successes}, trials: 1000}}, "
                 f"{{state: west, successes: {west.successes}, trials: 1000}}]")
    pooled = f"{{successes: {east.successes + west.successes}, trials: 2000}}"
    cert = certify_hlm(build_hlm(parse_model(TWO_ENTRY.format(rollouts=per_state))), 0.99)
    naive = certify_hlm(build_hlm(parse_model(TWO_ENTRY.format(rollouts=pooled))), 0.99)
    cross, cross_pooled = cert.bound_of("cross"), naive.bound_of("cross")
    # alpha = 0.01 split over the two relevant subsystems; no split over the entry states.
    assert cert.covered == ("cross", "walk") and cert.alpha_share == pytest.approx(0.005)
    assert cross.scope == "per-state" and cross.worst_state == "west"
    assert cross.lower == pytest.approx(lower_bound(west.successes, 1000, 0.995))
    assert cross.lower < 0.9 and not cert.holds(0.9)
    assert cert.value == pytest.approx(cross.lower) and cert.route == ("cross",)
    # The pooled estimate (about 0.92) and its bound pass 0.9, but only for the average.
    assert cross_pooled.estimate == pytest.approx(0.92, abs=0.01)
    # Issue 12 item 3: by default pooled counts certify nothing (lower bound 0); the bound on
    # the average is reported as what the opt-in would give, and the opt-in says what it assumes.
    assert cross_pooled.scope == "pooled" and cross_pooled.lower == 0.0 and not naive.holds(0.9)
    assert "not the minimum over entry states that Theorem 1 needs" in cross_pooled.note
    assert naive.value_with_pooled is not None and naive.value_with_pooled >= 0.9
    opted = certify_hlm(build_hlm(parse_model(TWO_ENTRY.format(rollouts=pooled))), 0.99,
                        accept_pooled=True)
    assert opted.holds(0.9) and opted.kind == "pooled"
    assert opted.value == pytest.approx(naive.value_with_pooled)
    assert "if the task enters cross with the entry-state distribution" in opted.statement
    # Knowing the MDP: the exact value, no confidence spent on it.
    hlm = build_hlm(parse_model(TWO_ENTRY.format(rollouts=per_state)))
    exact_cert = certify(hlm, {"walk": hlm.model.subsystem("walk").rollouts}, 0.99, exact={"cross": exact})
    assert exact_cert.value == pytest.approx(0.85) and exact_cert.covered == ("walk",)



def _labyrinth_with_counts(trials: int = 1000) -> str:
    text = (MODELS / "labyrinth.yaml").read_text()
    return re.sub(r"success_prob: ([0-9.]+)",
                  lambda m: f"rollouts: {{successes: {round(float(m.group(1)) * trials)}, trials: {trials}}}",
                  text)


def test_labyrinth_certificate_by_hand() -> None:
    hlm = build_hlm(parse_model(_labyrinth_with_counts()))
    cert = certify_hlm(hlm, 0.99)
    # c2 -> c6 -> c7 leads to middle_door_north, which no subsystem starts from: irrelevant.
    assert cert.covered == ("c0", "c1", "c3", "c4", "c5", "c8", "c9", "c10", "c11")
    share = 0.01 / 9
    assert cert.alpha_share == pytest.approx(share)
    lo99 = stats.beta.ppf(share, 990, 11)
    assert cert.route == ("c1", "c3", "c8", "c10", "c11")
    assert cert.value == pytest.approx(lo99**5, rel=1e-12)
    # Issue 12 item 5: the bound is printed rounded down (0.8865588... -> 0.886558, not 0.886559).
    assert lower_sig(lo99**5) == "0.886558" and f"{lo99**5:.6g}" == "0.886559"
    assert cert.statement == "P(task) >= 0.886558 with confidence >= 0.99"
    assert cert.bound_of("c5").lower == pytest.approx(share ** (1 / 1000), rel=1e-12)
    for name in ("c2", "c6", "c7"):
        assert cert.bound_of(name).lower == 0.0
        assert cert.bound_of(name).note == ("cannot lie on a route to the goal, so not in the union bound: "
                                            "lower bound 0")
    # The point estimates give 0.99^5 = 0.951; the certificate is lower.
    assert cert.value < 0.95 < 0.99**5
    # Hoeffding is looser; Sidak gives a (slightly) larger share.
    assert certify_hlm(hlm, 0.99, "hoeffding").value < cert.value
    sidak = certify_hlm(hlm, 0.99, split="sidak")
    assert sidak.alpha_share == pytest.approx(1 - 0.99 ** (1 / 9)) and sidak.value > cert.value
    everything = certify_hlm(hlm, 0.99, cover="all")
    assert len(everything.covered) == 12 and everything.value < cert.value


def test_fixed_policy_splits_alpha_over_its_route() -> None:
    hlm = build_hlm(parse_model(_labyrinth_with_counts()))
    free = certify_hlm(hlm, 0.99)
    fixed = certify_hlm(hlm, 0.99, policy=free.policy)
    assert fixed.fixed_policy and fixed.covered == ("c1", "c3", "c8", "c10", "c11")
    assert fixed.value == pytest.approx(stats.beta.ppf(0.002, 990, 11) ** 5, rel=1e-12)
    assert fixed.value > free.value
    assert fixed.bound_of("c0").note == ("not on the fixed policy's route, so not in the union bound: "
                                         "lower bound 0")


def test_successes_needed_per_entry_state() -> None:
    east, west, _ = _two_state_subsystem(np.random.default_rng(7))
    per_state = (f"[{{state: east, successes: {east.successes}, trials: 1000}}, "
                 f"{{state: west, successes: {west.successes}, trials: 1000}}]")
    cert = certify_hlm(build_hlm(parse_model(TWO_ENTRY.format(rollouts=per_state))), 0.99)
    need = dict(successes_needed(cert, "cross", 0.9))
    assert need["east"] == 0  # 0.999 of 1,000 already clears 0.9
    m = need["west"]
    assert m == consecutive_successes_needed(west.successes, 1000, 0.9, 0.995) and m is not None and m > 0
    # Without rollouts: from scratch, at the share of all nine relevant subsystems (alpha / 9).
    bare = certify_hlm(build_hlm(load_model(MODELS / "labyrinth.yaml")), 0.99)
    assert len(bare.candidates) == 9 and bare.covered == ()
    from_scratch = math.ceil(math.log(0.01 / 9) / math.log(0.99))
    assert successes_needed(bare, "c1", 0.99) == (((1, 1, 0), from_scratch),)


def test_subsystems_without_rollouts_have_lower_bound_zero() -> None:
    spec = load_model(MODELS / "labyrinth.yaml")  # point estimates only
    cert = certify_hlm(build_hlm(spec), 0.99)
    assert cert.value == 0.0 and cert.covered == () and cert.route == ()
    assert all(b.scope == "none" and b.note == "no rollouts: lower bound 0" for b in cert.subsystems)


def test_relevant_subsystems_of_the_bundled_models() -> None:
    hlm = build_hlm(load_model(MODELS / "labyrinth.yaml"))
    assert [hlm.subsystems[c] for c in relevant_subsystems(hlm)] == [
        "c0", "c1", "c3", "c4", "c5", "c8", "c9", "c10", "c11"]
    cycle = build_hlm(load_model(MODELS / "two_rooms_cycle.yaml"))
    assert len(relevant_subsystems(cycle)) == 4


def test_certificate_errors() -> None:
    hlm = build_hlm(parse_model(_labyrinth_with_counts()))
    with pytest.raises(ParameterError, match="unknown subsystem 'c99'"):
        certify(hlm, {"c99": ()}, 0.99)
    with pytest.raises(ParameterError,
                       match=re.escape("confidence must lie strictly between 0 and 1, found 0")):
        certify_hlm(hlm, 0)
    with pytest.raises(ParameterError, match="the policy needs one entry per HLM state"):
        certify_hlm(hlm, 0.99, policy=(0,))


CHOICE = """\
version: 1
initial: s
target: g
conditions: {s: [s], m: [m], g: [g]}
subsystems:
  direct: {entry: s, exit: g, horizon: 5, success_prob: 0.9}
  first: {entry: s, exit: m, horizon: 5, success_prob: 0.95}
  second: {entry: m, exit: g, horizon: 5, success_prob: 0.95}
"""


def test_certificate_coverage_with_a_data_chosen_policy() -> None:
    """Over 3,000 replications, P(true value of the chosen policy < certified value) <= alpha."""
    hlm = build_hlm(parse_model(CHOICE))
    true_p = {"direct": 0.9, "first": 0.95, "second": 0.95}
    rng = np.random.default_rng(3)
    alpha, n, reps = 0.1, 200, 3000
    errors = 0
    for _ in range(reps):
        data = {c: (RolloutCounts(int(rng.binomial(n, p)), n),) for c, p in true_p.items()}
        cert = certify(hlm, data, 1 - alpha)
        truth = math.prod(true_p[c] for c in cert.route) if cert.route else 0.0
        errors += truth < cert.value
    assert errors / reps <= alpha


def test_splitting_alpha_over_the_chosen_route_only_is_not_valid() -> None:
    """Ten equal subsystems (p = 0.9): the data pick the luckiest. Our split covers all ten and
    keeps the error <= alpha; bounding only the chosen one at full alpha errs most of the time."""
    text = ("version: 1\ninitial: s\ntarget: g\nconditions: {s: [s], g: [g]}\nsubsystems:\n"
            + "".join(f"  d{i}: {{entry: s, exit: g, horizon: 5}}\n" for i in range(10)))
    hlm = build_hlm(parse_model(text))
    rng = np.random.default_rng(4)
    alpha, reps = 0.1, 2000
    ours = naive = 0
    for _ in range(reps):
        data = {f"d{i}": (RolloutCounts(int(rng.binomial(200, 0.9)), 200),) for i in range(10)}
        cert = certify(hlm, data, 1 - alpha)
        assert len(cert.covered) == 10
        ours += cert.value > 0.9
        naive += certify(hlm, data, 1 - alpha, policy=cert.policy).value > 0.9
    assert ours / reps <= alpha < 0.5 < naive / reps


# -- sequential certification ------------------------------------------------------------
# -- repeated looks ------------------------------------------------------------------------


def test_look_confidence_spends_at_most_alpha_over_any_number_of_looks() -> None:
    assert look_confidence(0.9, 1) == pytest.approx(0.95)
    assert look_confidence(0.9, 4) == pytest.approx(1 - 0.1 / 20)
    spent = sum(1 - look_confidence(0.99, k) for k in range(1, 100_001))
    assert spent == pytest.approx(0.01 * (1 - 1 / 100_001), rel=1e-9)
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ParameterError, match="look must be an integer >= 1"):
            look_confidence(0.9, bad)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="confidence"):
        look_confidence(1.0, 1)


def test_stopping_at_the_first_look_that_holds_is_false_at_most_alpha_of_the_time() -> None:
    """A subsystem with p = 0.94 < T = 0.95 is certified afresh (Clopper-Pearson, 300 new rollouts)
    after each of 40 trainings; the run stops at the first certificate that holds. At a fixed
    confidence of 0.9, 40% of runs end with a false certificate (measured); with the looks'
    spending, 1%. (Hoeffding's bound hardly ever errs here, so it would show nothing.)"""
    p, threshold, n, looks, runs, confidence = 0.94, 0.95, 300, 40, 4000, 0.9
    alpha = 1 - confidence

    def least_successes(level: float) -> int:  # the certificate holds iff successes >= this
        k = n
        while k >= 0 and lower_bound(k, n, level) >= threshold:
            k -= 1
        return k + 1

    fixed = least_successes(confidence)
    spent = np.array([least_successes(look_confidence(confidence, k)) for k in range(1, looks + 1)])
    assert np.all(np.diff(spent) >= 0)  # later looks ask for more
    successes = np.random.default_rng(7).binomial(n, p, size=(runs, looks))
    false_fixed = np.mean(np.any(successes >= fixed, axis=1))
    false_spent = np.mean(np.any(successes >= spent, axis=1))
    se = math.sqrt(alpha * (1 - alpha) / runs)
    assert false_spent <= alpha + 3 * se, false_spent
    assert false_fixed > 3 * alpha, false_fixed

