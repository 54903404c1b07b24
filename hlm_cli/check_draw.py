"""``hlm-check --draw FILE``: the HLM's picture (:func:`hlm.graph.to_networkx`, :mod:`hlm.draw`).

The file's suffix picks the format (:data:`hlm.draw.SUFFIXES`: ``.dot``, ``.svg``, ``.png``);
another suffix is a usage error (exit 2) before anything is computed. On a ``target:`` model the
edges carry the estimates (the file's, with ``--instantiate``'s overrides) and the optimal
meta-policy's route is highlighted; with ``--synthesize`` they carry the synthesis' bounds and
specification and its route is highlighted. On a ``task:`` model the labelled HLM is drawn with
the atoms its states satisfy and the subsystems of the product's route (the synthesis' where
``--synthesize`` found one) highlighted.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from hlm.draw import SUFFIXES, write_drawing
from hlm.graph import Figures, to_networkx
from hlm.labelled import LabelledHLM
from hlm_cli.check_report import CheckReport
from hlm_cli.common import UsageError, file_values
from verification.product import TaskResult
from verification.task_synthesis import TaskSynthesisResult


def draw_arg(text: str) -> str:
    """argparse type: a file name ending in one of :data:`hlm.draw.SUFFIXES`."""
    if Path(text).suffix.lower() not in SUFFIXES:
        raise argparse.ArgumentTypeError(
            f"expected a file ending in {', '.join(SUFFIXES[:-1])} or {SUFFIXES[-1]}, found '{text}'")
    return text


def add_draw_argument(p: argparse.ArgumentParser) -> None:
    """The ``--draw FILE`` flag."""
    p.add_argument("--draw", type=draw_arg, metavar="FILE",
                   help="write the HLM's picture to FILE: .dot (Graphviz text), .svg or .png (matplotlib: "
                        "pip install 'hlm-toolkit[draw]'); states as boxes, one arrow per subsystem with its "
                        "estimate (with --synthesize: its specification), the route in bold")


def _write(path: str, graph: object, title: str, json_out: bool, out: TextIO) -> Path:
    try:
        written = write_drawing(graph, path, title)
    except OSError as exc:
        raise UsageError(f"--draw: cannot write {path}: {exc.strerror or exc}") from None
    if not json_out:
        out.write(f"wrote {written} (the HLM's picture)\n")
    return written


def _arrow(route: tuple[str, ...] | list[str]) -> str:
    return " \u2192 ".join(route) if route else "none"


def draw_report(args: argparse.Namespace, report: CheckReport, out: TextIO) -> Path | None:
    """``--draw`` on a ``target:`` model, from the report's results; None without ``--draw``."""
    if not args.draw:
        return None
    hlm = report.hlm
    name = hlm.model.name
    if report.synthesis is not None and report.problem is not None:
        p, syn = report.problem, report.synthesis
        figures = Figures.of_bounds(hlm.subsystems, p.lower, p.upper, p.capped, p.estimated)
        graph = to_networkx(hlm, figures, synthesis=syn)
        what = "specification" if syn.spec is not None else f"no specification ({syn.status})"
        title = f"{name}: subtask {what} for P \u2265 {float(p.threshold):g}; route {_arrow(syn.route)}"
    else:
        figures = Figures.of_model(hlm.model, file_values(hlm, args.instantiate))
        reach = report.reachability
        graph = to_networkx(hlm, figures, route=None if reach is None else reach.route)
        title = f"{name}: HLM" if reach is None else \
            f"{name}: max P(reach {hlm.model.target}) = {reach.value:.4g}; route {_arrow(reach.route)}"
    return _write(args.draw, graph, title, args.json, out)


@dataclass(frozen=True)
class _TaskSpec:
    """A task synthesis as :func:`hlm.graph.to_networkx` reads it."""

    spec: np.ndarray | None
    route: tuple[str, ...]


def draw_task(args: argparse.Namespace, hlm: LabelledHLM, result: TaskResult | None,
              synthesis: TaskSynthesisResult | None, out: TextIO) -> Path | None:
    """``--draw`` on a ``task:`` model: the labelled HLM, the product route's subsystems highlighted
    (the synthesis' route and specification where there is one); None without ``--draw``."""
    if not getattr(args, "draw", None):
        return None
    name, formula = hlm.model.name, hlm.task.text
    figures = Figures.of_model(hlm.model, file_values(hlm, args.instantiate))
    if synthesis is not None:
        route = tuple(hlm.subsystems[c] for c in synthesis.check.route())
        graph = to_networkx(hlm, figures, synthesis=_TaskSpec(synthesis.spec, route))
        title = f"{name}: task {formula}; specification's route {_arrow(route)}"
    elif result is not None:
        route = tuple(hlm.subsystems[c] for c in result.route())
        graph = to_networkx(hlm, figures, route=route)
        title = f"{name}: max P({formula}) = {result.value:.4g}; route {_arrow(route)}"
    else:
        graph = to_networkx(hlm, figures)
        title = f"{name}: task {formula}"
    return _write(args.draw, graph, title, args.json, out)
