"""The one exception hierarchy of hlm-toolkit.

Only the command-line entry points catch these; library code raises them and
lets callers decide. Every message says what was expected and what was found,
and errors about a model file carry the file, the path inside it
(``subsystems.c4.exit``) and, where known, the line.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

MAX_MESSAGE = 600
"""Longest message part kept whole: a value found in a hostile file may be megabytes long."""


def shorten(text: str, limit: int = MAX_MESSAGE) -> str:
    """``text``, or its start and end with the number of characters cut between them."""
    if len(text) <= limit:
        return text
    head, tail = text[: limit * 2 // 3], text[-(limit // 3):]
    return f"{head}...({len(text) - len(head) - len(tail)} characters cut)...{tail}"


class HLMError(Exception):
    """Base class of every error hlm-toolkit raises on purpose."""


class ModelFileError(HLMError):
    """Raised when a model file is unreadable, malformed or inconsistent.

    Attributes:
        file: The model file (or ``<string>``).
        path: Dotted path inside the document (``subsystems.c4.exit``), or "".
        line: 1-based line of the offending item, or None.
        problem: The message without location.
    """

    def __init__(self, problem: str, *, file: str = "<string>", path: str = "",
                 line: int | None = None) -> None:
        self.file = shorten(file)
        self.path = shorten(path)
        self.line = line
        self.problem = shorten(problem)
        super().__init__(self.location() + self.problem)

    def location(self) -> str:
        """The ``file:line: path: `` prefix of the message."""
        where = self.file if self.line is None else f"{self.file}:{self.line}"
        return f"{where}: {self.path}: " if self.path else f"{where}: "


class ModelReadError(ModelFileError):
    """Raised when the model file cannot be opened or decoded."""


class ModelSyntaxError(ModelFileError):
    """Raised when the model file is not well-formed YAML."""


class ModelSchemaError(ModelFileError):
    """Raised when a field is missing, unknown, of the wrong type or out of range."""


class UnknownNameError(ModelFileError):
    """Raised when a reference names a condition or subsystem that does not exist."""


class ModelValidationError(HLMError):
    """Raised when whole-model checks fail; carries every problem found.

    Attributes:
        problems: One :class:`ModelFileError` per problem, in file order.
    """

    def __init__(self, problems: Sequence[ModelFileError]) -> None:
        self.problems = tuple(problems)
        super().__init__("\n".join(str(p) for p in self.problems))


class NotComposableError(ModelFileError):
    """Raised when an exit set partly overlaps an entry set or the target."""


class AssumptionError(ModelFileError):
    """Raised when a model breaks one of the paper's standing assumptions."""


class RegionError(HLMError):
    """Raised when a region is malformed or an operation on it is impossible.

    For example a ball of radius 0, points of the wrong dimension, or
    sampling a coordinate that no constraint bounds and no caller's bound covers.
    """


class UndecidableRelationError(RegionError):
    """Raised when the relation of two region conditions cannot be decided exactly.

    :meth:`hlm.regions.Region.relation` decides with rational arithmetic. It
    raises this error, naming both conditions and saying why, rather than guess.

    Attributes:
        first, second: The two conditions' names ("" when unnamed).
        reason: Why the decision is out of reach.
    """

    def __init__(self, first: str, second: str, reason: str) -> None:
        self.first = first
        self.second = second
        self.reason = reason
        a = f"'{first}'" if first else "the first region"
        b = f"'{second}'" if second else "the second region"
        super().__init__(f"cannot decide exactly how {a} and {b} relate (subset, disjoint or "
                         f"partly overlapping): {reason}")


class ParameterError(HLMError):
    """Raised when success probabilities are missing, unknown or outside [0, 1]."""


class RouteError(HLMError):
    """Raised when a route names an unknown subsystem or one that cannot start where the route is."""


class ConvergenceError(HLMError):
    """Raised when an iterative solver does not reach its tolerance in max_iter steps."""


class MissingDependencyError(HLMError):
    """Raised when an optional back end is not installed; names the pip command."""

    def __init__(self, module: str, extra: str) -> None:
        self.module = module
        self.extra = extra
        super().__init__(
            f"this feature needs the '{module}' package, which is not installed; "
            f"install it with: pip install 'hlm-toolkit[{extra}]'"
        )


class BackendError(HLMError):
    """Raised when an external back end (Storm) fails or disagrees with us."""


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """A ``; did you mean 'x'?`` suffix for an unknown name, or "" if none is close."""
    import difflib

    close = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return f"; did you mean '{close[0]}'?" if close else ""
