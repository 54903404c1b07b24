"""hlm-check --confidence: certified task bounds from the model file's rollout counts."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from scipy import stats

from hlm_cli.check import main
from tests.conftest import MODELS

ROLL = str(MODELS / "labyrinth_rollouts.yaml")
ALPHA_SHARE = 0.01 / 9  # nine subsystems with counts can lie on a route to the goal


def _cp_lower(k: int, n: int, alpha: float) -> float:
    return float(stats.beta.ppf(alpha, k, n - k + 1))


def test_certified_at_099(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([ROLL, "--confidence", "0.99", "--json"]) == 0
    cert = json.loads(capsys.readouterr().out)["certificate"]
    rows = {r["name"]: r for r in cert["subsystems"]}
    # Zero failures in n trials: the Clopper-Pearson lower bound is alpha^(1/n).
    assert rows["c5"]["lower"] == pytest.approx(ALPHA_SHARE ** (1 / 300), rel=1e-12)
    assert rows["c1"]["lower"] == pytest.approx(_cp_lower(1998, 2000, ALPHA_SHARE), rel=1e-10)
    assert cert["alpha_share"] == pytest.approx(ALPHA_SHARE)
    assert sorted(cert["covered"]) == sorted(["c0", "c1", "c3", "c4", "c5", "c8", "c9", "c10", "c11"])
    assert cert["route"] == ["c1", "c3", "c8", "c10", "c11"]
    product = 1.0
    for name in cert["route"]:
        product *= rows[name]["lower"]
    assert cert["value"] == pytest.approx(product, rel=1e-12)
    assert cert["certified"] is True and cert["value"] >= 0.95


def test_hoeffding_does_not_certify(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([ROLL, "--confidence", "0.99", "--bound", "hoeffding"]) == 1
    out = capsys.readouterr().out
    assert "specification P(reach goal) >= 0.95: not certified" in out
    # printed rounded down (issue 12 item 5): the bound is 0.80506..., not 0.80507
    assert "certified: P(reach goal) >= 0.805069 with confidence >= 0.99" in out


def test_no_rollouts_means_no_certificate(capsys: pytest.CaptureFixture[str]) -> None:
    # labyrinth.yaml has point estimates only: every lower bound is 0.
    assert main([str(MODELS / "labyrinth.yaml"), "--threshold", "0.95", "--confidence", "0.99"]) == 1
    out = capsys.readouterr().out
    assert "certified: P(reach goal) >= 0 (no rollout counts on any route to the target)" in out


def test_synthesize_reports_successes_needed(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([ROLL, "--confidence", "0.99", "--synthesize", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    needed = doc["certificate"]["successes_needed"]
    assert set(needed) == set(doc["synthesis"]["route"])
    for name, need in needed.items():
        [state] = need["states"]
        assert state["more"] is not None and state["more"] >= 0, name


def test_per_state_infimum_is_not_the_pooled_rate(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                                   ) -> None:
    # Entry states a and b (b reached by to_b) with true values 0.999 and 0.85: pooled 0.92 would
    # pass 0.9, the infimum does not.
    text = """\
version: 1
initial: a
target: g
threshold: 0.9
conditions: {a: [a, b], b: [b], g: [g]}
subsystems:
  to_b: {entry: a, exit: b, horizon: 10, success_prob: 1.0}
  s:
    entry: a
    exit: g
    horizon: 10
    rollouts: [{state: a, successes: 999, trials: 1000}, {state: b, successes: 850, trials: 1000}]
  t: {entry: a, exit: g, horizon: 10, rollouts: {successes: 1849, trials: 2000}}
"""
    path = tmp_path / "two.yaml"
    path.write_text(text.replace("  t: {entry: a, exit: g, horizon: 10, rollouts: {successes: 1849, "
                                 "trials: 2000}}\n", ""))
    assert main([str(path), "--confidence", "0.95", "--json"]) == 1
    cert = json.loads(capsys.readouterr().out)["certificate"]
    s = next(r for r in cert["subsystems"] if r["name"] == "s")
    assert s["scope"] == "per-state" and s["worst_state"] == "b"
    assert s["lower"] == pytest.approx(_cp_lower(850, 1000, 0.05), rel=1e-10) and s["lower"] < 0.9
    # The same counts pooled: the bound is on the average, and the output says so.
    pooled = tmp_path / "pooled.yaml"
    pooled.write_text(text.replace("""  s:
    entry: a
    exit: g
    horizon: 10
    rollouts: [{state: a, successes: 999, trials: 1000}, {state: b, successes: 850, trials: 1000}]
""", ""))
    # Issue 12 item 3: pooled counts certify nothing by default (exit 1, one line saying why and
    # what the opt-in would state); --accept-pooled states the weaker bound, naming the distribution.
    assert main([str(pooled), "--confidence", "0.95"]) == 1
    out = capsys.readouterr().out
    assert "specification P(reach g) >= 0.9: not certified" in out
    why = [line for line in out.splitlines() if "pooled counts (t) certify nothing" in line]
    assert len(why) == 1 and "--accept-pooled would state P(reach g) >= 0.9" in why[0]
    assert out.count("averaged over") == 1
    assert main([str(pooled), "--confidence", "0.95", "--json"]) == 1
    doc = json.loads(capsys.readouterr().out)["certificate"]
    assert doc["certified"] is False and doc["value"] == 0.0 and doc["value_with_pooled"] >= 0.9
    assert main([str(pooled), "--confidence", "0.95", "--accept-pooled"]) == 0
    out = capsys.readouterr().out
    assert "if the task enters t with the entry-state distribution(s) their rollouts were drawn from" in out


def test_confidence_must_be_inside_unit_interval(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([ROLL, "--confidence", "1"]) == 2
    assert "expected a confidence level in (0, 1), found 1" in capsys.readouterr().err
