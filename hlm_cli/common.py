"""What both commands share: the usage error and the argument types."""

from __future__ import annotations

import argparse
from typing import NoReturn

from hlm.errors import HLMError


class UsageError(HLMError):
    """Raised when the command line is malformed."""


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are :class:`UsageError` naming the command's --help."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see {self.prog} --help)")


def probability_arg(text: str) -> float:
    """argparse type: a probability in [0, 1]."""
    try:
        value = float(text)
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
