"""Typed records of an ICRL run's iterations, and their JSON form (one line each of ``log.jsonl``).

An :class:`IterationRecord` is what one iteration of
:class:`learning.icrl.loop.ICRLRun` did and measured: the training it spent, the
estimates, caps and lower bounds after it, the synthesized specification
(:class:`SynthesisRecord`), the meta-policy's plan at the estimates
(:class:`PlanRecord`), the composed system's measured rollouts
(:class:`MeasuredRollouts`) and, with a confidence, the certificate
(:class:`CertificateRecord`, with its :class:`LookRecord` when the run
looked). The loop's control flow reads these typed fields; the log, the
checkpoint, the plots (:mod:`learning.plots.figures`), the benchmark and
``hlm-train``'s printing read the JSON of :meth:`IterationRecord.to_json`.

Schema versions. Every record this version writes carries ``"schema": 2``
as its first key; the other keys are exactly those of schema 1, the records
of the previous version, which have no ``schema`` key.
:meth:`IterationRecord.from_json` reads both; in schema-1 records written
before they existed it reads these fields as absent: the certificate's
``policy`` (as ``[]``), ``look`` and ``kind`` (None), ``measured_policy`` and
``plan`` (None) and the measurement's ``max_steps`` and ``route_horizon``
(None). A record of a newer schema is refused (:class:`ValueError`, which the
run folder reports with the file and line). Nothing here imports more than
the standard library and :mod:`hlm.model`: reading a log needs neither torch
nor Gymnasium.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any, Literal, cast

from hlm.model import State
from verification.rounding import lower_sig

SCHEMA = 2
"""The schema of the records this version writes."""
READABLE_SCHEMAS = (1, 2)
"""The schemas :meth:`IterationRecord.from_json` reads (1: the previous version's, without the key)."""

Status = Literal["running", "met", "infeasible", "budget", "stopped"]
"""A run's status: ``running``, or why it ended (``stopped``: by ``max_iterations``, resumable)."""
MeasuredPolicy = Literal["certificate", "estimates", "specification"]
"""Whose meta-policy the composed system ran: the certificate's, the plan at the estimates, or the
synthesized specification's (while the estimates reach nothing)."""
CertificateKind = Literal["exact", "rollouts", "sampled"]
"""``exact``: Theorem 1 at exact values (no statistics); ``rollouts``: bounds from rollout counts per
entry state; ``sampled``: some subsystems' bounds are on their success averaged over entry states
drawn from regions (not their worst entry state)."""


def record_schema(data: Mapping[str, Any]) -> int:
    """The schema of a record's JSON (1 when it has no ``schema`` key).

    Raises:
        ValueError: A schema this version does not read.
    """
    schema = data.get("schema", 1)
    if isinstance(schema, bool) or schema not in READABLE_SCHEMAS:
        readable = ", ".join(map(str, READABLE_SCHEMAS))
        raise ValueError(f"record schema {schema!r}, this version reads schemas {readable}: read it "
                         "with the hlm-toolkit version that wrote it")
    return int(schema)


def plain(x: Any) -> Any:
    """A state or value as JSON data: tuples become lists (recursively), numpy scalars Python scalars."""
    if isinstance(x, list | tuple):
        return [plain(v) for v in x]
    item = getattr(x, "item", None)  # numpy scalars, without importing numpy
    return item() if callable(item) and not isinstance(x, int | float | str | bool) else x


def tupled(x: Any) -> Any:
    """JSON lists become tuples (recursively): states read back from JSON."""
    if isinstance(x, list):
        return tuple(tupled(v) for v in x)
    return x


@dataclass(frozen=True)
class CapRecord:
    """A subsystem's cap: the value it is held at, and why (``n_max``, ``plateau``, ``optimal``, ``file``)."""

    cap: float
    reason: str

    def to_json(self) -> dict[str, Any]:
        """``{"cap", "reason"}``."""
        return {"cap": self.cap, "reason": self.reason}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> CapRecord:
        """The cap of :meth:`to_json`'s data."""
        return cls(data["cap"], data["reason"])


@dataclass(frozen=True)
class SynthesisRecord:
    """The iteration's synthesis of subtask specifications.

    Attributes:
        status: The synthesis' status (``optimal``, ``infeasible``, ``limit``).
        spec: The required p_c per subsystem (None when infeasible).
        route: The subsystems the specification's meta-policy runs.
        predicted_at_spec: The task's success probability under ``spec``.
    """

    status: str
    spec: Mapping[str, float] | None
    route: tuple[str, ...]
    predicted_at_spec: float

    def to_json(self) -> dict[str, Any]:
        """``{"status", "spec", "route", "predicted_at_spec"}``."""
        return {"status": self.status, "spec": None if self.spec is None else dict(self.spec),
                "route": list(self.route), "predicted_at_spec": self.predicted_at_spec}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> SynthesisRecord:
        """The synthesis of :meth:`to_json`'s data."""
        spec = data["spec"]
        return cls(data["status"], None if spec is None else dict(spec), tuple(data["route"]),
                   data["predicted_at_spec"])


@dataclass(frozen=True)
class PlanRecord:
    """The meta-policy planned at the estimates: its route and predicted task success."""

    route: tuple[str, ...]
    predicted: float

    def to_json(self) -> dict[str, Any]:
        """``{"route", "predicted"}``."""
        return {"route": list(self.route), "predicted": self.predicted}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> PlanRecord:
        """The plan of :meth:`to_json`'s data."""
        return cls(tuple(data["route"]), data["predicted"])


@dataclass(frozen=True)
class MeasuredRollouts:
    """The composed system's measured rollouts from the initial state (JSON key ``measured``).

    Attributes:
        successes: Rollouts that reached the target.
        trials: Rollouts run.
        rate: successes / trials.
        ci99: The rate's two-sided 99% Clopper-Pearson interval.
        steps: Environment steps taken, over all rollouts.
        max_steps: The step limit of one rollout in all (None: only the horizons).
        route_horizon: The horizons of the measured route, summed (None in old records).
    """

    successes: int
    trials: int
    rate: float
    ci99: tuple[float, float]
    steps: int
    max_steps: int | None
    route_horizon: int | None

    def to_json(self) -> dict[str, Any]:
        """``{"successes", "trials", "rate", "ci99", "steps", "max_steps", "route_horizon"}``."""
        return {"successes": self.successes, "trials": self.trials, "rate": self.rate,
                "ci99": list(self.ci99), "steps": self.steps, "max_steps": self.max_steps,
                "route_horizon": self.route_horizon}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> MeasuredRollouts:
        """The measurement of :meth:`to_json`'s data (schema 1 may lack the last two fields)."""
        lo, hi = data["ci99"]
        return cls(data["successes"], data["trials"], data["rate"], (lo, hi), data["steps"],
                   data.get("max_steps"), data.get("route_horizon"))


@dataclass(frozen=True)
class LookRecord:
    """A look of a rollout-certifying run: its index k, its confidence level, the guide's value."""

    index: int
    confidence: float
    guide_value: float

    def to_json(self) -> dict[str, Any]:
        """``{"index", "confidence", "guide_value"}``."""
        return {"index": self.index, "confidence": self.confidence, "guide_value": self.guide_value}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> LookRecord:
        """The look of :meth:`to_json`'s data."""
        return cls(data["index"], data["confidence"], data["guide_value"])


@dataclass(frozen=True)
class CertificateRecord:
    """The iteration's certificate (:mod:`learning.icrl.looks`), or the bound that guides the synthesis.

    Attributes:
        value: The certified (or guiding) lower bound on the task's success.
        route: The subsystems its meta-policy runs.
        policy: Its meta-policy (subsystem index, or None, per HLM state; per product state of
            the task's automaton for a ``task:`` model: :mod:`learning.core.planning`).
        lower: Per subsystem, its lower bound.
        confidence: The run's confidence (exact certificates: the certificate's).
        statement: The certificate in words.
        holds: Whether it certifies the threshold.
        look: The look it was taken at (None: no look was taken; exact certificates).
        kind: ``exact`` or ``rollouts`` (None in old records).
    """

    value: float
    route: tuple[str, ...]
    policy: tuple[int | None, ...]
    lower: Mapping[str, float]
    confidence: float
    statement: str
    holds: bool
    look: LookRecord | None
    kind: CertificateKind | None

    def to_json(self) -> dict[str, Any]:
        """``{"value", "route", "policy", "lower", "confidence", "statement", "holds", "look", "kind"}``."""
        return {"value": self.value, "route": list(self.route), "policy": list(self.policy),
                "lower": dict(self.lower), "confidence": self.confidence, "statement": self.statement,
                "holds": self.holds, "look": None if self.look is None else self.look.to_json(),
                "kind": self.kind}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> CertificateRecord:
        """The certificate of :meth:`to_json`'s data (schema 1 may lack policy, look and kind)."""
        look = data.get("look")
        return cls(data["value"], tuple(data["route"]), tuple(data.get("policy", ())), dict(data["lower"]),
                   data["confidence"], data["statement"], data["holds"],
                   None if not look else LookRecord.from_json(look), data.get("kind"))


@dataclass(frozen=True)
class EndToEndRecord:
    """The composed system's own certificate at one iteration
    (:func:`learning.icrl.looks.end_to_end_certificate`).

    Attributes:
        value: The lower bound on the composed system's success from the initial state.
        confidence: The run's confidence for all its looks together.
        look: The look's index k (the iteration + 1).
        level: The confidence of this look alone, 1 - alpha / (k (k + 1)).
        successes, trials: The measured composed rollouts it rests on.
        holds: Whether the bound meets the threshold.
        statement: The certificate in words.
    """

    value: float
    confidence: float
    look: int
    level: float
    successes: int
    trials: int
    holds: bool
    statement: str

    def to_json(self) -> dict[str, Any]:
        """The fields as a JSON object."""
        return {"value": self.value, "confidence": self.confidence, "look": self.look, "level": self.level,
                "successes": self.successes, "trials": self.trials, "holds": self.holds,
                "statement": self.statement}

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> EndToEndRecord:
        """The record of :meth:`to_json`'s data."""
        return cls(**{k: data[k] for k in ("value", "confidence", "look", "level", "successes", "trials",
                                           "holds", "statement")})


@dataclass(frozen=True)
class CheckRecord:
    """One threshold a run's stopping rule checked at an iteration: "met" needs every one to hold.

    Attributes:
        what: What was compared: ``certificate`` (the HLM certificate), ``end-to-end bound`` (the
            composed system's own certificate) or ``prediction`` (no confidence asked for).
        value: Its value.
        threshold: The threshold it was compared with.
        against: ``T`` (the model's threshold, or ``--threshold``) or ``end-to-end threshold``.
        holds: Whether it meets the threshold (the certificate and the prediction decided exactly).
    """

    what: str
    value: float
    threshold: float
    against: str
    holds: bool

    def describe(self) -> str:
        """E.g. ``certificate P(task) >= 0.991 >= T = 0.99``."""
        label = "T = " if self.against == "T" else "the end-to-end threshold "
        what = "certificate P(task) >=" if self.what == "certificate" else self.what
        value = lower_sig(self.value) if self.what != "prediction" else f"{self.value:.6g}"
        return f"{what} {value} {'>=' if self.holds else '<'} {label}{self.threshold:g}"


@dataclass(frozen=True)
class ReusedRecord:
    """Where a reused subsystem came from (iteration 0 of a run with reused subsystems).

    Attributes:
        library: The library file.
        name: The subsystem's name there.
        steps: Training steps its policy took before this run.
        figures: ``measured``: this run measured the stored policy, as it measures its own, and
            uses only that measurement (logs of older versions may say ``reused``: they took the
            library's figures when obtained as the run obtains its own).
        trainer: Whether its trainer was reused too (else a fresh one trains it, if needed).
        library_value: The library's own figure for the subsystem (None: it has none), kept for
            comparison only; it enters no estimate, bound or certificate of the run.
        comparable: Whether the library obtained it as this run measures (estimator, actions), so
            that it should equal the run's measurement up to the rollouts' noise.
    """

    library: str
    name: str
    steps: int
    figures: str
    trainer: bool
    library_value: float | None = None
    comparable: bool | None = None


@dataclass(frozen=True)
class IterationRecord:
    """What one iteration of ICRL did and measured (iteration 0: the initial evaluation).

    Attributes:
        iteration: Its number.
        total_steps: Training steps of all subsystems together, after it.
        trained: The subsystem it trained (None: nothing was trained).
        steps: Training steps per subsystem.
        estimates: Per subsystem, the estimate of the policy in use.
        entry_values: Per subsystem, the estimate's value at each entry state.
        counts: Per subsystem estimated from rollouts, its (successes, trials) per entry state.
        caps: The capped subsystems' caps.
        lower: The lower bounds the next synthesis starts from.
        synthesis: The specification synthesized at its start (None for iteration 0).
        route: The route of the measured meta-policy.
        predicted: The HLM's prediction of the measured meta-policy's success.
        measured_policy: Whose meta-policy was measured (None in old records).
        plan: The meta-policy planned at the estimates (None in old records).
        measured: The composed system's measured rollouts.
        certificate: With a confidence, the certificate (or the guiding bound).
        status: The run's status after it.
        timings: Seconds spent per phase (synthesis, train, evaluate, composite).
        wall_time: Seconds the run has spent so far, over all sessions.
        message: Why the run ended, where it ended for a reason worth a sentence (else None,
            and no ``message`` key).
        restarted: For an iteration that trained, whether its trainer restarted from a fresh
            network (None, and no ``restarted`` key, where it trained nothing).
        end_to_end: The composed system's own certificate, where the run asks for one (else None,
            and no ``end_to_end`` key).
        trained_together: Parallel ICRL (workers > 1): every subsystem the iteration trained, largest
            gap first (``trained`` is the first); else None, and no key.
        filled: Parallel ICRL: the subsystems of ``trained_together`` that met their specification
            already and trained because a worker would otherwise have been idle
            (:meth:`~verification.synthesis.SynthesisResult.training_picks`); else None, and no key.
        for_end_to_end: The subsystems this iteration trained although every gap was 0, because the
            run needs the end-to-end certificate and the last look's fell short (the route's
            subsystems with the most room); else None, and no key.
        checks: Every threshold the stopping rule checked (:class:`CheckRecord`): the run met its
            goal iff all hold; None in logs older than this field.
        variant: Parallel ICRL: which variant ran (``parallel ICRL, up to N subsystems per
            iteration``); else None, and no key: Algorithm 1.
        lifted: The plateau caps this iteration lifted, by subsystem, because with them no
            meta-policy could meet the threshold (those subsystems train on); else None, and no key.
        reused: Iteration 0 of a run that reuses trained subsystems: each reused subsystem's
            source (``LIBRARY_FILE:NAME``) and whether its figures were reused or re-measured
            (else None, and no ``reused`` key).
    """

    iteration: int
    total_steps: int
    trained: str | None
    steps: Mapping[str, int]
    estimates: Mapping[str, float]
    entry_values: Mapping[str, tuple[tuple[State, float], ...]]
    counts: Mapping[str, tuple[tuple[int, int], ...]]
    caps: Mapping[str, CapRecord]
    lower: Mapping[str, float]
    synthesis: SynthesisRecord | None
    route: tuple[str, ...]
    predicted: float
    measured_policy: MeasuredPolicy | None
    plan: PlanRecord | None
    measured: MeasuredRollouts
    certificate: CertificateRecord | None
    status: Status
    timings: Mapping[str, float]
    wall_time: float
    message: str | None = None
    restarted: bool | None = None
    end_to_end: EndToEndRecord | None = None
    reused: Mapping[str, ReusedRecord] | None = None
    trained_together: tuple[str, ...] | None = None
    variant: str | None = None
    lifted: Mapping[str, float] | None = None
    filled: tuple[str, ...] | None = None
    for_end_to_end: tuple[str, ...] | None = None
    checks: tuple[CheckRecord, ...] | None = None

    def to_json(self) -> dict[str, Any]:
        """The record as one JSON object of schema :data:`SCHEMA` (``schema`` first)."""
        data: dict[str, Any] = {
            "schema": SCHEMA, "iteration": self.iteration, "total_steps": self.total_steps,
            "trained": self.trained, "steps": dict(self.steps), "estimates": dict(self.estimates),
            "entry_values": {n: [[plain(x), v] for x, v in xs] for n, xs in self.entry_values.items()},
            "counts": {n: [[k, t] for k, t in cs] for n, cs in self.counts.items()},
            "caps": {n: c.to_json() for n, c in self.caps.items()},
            "lower": dict(self.lower),
            "synthesis": None if self.synthesis is None else self.synthesis.to_json(),
            "route": list(self.route), "predicted": self.predicted, "measured_policy": self.measured_policy,
            "plan": None if self.plan is None else self.plan.to_json(),
            "measured": self.measured.to_json(),
            "certificate": None if self.certificate is None else self.certificate.to_json(),
            "status": self.status, "timings": dict(self.timings), "wall_time": self.wall_time,
        }
        if self.message is not None:
            data["message"] = self.message
        if self.restarted is not None:
            data["restarted"] = self.restarted
        if self.end_to_end is not None:
            data["end_to_end"] = self.end_to_end.to_json()
        if self.reused is not None:
            data["reused"] = {n: asdict(r) for n, r in self.reused.items()}
        if self.trained_together is not None:
            data["trained_together"] = list(self.trained_together)
        if self.variant is not None:
            data["variant"] = self.variant
        if self.lifted is not None:
            data["lifted"] = dict(self.lifted)
        if self.filled is not None:
            data["filled"] = list(self.filled)
        if self.for_end_to_end is not None:
            data["for_end_to_end"] = list(self.for_end_to_end)
        if self.checks is not None:
            data["checks"] = [asdict(c) for c in self.checks]
        return data

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> IterationRecord:
        """The record of a log line's JSON, of schema 1 or 2.

        Raises:
            ValueError: A schema this version does not read.
            KeyError, TypeError: A field is missing or malformed.
        """
        record_schema(data)
        synthesis, plan, cert = data["synthesis"], data.get("plan"), data["certificate"]
        return cls(
            iteration=data["iteration"], total_steps=data["total_steps"], trained=data["trained"],
            steps=dict(data["steps"]), estimates=dict(data["estimates"]),
            entry_values={n: tuple((tupled(x), v) for x, v in xs) for n, xs in data["entry_values"].items()},
            counts={n: tuple((k, t) for k, t in cs) for n, cs in data["counts"].items()},
            caps={n: CapRecord.from_json(c) for n, c in data["caps"].items()},
            lower=dict(data["lower"]),
            synthesis=None if synthesis is None else SynthesisRecord.from_json(synthesis),
            route=tuple(data["route"]), predicted=data["predicted"],
            measured_policy=data.get("measured_policy"),
            plan=None if plan is None else PlanRecord.from_json(plan),
            measured=MeasuredRollouts.from_json(data["measured"]),
            certificate=None if cert is None else CertificateRecord.from_json(cert),
            status=cast(Status, data["status"]), timings=dict(data["timings"]), wall_time=data["wall_time"],
            message=data.get("message"), restarted=data.get("restarted"),
            end_to_end=EndToEndRecord.from_json(data["end_to_end"]) if data.get("end_to_end") else None,
            reused=({n: ReusedRecord(**r) for n, r in data["reused"].items()} if data.get("reused")
                    else None),
            trained_together=tuple(data["trained_together"]) if data.get("trained_together") else None,
            variant=data.get("variant"),
            lifted=dict(data["lifted"]) if data.get("lifted") else None,
            filled=tuple(data["filled"]) if data.get("filled") else None,
            for_end_to_end=tuple(data["for_end_to_end"]) if data.get("for_end_to_end") else None,
            checks=(tuple(CheckRecord(**c) for c in data["checks"]) if data.get("checks") is not None
                    else None))
