"""Sequential certification: decide "p >= spec" with as few rollouts as the data allow.

:class:`SequentialTest` is an anytime-valid test, either a mixture test
martingale checked after every rollout (Robbins 1970; Ville's inequality;
the e-values are :func:`verification.bounds.log_mixture_evidence`) or
Clopper-Pearson bounds at geometrically spaced checkpoints with alpha split
over them. :meth:`SequentialTest.simulate` simulates many runs exactly, to
measure error rates and mean rollouts.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import special

from hlm.errors import ParameterError
from verification.bounds import check_counts, confidence_delta, log_mixture_evidence, lower_bound, upper_bound

SequentialMethod = Literal["mixture", "checkpoints"]
Decision = Literal["certified", "refuted", "undecided"]

_CODES: dict[int, Decision] = {1: "certified", -1: "refuted", 0: "undecided"}


@dataclass(frozen=True)
class SequentialResult:
    """The outcome of one sequential certification.

    Attributes:
        decision: ``certified`` (p >= spec), ``refuted`` (p < spec) or
            ``undecided`` (``max_rollouts`` spent).
        rollouts: Rollouts run.
        successes: Successful rollouts among them.
        spec: The specification tested.
        alpha: The test's error probability.
    """

    decision: Decision
    rollouts: int
    successes: int
    spec: float
    alpha: float


@dataclass(frozen=True)
class SequentialSimulation:
    """Many simulated runs of a sequential test at a known success probability.

    Attributes:
        p: The true success probability.
        rollouts: Rollouts each run used.
        decisions: Per run: 1 certified, -1 refuted, 0 undecided.
        spec: The specification tested.
    """

    p: float
    rollouts: np.ndarray = field(repr=False)
    decisions: np.ndarray = field(repr=False)
    spec: float

    @property
    def mean_rollouts(self) -> float:
        """Mean rollouts per run."""
        return float(np.mean(self.rollouts))

    def rate(self, decision: Decision) -> float:
        """Fraction of runs that ended with ``decision``."""
        code = {v: k for k, v in _CODES.items()}[decision]
        return float(np.mean(self.decisions == code))

    @property
    def error_rate(self) -> float:
        """Fraction of wrong decisions: certified although p < spec, or refuted although p >= spec."""
        return self.rate("certified") if self.p < self.spec else self.rate("refuted")


@dataclass(frozen=True)
class SequentialTest:
    """An anytime-valid test of "p >= spec" that stops as soon as the data decide.

    ``mixture`` (default) is checked after every rollout. With k successes
    and f failures it computes two e-values (likelihood ratios against the
    boundary, mixed over a uniform prior on each alternative):

        E+ = (1 / (1 - s)) int_s^1 (q/s)^k ((1-q)/(1-s))^f dq
        E- = (1 / s)       int_0^s (q/s)^k ((1-q)/(1-s))^f dq,

    and certifies when E+ >= 1/alpha, refutes when E- >= 1/alpha. Under any
    p < s each factor of E+ has mean p q/s + (1-p)(1-q)/(1-s) <= 1, so E+ is a
    nonnegative supermartingale with E+_0 = 1 and, by Ville's inequality,
    P(E+ ever >= 1/alpha) <= alpha: a false certification has probability
    <= alpha whenever the test stops (Robbins 1970; Ramdas et al. 2023).
    Symmetrically for a false refutation under p >= s.

    ``checkpoints`` computes Clopper-Pearson bounds at n_j = ceil(first
    growth^j) up to ``max_rollouts`` (the last checkpoint), each at level
    1 - alpha/J for J checkpoints, and stops when the lower bound clears the
    spec or the upper bound falls below it; a union bound over the
    checkpoints gives the same guarantee.

    Attributes:
        spec: The specification s, in (0, 1).
        alpha: Error probability, in (0, 1).
        method: ``mixture`` or ``checkpoints``.
        max_rollouts: Budget; the test is undecided when it is spent.
        first_checkpoint: n_0 (checkpoints only).
        growth: Ratio between checkpoints, > 1 (checkpoints only).
        checkpoints: The checkpoints (empty for mixture).
        checkpoint_alpha: alpha / J (checkpoints only, else alpha).
    """

    spec: float
    alpha: float
    method: SequentialMethod = "mixture"
    max_rollouts: int = 1_000_000
    first_checkpoint: int = 10
    growth: float = 1.2
    checkpoints: tuple[int, ...] = field(init=False, repr=False)
    checkpoint_alpha: float = field(init=False)

    def __post_init__(self) -> None:
        if not 0.0 < self.spec < 1.0:
            raise ParameterError(f"spec must lie strictly between 0 and 1, found {self.spec}")
        confidence_delta(1.0 - self.alpha)
        if self.method not in ("mixture", "checkpoints"):
            raise ParameterError(f"unknown method '{self.method}'; expected mixture or checkpoints")
        if self.max_rollouts < 1 or self.first_checkpoint < 1 or not self.growth > 1.0:
            raise ParameterError("max_rollouts and first_checkpoint must be >= 1 and growth > 1, found "
                                 f"{self.max_rollouts}, {self.first_checkpoint}, {self.growth}")
        points: list[int] = []
        if self.method == "checkpoints":
            j = 0
            while True:
                n = math.ceil(self.first_checkpoint * self.growth**j)
                if n >= self.max_rollouts:
                    break
                if not points or n > points[-1]:
                    points.append(n)
                j += 1
            points.append(self.max_rollouts)
        object.__setattr__(self, "checkpoints", tuple(points))
        object.__setattr__(self, "checkpoint_alpha",
                           self.alpha / len(points) if points else self.alpha)

    # -- the mixture e-values ------------------------------------------------

    def log_evidence(self, successes: np.ndarray | int, failures: np.ndarray | int
                     ) -> tuple[np.ndarray, np.ndarray]:
        """(log E+, log E-) for k successes and f failures (mixture method; vectorised)."""
        return log_mixture_evidence(self.spec, successes, failures)

    def _bisect(self, ok: Callable[[np.ndarray], np.ndarray], lo: np.ndarray, hi: np.ndarray
                ) -> np.ndarray:
        """Smallest x in [lo, hi] with ok(x), for ok monotone (False ... True); hi + 1 if none."""
        lo, hi = lo.astype(np.int64), hi.astype(np.int64)
        none = ~ok(hi)
        while np.any(lo < hi):
            mid = (lo + hi) // 2
            good = ok(mid)
            hi = np.where(good, mid, hi)
            lo = np.where(good, lo, mid + 1)
        return np.where(none, hi + 1, lo)

    def certify_trials(self, failures: np.ndarray) -> np.ndarray:
        """Mixture: the fewest trials at which f failures certify (> max_rollouts if none).

        E+ grows with every success, so with f failures the test certifies
        from k_min(f) successes on; this returns k_min(f) + f.
        """
        f = np.asarray(failures, dtype=np.int64)
        thr = math.log(1.0 / self.alpha)
        top = np.maximum(self.max_rollouts - f, 0)
        k = self._bisect(lambda k: self.log_evidence(k, f)[0] >= thr, np.zeros_like(f), top)
        return np.asarray(k + f)

    def refute_trials(self, failures: np.ndarray) -> np.ndarray:
        """Mixture: the most trials at which the f-th failure refutes (-1 if none).

        E- falls with every success, so the test can refute only at a failure,
        and the f-th failure refutes iff the successes before it are at most
        k_max(f); this returns k_max(f) + f.
        """
        f = np.asarray(failures, dtype=np.int64)
        thr = math.log(1.0 / self.alpha)
        top = np.maximum(self.max_rollouts - f, 0)
        first_bad = self._bisect(lambda k: self.log_evidence(k, f)[1] < thr, np.zeros_like(f), top)
        return np.where(f >= 1, first_bad - 1 + f, -1)

    # -- the checkpoint bounds -----------------------------------------------

    def checkpoint_thresholds(self) -> tuple[np.ndarray, np.ndarray]:
        """Checkpoints: per checkpoint n_j, the fewest successes that certify (n_j + 1 if
        none) and the most that refute (-1 if none)."""
        n = np.asarray(self.checkpoints, dtype=np.int64)
        d, s = self.checkpoint_alpha, self.spec

        def lower_ok(k: np.ndarray) -> np.ndarray:
            kk = np.maximum(k, 1)
            return np.asarray((k >= 1) & (special.betaincinv(kk, n - kk + 1, d) >= s))

        def upper_ok(k: np.ndarray) -> np.ndarray:  # U(k) >= s: not refuted
            kk = np.minimum(k, n - 1)
            return np.asarray((k >= n) | (special.betaincinv(kk + 1, n - kk, 1.0 - d) >= s))

        zero = np.zeros_like(n)
        cert = self._bisect(lower_ok, zero, n)
        refute = self._bisect(upper_ok, zero, n) - 1
        return cert, refute

    # -- deciding --------------------------------------------------------------

    def decide(self, successes: int, trials: int) -> Decision | Literal["continue"]:
        """The test's verdict after ``trials`` rollouts with ``successes`` successes."""
        check_counts(successes, trials)
        if self.method == "mixture":
            if trials:
                plus, minus = self.log_evidence(successes, trials - successes)
                thr = math.log(1.0 / self.alpha)
                if float(plus) >= thr:
                    return "certified"
                if float(minus) >= thr:
                    return "refuted"
        elif trials in self.checkpoints:
            level = 1.0 - self.checkpoint_alpha
            if lower_bound(successes, trials, level) >= self.spec:
                return "certified"
            if upper_bound(successes, trials, level) < self.spec:
                return "refuted"
        return "undecided" if trials >= self.max_rollouts else "continue"

    def run(self, sample: Callable[[], bool] | Iterable[bool]) -> SequentialResult:
        """Run rollouts (``sample()`` True on success, or an iterable) until the test decides.

        Raises:
            ParameterError: The iterable ran out before the test decided.
        """
        draw = iter(sample) if not callable(sample) else None
        k = n = 0
        while True:
            if draw is None:
                ok = bool(sample())  # type: ignore[operator]
            else:
                try:
                    ok = bool(next(draw))
                except StopIteration:
                    raise ParameterError(
                        f"the rollouts ran out after {n} before the test decided") from None
            n += 1
            k += ok
            verdict = self.decide(k, n)
            if verdict != "continue":
                return SequentialResult(verdict, n, k, self.spec, self.alpha)

    # -- simulation ------------------------------------------------------------

    def simulate(self, p: float, runs: int, rng: np.random.Generator, *, block: int = 256
                 ) -> SequentialSimulation:
        """Exact simulation of ``runs`` independent runs at success probability ``p``.

        Checkpoints: binomial increments between checkpoints. Mixture: only
        the failure times matter (E+ rises with successes, E- only jumps at
        failures), so a run with failures at t_1 < t_2 < ... certifies at the
        first max(t_f, certify_trials(f)) before t_{f+1} and refutes at the
        first t_f <= refute_trials(f). Cost: O(runs x failures) instead of
        O(runs x rollouts).
        """
        if not 0.0 <= p <= 1.0:
            raise ParameterError(f"p must lie in [0, 1], found {p}")
        if self.method == "checkpoints":
            return self._simulate_checkpoints(p, runs, rng)
        cap = self.max_rollouts
        never = cap + 1
        stop = np.full(runs, cap, dtype=np.int64)
        code = np.zeros(runs, dtype=np.int64)
        t_prev = np.zeros(runs, dtype=np.int64)  # trial of the f0-th failure (0 for f0 = 0)
        live = np.arange(runs)
        f0 = 0
        while live.size:
            fs = np.arange(f0, f0 + block, dtype=np.int64)
            n_cert = self.certify_trials(fs)
            n_ref = self.refute_trials(fs)
            if p < 1.0:
                gaps = rng.geometric(1.0 - p, size=(live.size, block)).astype(np.int64)
                t_next = np.minimum(t_prev[live, None] + np.cumsum(gaps, axis=1), never)
            else:
                t_next = np.full((live.size, block), never, dtype=np.int64)
            t_cur = np.concatenate([t_prev[live, None], t_next[:, :-1]], axis=1)
            cert_at = np.maximum(t_cur, n_cert[None, :])
            cert = (cert_at < t_next) & (cert_at <= cap)
            refute = (t_cur <= n_ref[None, :]) & (t_cur <= cap) & ~(cert & (cert_at == t_cur))
            event = cert | refute
            any_event = event.any(axis=1)
            first = event.argmax(axis=1)
            rows = np.arange(live.size)
            is_ref = refute[rows, first] & any_event
            when = np.where(is_ref, t_cur[rows, first], cert_at[rows, first])
            done = any_event
            stop[live[done]] = when[done]
            code[live[done]] = np.where(is_ref[done], -1, 1)
            t_prev[live] = t_next[:, -1]
            out = ~done & (t_next[:, -1] > cap)
            live = live[~done & ~out]
            f0 += block
        return SequentialSimulation(p=p, rollouts=stop, decisions=code, spec=self.spec)

    def _simulate_checkpoints(self, p: float, runs: int, rng: np.random.Generator
                              ) -> SequentialSimulation:
        n = np.asarray(self.checkpoints, dtype=np.int64)
        cert_k, ref_k = self.checkpoint_thresholds()
        steps = np.diff(np.concatenate([[0], n]))
        k = np.cumsum(rng.binomial(steps[None, :], p, size=(runs, n.size)), axis=1)
        cert = k >= cert_k[None, :]
        refute = (k <= ref_k[None, :]) & ~cert
        event = cert | refute
        any_event = event.any(axis=1)
        first = event.argmax(axis=1)
        rows = np.arange(runs)
        stop = np.where(any_event, n[first], self.max_rollouts)
        code = np.where(any_event, np.where(cert[rows, first], 1, -1), 0)
        return SequentialSimulation(p=p, rollouts=stop.astype(np.int64), decisions=code, spec=self.spec)

