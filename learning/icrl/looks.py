"""When an ICRL run certifies its task, and at which confidence: the look policy.

With exact estimates (``estimator="exact"``) the certificate is Theorem 1 at
the exact values the run measured for the policies in use
(:func:`exact_certificate`): no statistics, so certifying after every
iteration costs no confidence.

With rollouts every certificate spends part of the run's error budget
alpha = 1 - confidence. The run keeps count of its *looks* (:class:`Looks`,
saved in the checkpoint) and :func:`rollout_certificate` does, per
iteration:

1. draw fresh counts and bound every subsystem at the confidence of the
   next look k = taken + 1, which :func:`verification.certify.look_confidence`
   gives alpha / (k (k + 1)) of the error; these bounds guide the synthesis
   and certify nothing;
2. only when they meet the threshold T, *look*: draw fresh counts again,
   certify at that level, and stop the run if the certificate holds.

The errors of all looks sum to at most alpha, so the certificate a run stops
on is false with probability <= alpha however many looks it took.

Subsystems whose entry conditions are regions (``sampled``) have counts from
entry states drawn uniformly from their regions: their bounds are on the
success probability *averaged over that entry distribution*, not over the worst
entry state, and a certificate that uses them says so (kind ``sampled``).

:func:`end_to_end_certificate` bounds the composed system itself, from the
meta-policy's rollouts from the initial state: it needs no per-subsystem
bound, so it holds for regions too. Every iteration is one look k of it, at
alpha / (k (k + 1)).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from hlm.model import RolloutCounts
from learning.core.planning import Planner
from learning.runs.records import CertificateKind, CertificateRecord, EndToEndRecord, LookRecord
from verification.bounds import BoundMethod, lower_bound
from verification.certify import Certificate, look_confidence
from verification.rounding import lower_sig

CountsDraw = Callable[[], Mapping[str, Sequence[RolloutCounts]]]
"""Draws fresh rollout counts of every subsystem's policy in use (per entry state)."""


@dataclass(frozen=True)
class Looks:
    """The looks a rollout-certifying run has taken (typed state, saved in the checkpoint).

    Attributes:
        taken: Looks taken so far; the next one is look ``taken + 1``.
    """

    taken: int = 0

    @property
    def next(self) -> int:
        """The index k of the next look (1 for the first)."""
        return self.taken + 1

    def level(self, confidence: float) -> float:
        """The confidence the next look gets: 1 - alpha / (k (k + 1)) for alpha = 1 - ``confidence``."""
        return look_confidence(confidence, self.next)

    def after(self, certificate: CertificateRecord | None) -> Looks:
        """The looks once an iteration with this certificate is recorded (one more if it looked)."""
        if certificate is None or certificate.look is None:
            return self
        return Looks(self.taken + 1)


def certificate_record(cert: Certificate, *, confidence: float, statement: str, holds: bool,
                       look: LookRecord | None, kind: CertificateKind,
                       policy: Sequence[int | None] | None = None) -> CertificateRecord:
    """A certificate's value, meta-policy (``policy``, default the certificate's own), route and
    per-subsystem lower bounds, as a record."""
    return CertificateRecord(
        value=float(cert.value), route=tuple(cert.route),
        policy=tuple(None if c is None else int(c) for c in (cert.policy if policy is None else policy)),
        lower={b.name: float(b.lower) for b in cert.subsystems}, confidence=float(confidence),
        statement=statement, holds=holds, look=look, kind=kind)


def exact_certificate(planner: Planner, measured: Mapping[str, float], confidence: float,
                      bound: BoundMethod, threshold: float) -> CertificateRecord:
    """Theorem 1 at the exact values ``measured`` (never the model file's guesses, which no policy
    was measured to attain); no statistics, no look. On the HLM or, for a task, on the product
    (:mod:`learning.core.planning`)."""
    cert = planner.certify({}, confidence, bound, exact=measured)
    return certificate_record(cert, confidence=cert.confidence, statement=cert.statement,
                              holds=cert.holds(threshold), look=None, kind="exact",
                              policy=planner.certified_policy(cert))


def rollout_certificate(planner: Planner, looks: Looks, confidence: float, bound: BoundMethod,
                        threshold: float, guide_counts: CountsDraw, look_counts: CountsDraw,
                        sampled: Sequence[str] = ()) -> CertificateRecord:
    """The guiding bound at the next look's level and, when it meets ``threshold``, the look.

    Args:
        planner: The HLM, or a task's product (:mod:`learning.core.planning`).
        looks: The looks taken so far.
        confidence: The run's confidence (for all its looks together).
        bound: The one-sided bound per entry state.
        threshold: The task's threshold T.
        guide_counts: Draws the guide's fresh counts (always called).
        look_counts: Draws the look's fresh counts (called only when the run looks).
        sampled: Subsystems whose counts come from entry states drawn from regions (pooled): their
            averaged bounds are used, and the statement says so.

    Returns:
        The record of the certificate the run looked at (``look`` set), or of the guide
        (``look`` None, ``holds`` False).
    """
    level = looks.level(confidence)
    pooled = bool(sampled)
    kind: CertificateKind = "sampled" if pooled else "rollouts"

    def what(route: Sequence[str]) -> str:
        averaged = [n for n in sampled if n in route]  # the route's subsystems carry the value
        return (f"P(task) with {', '.join(averaged)} averaged over entry states drawn uniformly from "
                "their entry regions" if averaged else "P(task)")

    guide = planner.certify(guide_counts(), level, bound, accept_pooled=pooled)
    if not guide.holds(threshold):
        return certificate_record(
            guide, confidence=confidence, holds=False, look=None, kind=kind,
            policy=planner.certified_policy(guide),
            statement=f"not certified: bounds at the next look's level {level:.6g} give "
                      f"{what(guide.route)} >= {lower_sig(guide.value)} < {threshold:g}")
    k = looks.next
    cert = planner.certify(look_counts(), level, bound, accept_pooled=pooled)
    holds = cert.holds(threshold)
    statement = (f"{what(cert.route)} >= {lower_sig(cert.value)} with confidence >= {confidence:.6g} "
                 f"(look {k} of the run, at {level:.6g})" if holds else
                 f"not certified: look {k} at {level:.6g} gave {what(cert.route)} >= "
                 f"{lower_sig(cert.value)} < {threshold:g}")
    return certificate_record(cert, confidence=confidence, holds=holds, statement=statement,
                              look=LookRecord(k, float(level), float(guide.value)), kind=kind,
                              policy=planner.certified_policy(cert))


def end_to_end_certificate(successes: int, trials: int, confidence: float, look: int, threshold: float,
                           route: Sequence[str], task: str | None = None) -> EndToEndRecord:
    """A one-sided Clopper-Pearson bound on the composed system's success from its initial state.

    The counts are the meta-policy's rollouts of the whole task at this look; look ``look`` gets
    confidence 1 - alpha / (look (look + 1)), so the bound holds at ``confidence`` at every look of
    the run at once, whichever look a reader (or the run's stopping rule) picks.
    ``task``: the formula of a ``task:`` model (its success is the formula holding on the
    rollout's sequence of HLM states), None for reaching the target.
    """
    level = look_confidence(confidence, look)
    value = lower_bound(successes, trials, level) if trials else 0.0
    holds = trials > 0 and value >= threshold
    event = "reach target" if task is None else f"task {task}"
    statement = (f"composed system: P({event} from the initial state) >= {lower_sig(value)} with "
                 f"confidence >= {confidence:.6g} ({successes}/{trials} rollouts of route "
                 f"{' -> '.join(route) or 'none'}; look {look} of the run, at {level:.6g})")
    return EndToEndRecord(value=float(value), confidence=float(confidence), look=look, level=float(level),
                          successes=successes, trials=trials, holds=bool(holds), statement=statement)
