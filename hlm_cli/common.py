"""What both commands share: the usage error, the argument types and the exit statuses.

Exit statuses (both commands): 0 holds / met, 1 does not hold / not met (a verdict was reached),
2 anything else that decided nothing: bad input or usage, a file that cannot be read or
written, out of memory, and any unexpected error (an *internal error*: one line naming it, the
traceback only with ``--debug``), 130 interrupted (Ctrl-C; the shell's 128 + SIGINT).
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from collections.abc import Callable, Sequence
from typing import NoReturn

from hlm.build import HighLevelModel
from hlm.errors import MAX_MESSAGE, HLMError, ModelValidationError, did_you_mean, shorten
from hlm.labelled import LabelledHLM
from hlm.numbers import parse_decimal

EXIT_INTERRUPTED = 130
"""Interrupted (Ctrl-C): nothing was decided (128 + SIGINT, as shells report it)."""
EXIT_STATUSES = ("0 holds, 1 does not hold, 2 bad input, usage, an unreadable file, out of memory or an "
                 "internal error (one line; --debug shows its traceback), 130 interrupted")
"""The exit statuses both commands share, as their --help epilogs state them."""
ISSUES = "the project's issue tracker"


class UsageError(HLMError):
    """Raised when the command line is malformed."""


def file_values(hlm: HighLevelModel | LabelledHLM, overrides: dict[str, float] | None
                ) -> dict[str, float | None]:
    """The model file's estimates (None where it has none) with ``--instantiate``'s overrides.

    Raises:
        UsageError: An override names an unknown subsystem.
    """
    values: dict[str, float | None] = {s.name: s.estimate for s in hlm.model.subsystems}
    for name in overrides or {}:
        if name not in hlm.index:
            raise UsageError(f"--instantiate: unknown subsystem '{name}'{did_you_mean(name, hlm.subsystems)}")
    values.update(overrides or {})
    return values


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are :class:`UsageError` naming the command's --help."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see {self.prog} --help)")


def probability_arg(text: str) -> float:
    """argparse type: a probability in [0, 1], as written (an :class:`hlm.numbers.Exact`: 0.81 is 81/100)."""
    try:
        value = parse_decimal(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], found '{text}'") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a probability in [0, 1], found {text}")
    return value


def confidence_arg(text: str) -> float:
    """argparse type: a confidence level in (0, 1)."""
    value = probability_arg(text)
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a confidence level in (0, 1), found {text}")
    return value


def seconds_arg(text: str) -> float:
    """argparse type: a positive, finite number of seconds."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, found '{text}'") from None
    if not 0.0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive, finite number of seconds, found {text}")
    return value


def add_debug_argument(p: argparse.ArgumentParser) -> None:
    """The ``--debug`` flag: an internal error prints its traceback."""
    p.add_argument("--debug", action="store_true",
                   help="on an internal error (exit 2), print the traceback as well")


MAX_PROBLEMS = 50
"""Problems of one model printed at most (the rest are counted)."""


def _one_line(text: str) -> str:
    return shorten(" ".join(text.split()))


def guarded(prog: str, argv: Sequence[str], body: Callable[[], int], *,
            interrupted: str = "interrupted; nothing was decided",
            each_problem: bool = False) -> int:
    """Run a command's ``body`` and turn every exception into an exit status and one message line.

    Expected failures (:class:`~hlm.errors.HLMError`: bad input or usage; :class:`OSError`: a file
    that cannot be read or written) print ``PROG: error: ...``; anything else prints
    ``PROG: internal error: TYPE: MESSAGE (...)``, with the traceback before it when ``argv``
    holds ``--debug``. All of these exit 2, never 1 (which means a verdict: "does not hold").

    Args:
        prog: The command's name, for messages.
        argv: The command line (read for ``--debug`` only: it must work before parsing does).
        body: The command; returns its exit status.
        interrupted: What to say on Ctrl-C (exit :data:`EXIT_INTERRUPTED`).
        each_problem: Print a :class:`~hlm.errors.ModelValidationError`'s problems one a line.
    """
    debug = "--debug" in argv
    try:
        return body()
    except SystemExit as exc:  # --help, --version
        return exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    except ModelValidationError as exc:
        problems = [str(p) for p in exc.problems] if each_problem else [str(exc)]
        for problem in problems[:MAX_PROBLEMS]:
            print(f"{prog}: error: {shorten(problem)}", file=sys.stderr)
        if len(problems) > MAX_PROBLEMS:
            print(f"{prog}: error: ... and {len(problems) - MAX_PROBLEMS} more problems", file=sys.stderr)
        return 2
    except HLMError as exc:
        print(f"{prog}: error: {shorten(str(exc), 4 * MAX_MESSAGE)}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader of stdout went away (| head): say nothing more there
        _silence_stdout()
        return 2
    except OSError as exc:
        print(f"{prog}: error: {shorten(str(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: {interrupted}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except MemoryError:
        if debug:
            traceback.print_exc()
        print(f"{prog}: error: out of memory (MemoryError): the problem is too large for this machine's "
              "memory", file=sys.stderr)
        return 2
    except Exception as exc:  # every other error is a bug: one line, exit 2
        if debug:
            traceback.print_exc()
        print(f"{prog}: internal error: {type(exc).__name__}: {_one_line(str(exc))} (please report it at "
              f"{ISSUES}; --debug shows the traceback)", file=sys.stderr)
        return 2


def _silence_stdout() -> None:
    """Point stdout at the null device, so that the interpreter's last flush does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass
