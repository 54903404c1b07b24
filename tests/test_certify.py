"""Certification from rollout counts: bounds against closed forms, per-state subsystem bounds,
the union-bound certificate, and the sequential tests' error rates."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from hlm import build_hlm, load_model, parse_model
from hlm.errors import ParameterError
from hlm.model import RolloutCounts
from tests.conftest import MODELS
from verification.bounds import (
    _cp_width,
    _cp_worst_width,
    consecutive_successes_needed,
    lower_bound,
    rollouts_needed,
    upper_bound,
)
from verification.certify import (
    certify,
    certify_hlm,
    look_confidence,
    relevant_subsystems,
    successes_needed,
)
from verification.rounding import lower_sig
from verification.sequential import SequentialTest
from verification.subsystem_bounds import subsystem_bound
from verification.whitebox import exact_subsystem_value, explicit_mdp, simulate_rollouts

BOUNDS = ("clopper-pearson", "hoeffding")


@st.composite
def counts(draw: st.DrawFn, max_trials: int = 5000) -> tuple[int, int]:
    n = draw(st.integers(0, max_trials))
    return draw(st.integers(0, n)), n


confidences = st.floats(0.5, 0.9999)


# -- bounds: closed forms -----------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 10, 300, 10_000])
@pytest.mark.parametrize("alpha", [0.05, 0.01, 1e-4])
def test_clopper_pearson_zero_failures_is_alpha_root(n: int, alpha: float) -> None:
    assert lower_bound(n, n, 1 - alpha) == pytest.approx(alpha ** (1 / n), rel=1e-12)
    assert upper_bound(0, n, 1 - alpha) == pytest.approx(1 - alpha ** (1 / n), rel=1e-12, abs=1e-15)


def test_hoeffding_closed_form_and_the_issue_figure() -> None:
    # 0.97 - sqrt(ln(100) / 600)
    assert lower_bound(291, 300, 0.99, "hoeffding") == pytest.approx(0.97 - math.sqrt(math.log(100) / 600),
                                                                     abs=1e-15)
    # The issue's labyrinth figure: 292/300 = 0.973 gives a Hoeffding lower bound of 0.903 at 95%.
    assert round(lower_bound(292, 300, 0.95, "hoeffding"), 3) == 0.903
    assert upper_bound(150, 300, 0.99, "hoeffding") == pytest.approx(0.5 + math.sqrt(math.log(100) / 600),
                                                                      abs=1e-15)
    assert upper_bound(291, 300, 0.99, "hoeffding") == 1.0  # clipped
    assert lower_bound(0, 0, 0.99) == 0.0 and upper_bound(0, 0, 0.99, "hoeffding") == 1.0


@settings(max_examples=200, deadline=None)
@given(counts(), confidences)
def test_clopper_pearson_solves_its_defining_equation(kn: tuple[int, int], confidence: float) -> None:
    """L is the p with P_p(K >= k) = delta; U the p with P_p(K <= k) = delta."""
    k, n = kn
    delta = 1 - confidence
    if k > 0:
        assert stats.binom.sf(k - 1, n, lower_bound(k, n, confidence)) == pytest.approx(delta, rel=1e-6)
    if k < n:
        assert stats.binom.cdf(k, n, upper_bound(k, n, confidence)) == pytest.approx(delta, rel=1e-6)


@settings(max_examples=300, deadline=None)
@given(counts(), confidences, st.sampled_from(BOUNDS))
def test_bounds_are_monotone(kn: tuple[int, int], confidence: float, bound: str) -> None:
    k, n = kn
    lo, up = lower_bound(k, n, confidence, bound), upper_bound(k, n, confidence, bound)  # type: ignore[arg-type]
    assert 0.0 <= lo <= k / max(n, 1) <= 1.0 or n == 0
    assert lo <= up
    # One more success raises both bounds; one more failure lowers both.
    assert lower_bound(k + 1, n + 1, confidence, bound) >= lo  # type: ignore[arg-type]
    assert upper_bound(k + 1, n + 1, confidence, bound) >= up - 1e-15  # type: ignore[arg-type]
    assert lower_bound(k, n + 1, confidence, bound) <= lo + 1e-15  # type: ignore[arg-type]
    assert upper_bound(k, n + 1, confidence, bound) <= up + 1e-15  # type: ignore[arg-type]
    if k < n:
        assert lower_bound(k + 1, n, confidence, bound) >= lo  # type: ignore[arg-type]
    # More confidence, wider bounds.
    tighter = 1 - (1 - confidence) / 2
    assert lower_bound(k, n, tighter, bound) <= lo + 1e-15  # type: ignore[arg-type]
    assert upper_bound(k, n, tighter, bound) >= up - 1e-15  # type: ignore[arg-type]


@settings(max_examples=200, deadline=None)
@given(counts(), confidences)
def test_clopper_pearson_never_looser_than_hoeffding(kn: tuple[int, int], confidence: float) -> None:
    k, n = kn
    assert lower_bound(k, n, confidence, "hoeffding") <= lower_bound(k, n, confidence) + 1e-12
    assert upper_bound(k, n, confidence) <= upper_bound(k, n, confidence, "hoeffding") + 1e-12


def test_bound_errors_name_the_problem() -> None:
    with pytest.raises(ParameterError,
                       match=re.escape("successes must be an integer in [0, trials=10], found 12")):
        lower_bound(12, 10, 0.99)
    with pytest.raises(ParameterError,
                       match=re.escape("confidence must lie strictly between 0 and 1, found 1.0")):
        upper_bound(1, 10, 1.0)
    with pytest.raises(ParameterError, match="unknown bound 'wilson'"):
        lower_bound(1, 10, 0.9, "wilson")  # type: ignore[arg-type]


# -- sample sizes ---------------------------------------------------------------


def test_rollouts_needed_hoeffding_formula() -> None:
    # ceil(ln(100) / (2 * 0.01^2)) = ceil(23025.85)
    assert rollouts_needed(0.01, 0.99, "hoeffding") == 23026
    assert rollouts_needed(0.05, 0.95, "hoeffding") == math.ceil(math.log(20) / (2 * 0.05**2))


def test_rollouts_needed_clopper_pearson_is_minimal() -> None:
    for margin, conf in [(0.1, 0.9), (0.05, 0.99), (0.2, 0.999)]:
        n = rollouts_needed(margin, conf)
        delta = 1 - conf
        widths = [max(_cp_width(k, m, delta) for k in range(m + 1)) for m in (n - 1, n)]
        assert widths[1] <= margin < widths[0]
        assert n <= rollouts_needed(margin, conf, "hoeffding")
    # All successes: delta^(1/n) >= 1 - margin, i.e. n = ceil(ln delta / ln(1 - margin)) = 459.
    assert rollouts_needed(0.01, 0.99, success_rate=1.0) == math.ceil(math.log(0.01) / math.log(0.99))


def test_worst_width_search_matches_exhaustive() -> None:
    for n in range(1, 160):
        exhaustive = max(_cp_width(k, n, 0.01) for k in range(n + 1))
        assert _cp_worst_width(n, 0.01) == exhaustive


def test_consecutive_successes_from_scratch_closed_form() -> None:
    for spec, conf in [(0.99, 0.99), (0.9, 0.95), (0.95, 1 - 0.01 / 9)]:
        m = consecutive_successes_needed(0, 0, spec, conf)
        assert m == math.ceil(math.log(1 - conf) / math.log(spec))


@settings(max_examples=150, deadline=None)
@given(counts(2000), st.floats(0.5, 0.995), confidences, st.sampled_from(BOUNDS))
def test_consecutive_successes_is_minimal(kn: tuple[int, int], spec: float, conf: float, bound: str) -> None:
    k, n = kn
    m = consecutive_successes_needed(k, n, spec, conf, bound)  # type: ignore[arg-type]
    assert m is not None
    assert lower_bound(k + m, n + m, conf, bound) >= spec  # type: ignore[arg-type]
    if m > 0:
        assert lower_bound(k + m - 1, n + m - 1, conf, bound) < spec  # type: ignore[arg-type]


def test_anytime_consecutive_successes_reach_the_mixture_threshold() -> None:
    m = consecutive_successes_needed(291, 300, 0.95, 0.99, anytime=True)
    assert m is not None and m > consecutive_successes_needed(291, 300, 0.95, 0.99)  # type: ignore[operator]
    test = SequentialTest(0.95, 0.01, max_rollouts=10**6)
    assert test.decide(291 + m, 300 + m) == "certified"
    assert test.decide(291 + m - 1, 300 + m - 1) == "continue"
    assert consecutive_successes_needed(291, 300, 0.95, 0.99, anytime=True, max_rollouts=m - 1) is None


def test_consecutive_successes_impossible() -> None:
    assert consecutive_successes_needed(10, 10, 1.0, 0.99) is None
    assert consecutive_successes_needed(10, 10, 0.9, 0.99, "hoeffding", cap=0.88) is None
    assert consecutive_successes_needed(0, 0, 0.99, 0.99, max_rollouts=100) is None
    assert consecutive_successes_needed(0, 0, 0.99, 0.99, max_rollouts=459) == 459
    assert consecutive_successes_needed(291, 300, 0.5, 0.99) == 0


# -- a subsystem's bound ----------------------------------------------------------------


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
    exact_cert = certify(hlm, {"walk": hlm.spec.subsystem("walk").rollouts}, 0.99, exact={"cross": exact})
    assert exact_cert.value == pytest.approx(0.85) and exact_cert.covered == ("walk",)


def test_per_state_bounds_split_only_the_upper_bound() -> None:
    rs = (RolloutCounts(95, 100, "a"), RolloutCounts(80, 100, "b"), RolloutCounts(99, 100, "c"))
    b = subsystem_bound("s", rs, 0.03, entry_states="abc")
    assert b.lower == pytest.approx(lower_bound(80, 100, 0.97))
    assert b.upper == pytest.approx(min(upper_bound(k, 100, 0.99) for k in (95, 80, 99)))
    assert b.successes == 274 and b.trials == 300 and b.confidence == pytest.approx(0.97)


def test_missing_entry_state_forces_lower_bound_zero() -> None:
    rs = (RolloutCounts(100, 100, "a"),)
    b = subsystem_bound("s", rs, 0.01, entry_states="ab")
    assert b.lower == 0.0 and b.missing == ("b",)
    assert "no rollouts from entry state(s) b: lower bound 0" in b.note
    # A state the task never starts the subsystem in needs no counts.
    ok = subsystem_bound("s", rs, 0.01, entry_states="ab", start_states="a")
    assert ok.lower == pytest.approx(0.01 ** (1 / 100))


def test_pooled_counts_of_a_single_entry_state_are_per_state() -> None:
    b = subsystem_bound("s", (RolloutCounts(97, 100),), 0.01, entry_states=["a"])
    assert b.scope == "per-state" and b.worst_state == "a" and b.note == ""


def test_mixed_counts_are_rejected() -> None:
    with pytest.raises(ParameterError, match="'s': rollout counts mix pooled and per-state records"):
        subsystem_bound("s", (RolloutCounts(1, 2), RolloutCounts(1, 2, "a")), 0.01)


# -- the certificate ------------------------------------------------------------------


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


def test_mixture_thresholds_closed_form_without_failures() -> None:
    """With f = 0, E+ = (1 - s^(n+1)) / ((n + 1)(1 - s) s^n)."""
    test = SequentialTest(0.99, 0.01)
    n = int(test.certify_trials(np.array([0]))[0])

    def e_plus(m: int) -> float:
        return (1 - 0.99 ** (m + 1)) / ((m + 1) * 0.01 * 0.99**m)

    assert e_plus(n) >= 100 > e_plus(n - 1)
    assert float(np.exp(test.log_evidence(n, 0)[0])) == pytest.approx(e_plus(n), rel=1e-9)


@pytest.mark.parametrize("method", ["mixture", "checkpoints"])
def test_simulation_matches_step_by_step_runs(method: str) -> None:
    test = SequentialTest(0.95, 0.05, method=method, max_rollouts=4000)  # type: ignore[arg-type]
    for seed in range(8):
        p = (0.9, 0.95, 0.97, 1.0)[seed % 4]
        sim = test.simulate(p, 1, np.random.default_rng(seed))
        rng = np.random.default_rng(seed)
        if method == "mixture":
            fails = np.cumsum(rng.geometric(1 - p, 256 * 4)) if p < 1 else np.array([], dtype=np.int64)
            outcomes = np.ones(test.max_rollouts, dtype=bool)
            outcomes[fails[fails <= test.max_rollouts] - 1] = False
        else:
            steps = np.diff(np.concatenate([[0], test.checkpoints]))
            ks = rng.binomial(steps[None, :], p, size=(1, steps.size))[0]
            outcomes = np.concatenate([np.r_[np.ones(k, bool), np.zeros(m - k, bool)]
                                       for k, m in zip(ks, steps, strict=True)])
        run = test.run(outcomes)
        code = {"certified": 1, "refuted": -1, "undecided": 0}[run.decision]
        assert (run.rollouts, code) == (int(sim.rollouts[0]), int(sim.decisions[0]))


@pytest.mark.parametrize("method", ["mixture", "checkpoints"])
@pytest.mark.parametrize(("p", "wrong"), [(0.899, "certified"), (0.9, "refuted")])
def test_sequential_error_rate_at_most_alpha(method: str, p: float, wrong: str) -> None:
    """At the boundary the test's errors are the rarest events it may commit: <= alpha."""
    test = SequentialTest(0.9, 0.05, method=method, max_rollouts=20_000)  # type: ignore[arg-type]
    sim = test.simulate(p, 2000, np.random.default_rng(11))
    assert sim.rate(wrong) == sim.error_rate <= 0.05  # type: ignore[arg-type]


def test_sequential_needs_a_fraction_of_hoeffding() -> None:
    """The bench's claim at spec 0.99, alpha 0.01: at most 1/3 of Hoeffding's rollouts."""
    for method in ("mixture", "checkpoints"):
        test = SequentialTest(0.99, 0.01, method=method)  # type: ignore[arg-type]
        for p in (0.995, 0.999, 1.0):
            sim = test.simulate(p, 1000, np.random.default_rng(5))
            hoeffding = rollouts_needed(p - 0.99, 0.99, "hoeffding")
            assert sim.rate("certified") >= 0.99
            assert sim.mean_rollouts <= hoeffding / 3


def test_checkpoints_split_alpha() -> None:
    test = SequentialTest(0.9, 0.05, method="checkpoints", max_rollouts=1000, first_checkpoint=10, growth=2)
    assert test.checkpoints == (10, 20, 40, 80, 160, 320, 640, 1000)
    assert test.checkpoint_alpha == pytest.approx(0.05 / 8)
    cert, refute = test.checkpoint_thresholds()
    for n, kc, kr in zip(test.checkpoints, cert.tolist(), refute.tolist(), strict=True):
        level = 1 - 0.05 / 8
        if kc <= n:
            assert lower_bound(kc, n, level) >= 0.9 > lower_bound(kc - 1, n, level)
            assert test.decide(kc, n) == "certified" and test.decide(kc - 1, n) != "certified"
        else:  # even n successes out of n do not certify
            assert kc == n + 1 and lower_bound(n, n, level) < 0.9
        assert kr < 0 or upper_bound(kr, n, level) < 0.9 <= upper_bound(kr + 1, n, level)


def test_sequential_validation() -> None:
    with pytest.raises(ParameterError, match=re.escape("spec must lie strictly between 0 and 1, found 1.0")):
        SequentialTest(1.0, 0.01)
    with pytest.raises(ParameterError, match="the rollouts ran out after 3 before the test decided"):
        SequentialTest(0.9, 0.01).run([True, True, True])


# -- repeated looks --------------------------------------------------------------------------------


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
