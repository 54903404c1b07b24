"""Every printed guarantee is one: the reproductions of issue 12, each a test that failed before its fix.

Items 1-7 and 9 are here (item 8, sound value iteration, is in tests/test_sound_iteration.py).
Each test's docstring names its item.
"""

from __future__ import annotations

import json
import math
import re
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from hlm import build_hlm, parse_model
from hlm.errors import ModelFileError, ParameterError
from hlm.model import RolloutCounts
from verification.bounds import consecutive_successes_needed, log_mixture_evidence, lower_bound
from verification.certify import certify, certify_hlm
from verification.decide import exact_product, product_at_least
from verification.reachability import exact_max_value, max_reach_graph
from verification.subsystem_bounds import subsystem_bound
from verification.synthesis import synthesize

from .conftest import MODELS

P1, P2 = 0.963998739025604, 0.9854784674928582
"""A float product that rounds to 0.95 while the exact product is 4.2e-17 below it."""

CHAIN = """\
version: 1
initial: a
target: g
conditions: {{a: [a], b: [b], g: [g]}}
subsystems:
  s1: {{entry: a, exit: b, horizon: 10, success_prob: {p1!r}}}
  s2: {{entry: b, exit: g, horizon: 10, success_prob: {p2!r}}}
"""

ONE = """\
version: 1
initial: a
target: g
conditions: {{a: [a], g: [g]}}
subsystems:
  s: {{entry: a, exit: g, horizon: 10, rollouts: {rollouts}}}
"""


def _hlm_check(args: list[str]) -> int:
    from hlm_cli.check import main

    return main(args)


# -- item 9 -----------------------------------------------------------------------------------------


def test_item9_products_that_round_up_to_the_threshold_do_not_meet_it(tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture[str]
                                                                      ) -> None:
    """Issue 12 item 9: 0.963998739025604 x 0.9854784674928582 is 0.95 in floats and below it exactly:
    hlm-check, certificates and the synthesis decide such verdicts in rational arithmetic."""
    assert P1 * P2 == 0.95 and exact_product([P1, P2]) < Fraction(0.95)
    assert not product_at_least([P1, P2], 0.95) and product_at_least([0.5, 0.5], 0.25)
    hlm = build_hlm(parse_model(CHAIN.format(p1=P1, p2=P2)))
    result = max_reach_graph(hlm, hlm.estimates())
    assert result.value == 0.95 and not result.meets(0.95) and result.meets(0.9499999999)
    assert exact_max_value(hlm, hlm.estimates()) == exact_product([P1, P2])
    path = tmp_path / "edge.yaml"
    path.write_text(CHAIN.format(p1=P1, p2=P2))
    assert _hlm_check([str(path), "--threshold", "0.95"]) == 1
    out = capsys.readouterr().out
    assert "with these estimates: does not hold (the float value rounds up" in out
    # Theorem 1 at exact values on the edge: not certified.
    cert = certify(hlm, {}, 0.95, exact={"s1": P1, "s2": P2})
    assert cert.value == 0.95 and not cert.holds(0.95)
    # The estimates are not a specification that meets 0.95: the synthesis raises one of them.
    spec = synthesize(hlm, 0.95)
    assert spec.feasible and spec.spec is not None and spec.objective > 0
    assert exact_product(spec.spec.tolist()) >= Fraction(0.95)
    # An exactly representable product on the threshold holds.
    exact_hlm = build_hlm(parse_model(CHAIN.format(p1=0.5, p2=0.5)))
    assert max_reach_graph(exact_hlm, exact_hlm.estimates()).meets(0.25)


# -- item 2 -----------------------------------------------------------------------------------------


def test_item2_two_records_for_one_state_are_rejected() -> None:
    """Issue 12 item 2: records 0/100 and 100/100 for one state gave the bound of the last (0.955)
    while the totals added both; repeated states are now an error in the API and the loader."""
    rs = (RolloutCounts(0, 100, "a"), RolloutCounts(100, 100, "a"))
    with pytest.raises(ParameterError, match=re.escape("'s': two rollout records for entry state a")):
        subsystem_bound("s", rs, 0.05, entry_states=["a"])
    hlm = build_hlm(parse_model(ONE.format(rollouts="{successes: 1, trials: 1}")))
    with pytest.raises(ParameterError, match="two rollout records for entry state a"):
        certify(hlm, {"s": rs}, 0.95)
    with pytest.raises(ModelFileError, match=re.escape("state a has counts twice")):
        parse_model(ONE.format(rollouts="[{state: a, successes: 0, trials: 100}, "
                                        "{state: a, successes: 100, trials: 100}]"))


# -- item 3 -----------------------------------------------------------------------------------------

POOLED = """\
version: 1
initial: a
target: g
threshold: 0.9
conditions: {a: [a, b], b: [b], g: [g]}
subsystems:
  to_b: {entry: a, exit: b, horizon: 10, success_prob: 1.0}
  t: {entry: a, exit: g, horizon: 10, rollouts: {successes: 1849, trials: 2000}}
"""


def test_item3_pooled_counts_are_not_certified_without_the_opt_in(tmp_path: Path,
                                                                 capsys: pytest.CaptureFixture[str]
                                                                 ) -> None:
    """Issue 12 item 3: pooled counts over two entry states printed `certified: ... with confidence`,
    wrote "certified": true and exited 0. Now: not certified, exit 1, one line saying why; with
    --accept-pooled the weaker statement, naming the distribution it assumes."""
    path = tmp_path / "pooled.yaml"
    path.write_text(POOLED)
    assert _hlm_check([str(path), "--confidence", "0.95", "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)["certificate"]
    assert doc["certified"] is False and doc["value"] == 0.0 and doc["kind"] == "rollouts"
    assert _hlm_check([str(path), "--confidence", "0.95"]) == 1
    out = capsys.readouterr().out
    assert sum("averaged over" in line for line in out.splitlines()) == 1
    assert _hlm_check([str(path), "--confidence", "0.95", "--accept-pooled"]) == 0
    out = capsys.readouterr().out
    assert "if the task enters t with the entry-state distribution(s) their rollouts were drawn from" in out
    hlm = build_hlm(parse_model(POOLED))
    assert certify_hlm(hlm, 0.95, accept_pooled=True).kind == "pooled"


# -- item 5 -----------------------------------------------------------------------------------------


def test_item5_lower_bounds_are_printed_rounded_down(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 12 item 5: 3601/3758 at confidence 0.99 has lower bound 0.94999963, printed as
    `certified: P(reach g) >= 0.95` next to `not certified`. Lower bounds now print rounded down,
    upper bounds rounded up."""
    lo = lower_bound(3601, 3758, 0.99)
    assert 0.9499996 < lo < 0.95
    path = tmp_path / "edge.yaml"
    path.write_text(ONE.format(rollouts="[{state: a, successes: 3601, trials: 3758}]"))
    assert _hlm_check([str(path), "--confidence", "0.99", "--threshold", "0.95"]) == 1
    out = capsys.readouterr().out
    assert "certified: P(reach g) >= 0.949999 with confidence >= 0.99" in out
    assert "specification P(reach g) >= 0.95: not certified" in out
    row = next(line for line in out.splitlines() if line.startswith("s ") and "per-state" in line)
    assert row.split()[3:5] == ["0.9499", "0.9655"] and "0.9500" not in out


# -- item 6 -----------------------------------------------------------------------------------------


def test_item6_the_anytime_count_is_certified_by_the_anytime_bound(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]
                                                                  ) -> None:
    """Issue 12 item 6: `--synthesize --confidence` promised anytime-valid counts that no command
    certified. `--bound anytime` is that certificate: after the m more successes it names, the
    anytime bound of all the counts meets the spec (and after m - 1 it does not)."""
    for k, n, spec, level in [(291, 300, 0.97, 0.99), (45, 50, 0.9, 0.95), (970, 1000, 0.975, 0.995)]:
        m = consecutive_successes_needed(k, n, spec, level, anytime=True)
        assert m is not None and m > 0
        assert lower_bound(k + m, n + m, level, "anytime") >= spec
        assert lower_bound(k + m - 1, n + m - 1, level, "anytime") < spec
    assert consecutive_successes_needed(291, 300, 0.95, 0.99, anytime=True) == 159
    path = tmp_path / "one.yaml"
    path.write_text(ONE.format(rollouts="[{state: a, successes: 291, trials: 300}]"))
    assert _hlm_check([str(path), "--confidence", "0.99", "--threshold", "0.95", "--synthesize"]) == 1
    out = capsys.readouterr().out
    assert "then certify all the counts with --bound anytime" in out
    # the specification is the estimate 291/300 = 0.97 (above T): 469 more successes, anytime-valid
    assert "s (p >= 0.9700): from a: 469" in out
    assert consecutive_successes_needed(291, 300, 0.97, 0.99, anytime=True) == 469
    path.write_text(ONE.format(rollouts="[{state: a, successes: 450, trials: 459}]"))  # 291 + 159
    assert _hlm_check([str(path), "--confidence", "0.99", "--threshold", "0.95", "--bound", "anytime"]) == 0


def test_item6_the_anytime_bound_holds_at_every_stopping_time() -> None:
    """Issue 12 item 6: the anytime lower bound is false at *some* time of a run with probability
    <= delta (Ville), unlike Clopper-Pearson checked after every rollout."""
    rng = np.random.default_rng(3)
    p, delta, runs, horizon = 0.8, 0.1, 2000, 300
    n = np.arange(1, horizon + 1)
    k = np.cumsum(rng.random((runs, horizon)) < p, axis=1)
    # L > p exactly when E+_p >= 1/delta (E+_s decreases in s): checked on a sample, then vectorised.
    plus = log_mixture_evidence(p, k, n - k)[0] >= math.log(1 / delta)
    for r, t in [(0, 9), (1, 49), (2, 299), *zip(*np.nonzero(plus[:50]), strict=True)][:12]:
        kk, nn = int(k[r, t]), int(t) + 1
        assert (lower_bound(kk, nn, 1 - delta, "anytime") > p) == bool(plus[r, t])
    assert plus.any(axis=1).mean() <= delta
    cp = stats.beta.ppf(delta, np.maximum(k, 1), n - k + 1) * (k > 0)
    assert (cp > p).any(axis=1).mean() > 2 * delta  # the fixed-n bound, looked at 300 times, errs more


# -- item 7 -----------------------------------------------------------------------------------------


def test_item7_each_number_says_which_task_it_is_about() -> None:
    """Issue 12 item 7: with --composite-steps the measured rollouts stop after N steps in all while
    the certificate allows each subsystem its horizon; the summary says so."""
    pytest.importorskip("tqdm")
    from hlm_cli.train import horizon_note

    capped = horizon_note({"measured": {"max_steps": 200, "route_horizon": 500}})
    assert "the measured rollouts stop after 200 steps in all" in capped
    assert "at most 500 steps on this route" in capped
    same = horizon_note({"measured": {"max_steps": None, "route_horizon": 150},
                         "certificate": {"holds": True}})
    assert "for the prediction, the measurement and the certificate alike" in same
    # a run without a certificate (--confidence off, --paper) does not speak of one
    uncertified = horizon_note({"measured": {"max_steps": 200, "route_horizon": 500}, "certificate": None})
    assert uncertified.endswith("the prediction is about the task where each subsystem runs to its exit or "
                                "its horizon (at most 500 steps on this route)")
    assert "certificate" not in horizon_note({"measured": {"max_steps": None, "route_horizon": 150}})


# -- items 1 and 4 (ICRL) ---------------------------------------------------------------------------


def test_items1_and_4_icrl_certifies_measured_values_and_measures_the_certified_policy(
        tmp_path: Path) -> None:
    """Issue 12 item 1: `--start-from-file --confidence 0.95` certified the file's success_prob 0.999 as
    exact values (`met after 0 iterations`, P(task) >= 0.998001). Item 4: the printed and measured
    route came from the estimates, not from the certificate. Now the certificate is Theorem 1 at the
    values the run measured, and the measured composed system is the certified meta-policy."""
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("minigrid")
    from dataclasses import replace

    from learning.estimation.estimate import exact_values
    from learning.icrl.loop import ICRLConfig, ICRLRun, get_world
    from learning.training.train import PPOConfig

    text = (MODELS / "small_labyrinth.yaml").read_text()
    text = re.sub(r"(    horizon: \d+\n)", r"\1    success_prob: 0.999\n", text)
    model = tmp_path / "guessed.yaml"
    model.write_text(text)
    cfg = ICRLConfig(n_train=5_000, n_max=30_000, seed=0, confidence=0.95, start_from_file=True,
                     plateau_patience=None, restart_patience=None, plateau_restart=False,
                     ppo=PPOConfig(observation="onehot", train_horizon=None))
    run = ICRLRun.start(tmp_path / "run", str(model), get_world("small"), replace(cfg))
    first = run.records[0]
    assert run.status == "running" and not first["certificate"]["holds"]
    assert first["estimates"] == {n: 0.999 for n in ("a1", "a2", "b1", "b2", "b3")}
    subs = {s.name: s for s in run.subsystems}
    exact = {n: exact_values(run.policies[n], subs[n], run.world.mdp()).value for n in subs}
    by_route = max(math.prod(exact[n] for n in ("a1", "a2")), math.prod(exact[n] for n in ("b1", "b2", "b3")))
    assert first["certificate"]["value"] == pytest.approx(by_route, rel=1e-12)
    assert "exact: Theorem 1 at exact per-entry-state values" in first["certificate"]["statement"]
    # Item 4: the estimates' plan is route A, the certificate's route B, and B is what was measured.
    assert first["plan"]["route"] == ["a1", "a2"]
    assert first["certificate"]["route"] == ["b1", "b2", "b3"] == first["route"]
    assert first["measured_policy"] == "certificate"
