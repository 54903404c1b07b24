"""What one ``hlm-check`` run computed, as result objects, and the exit status they give."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from hlm.build import HighLevelModel
from hlm.model import State
from verification.certify import Certificate
from verification.reachability import ReachabilityResult
from verification.storm import StormResult
from verification.synthesis import SynthesisProblem, SynthesisResult

AGREEMENT_TOL = 1e-9
"""Largest difference from Storm, over all states, that counts as agreement."""
EXIT_HOLDS, EXIT_FAILS, EXIT_ERROR = 0, 1, 2


@dataclass(frozen=True)
class StormComparison:
    """Storm's answer on the same instantiated model and its largest difference from ours."""

    result: StormResult
    max_difference: float

    @property
    def agrees(self) -> bool:
        """Whether every state's value agrees to :data:`AGREEMENT_TOL`."""
        return self.max_difference <= AGREEMENT_TOL


@dataclass(frozen=True)
class CheckReport:
    """Everything one ``hlm-check`` run computed, as result objects (rendered at the end).

    Attributes:
        hlm: The HLM.
        threshold: The threshold decided against (None: none given).
        missing: Subsystems without a success estimate (the check is skipped).
        reachability: The maximum-reachability result at the estimates (None if skipped).
        storm: Storm's answer (``--storm``).
        problem: The decomposition problem (``--synthesize``).
        synthesis: Its solution.
        certificate: The certificate (``--confidence``).
        successes_needed: Per used subsystem: its specification and, per entry
            state, the consecutive successes its anytime bound needs.
        export: The written PRISM model and properties files.
    """

    hlm: HighLevelModel
    threshold: float | None
    missing: tuple[str, ...] = ()
    reachability: ReachabilityResult | None = None
    storm: StormComparison | None = None
    problem: SynthesisProblem | None = None
    synthesis: SynthesisResult | None = None
    certificate: Certificate | None = None
    successes_needed: Mapping[str, tuple[float, tuple[tuple[State | None, int | None], ...]]] | None = None
    export: tuple[Path, Path] | None = None

    @property
    def holds(self) -> bool | None:
        """Whether the estimates meet the threshold (decided exactly at the edge); None if undecided."""
        if self.threshold is None or self.reachability is None:
            return None
        return self.reachability.meets(self.threshold)

    @property
    def certified(self) -> bool | None:
        """Whether the certificate meets the threshold; None without both."""
        if self.threshold is None or self.certificate is None:
            return None
        return self.certificate.holds(self.threshold)

    def exit_status(self) -> int:
        """2 if Storm disagrees; else 1 if the certificate, the decomposition or the check fails; else 0."""
        if self.storm is not None and not self.storm.agrees:
            return EXIT_ERROR
        if self.certified is False:
            return EXIT_FAILS
        if self.synthesis is not None:
            return EXIT_HOLDS if self.synthesis.status != "infeasible" else EXIT_FAILS
        if self.certificate is not None:
            return EXIT_HOLDS
        return EXIT_FAILS if self.holds is False else EXIT_HOLDS
