"""Pictures of the HLM graph (:func:`hlm.graph.to_networkx`): Graphviz DOT text, SVG and PNG.

:func:`write_drawing` picks the format by the file's suffix (:data:`SUFFIXES`). ``.dot`` is
written as text here, with no dependency (Graphviz's ``dot -Tpng`` draws it); ``.svg`` and
``.png`` are drawn with matplotlib (imported lazily: :class:`~hlm.errors.MissingDependencyError`
names the extra where it is missing), with no system Graphviz needed, on the layered layout of
:mod:`hlm.layout`.

What is drawn, in both: every HLM state but an isolated failure state
(:func:`hlm.layout.drawn_nodes`: the failure of a subsystem, probability 1 - p_c, is implicit),
the initial state marked, one arrow per edge labelled with the subsystem's name and its figures
(:func:`edge_text`), the route's arrows bold and coloured, the arrows of subsystems estimated at 0
dashed.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Hashable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hlm.errors import MissingDependencyError
from hlm.layout import drawn_nodes, layered_layout

SUFFIXES = (".dot", ".svg", ".png")
"""The file suffixes :func:`write_drawing` writes."""

ROUTE_COLOR = "#1f5fbf"
"""The route's arrows and labels."""
EDGE_COLOR = "#6b6b6b"
"""Every other arrow."""
FILL = {"inner": "#f4f4f4", "goal": "#c8ebc8", "fail": "#f6cccc", "end": "#e2e2e2"}
"""Node fill by kind; the initial state's is :data:`INITIAL_FILL`."""
INITIAL_FILL = "#d6e6fa"
FONT_SIZE = 9.0
"""Points, node labels; edge labels are one point smaller."""


def _fixed(x: float, up: bool) -> str:
    """At most three decimals, at least two (0.99, 0.912, 1.00), rounded up where ``up`` (a
    required p_c is never shown below itself), else to nearest."""
    if up:
        x = math.ceil(x * 1000 - 1e-9) / 1000
    text = f"{x:.3f}"
    return text[:-1] if text.endswith("0") else text


def edge_text(data: Mapping[str, Any]) -> str:
    """An edge's label: the subsystem's name, then its estimate; with a specification ``estimate ->
    required`` where the specification exceeds the estimate (required rounded up; ``?`` for no
    estimate), and ``cap X`` where capped."""
    est, spec, cap = data.get("estimate"), data.get("spec"), data.get("cap")
    figures = "" if est is None else _fixed(est, False)
    if spec is not None and (est is None or spec > est + 1e-12):
        figures = f"{figures or '?'} \u2192 {_fixed(spec, True)}"
    if cap is not None:
        figures += ("  " if figures else "") + f"cap {_fixed(cap, False)}"
    return str(data["name"]) + ("\n" + figures if figures else "")


def node_text(data: Mapping[str, Any]) -> str:
    """A node's label: its ``label``, then (``task:`` models) the atoms it satisfies after ``\u22a8``."""
    atoms = data.get("atoms") or ()
    return str(data["label"]) + ("\n\u22a8 " + ", ".join(atoms) if atoms else "")


# -- DOT ------------------------------------------------------------------------------------------

def _quote(value: object) -> str:
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, tuple | list | frozenset):
        text = ",".join(map(str, value))
    else:
        text = str(value)
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def _attrs(items: Mapping[str, object]) -> str:
    return ", ".join(f"{k}={_quote(v)}" for k, v in items.items() if v is not None)


def to_dot(graph: Any, title: str | None = None) -> str:
    """The graph as Graphviz DOT text: a ``digraph`` laid out left to right, every node and edge
    attribute of :func:`hlm.graph.to_networkx` kept (tuples joined by commas; None left out), plus
    Graphviz's ``label``, ``fillcolor``, ``color``, ``penwidth`` and ``style``."""
    g = graph.graph
    head = {"rankdir": "LR", "label": title, "labelloc": "t" if title else None, "fontname": "Helvetica"}
    lines = [f"digraph {_quote(g.get('name') or 'hlm')} {{", f"  graph [{_attrs(head)}];",
             '  node [shape=box, style="rounded,filled", fontname="Helvetica", fontsize=10];',
             '  edge [fontname="Helvetica", fontsize=9];']
    for n in drawn_nodes(graph):
        d = graph.nodes[n]
        attrs = dict(d)
        attrs["label"] = node_text(d)
        attrs["fillcolor"] = INITIAL_FILL if d.get("initial") else FILL.get(d["kind"], FILL["inner"])
        if d.get("initial"):
            attrs["penwidth"] = 2
        lines.append(f"  {n} [{_attrs(attrs)}];")
    for u, v, key, d in graph.edges(keys=True, data=True):
        attrs = {"key": key, **d, "label": edge_text(d),
                 "color": ROUTE_COLOR if d.get("on_route") else EDGE_COLOR,
                 "fontcolor": ROUTE_COLOR if d.get("on_route") else "black",
                 "penwidth": 2.5 if d.get("on_route") else 1,
                 "style": "dashed" if d.get("estimate") == 0 and not d.get("on_route") else None}
        lines.append(f"  {u} -> {v} [{_attrs(attrs)}];")
    lines.append("}")
    return "\n".join(lines) + "\n"


# -- matplotlib -----------------------------------------------------------------------------------

def _pyplot() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise MissingDependencyError("matplotlib", "draw") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


@dataclass(frozen=True)
class _Box:
    """A node's box on the picture, in inches: centre and half sizes."""

    x: float
    y: float
    half_w: float
    half_h: float

    def rim(self, toward: tuple[float, float], margin: float = 0.03) -> tuple[float, float]:
        """Where the ray from the centre toward a point leaves the box (plus ``margin``)."""
        dx, dy = toward[0] - self.x, toward[1] - self.y
        if dx == 0 and dy == 0:
            return self.x, self.y
        t = min(math.inf if dx == 0 else (self.half_w + margin) / abs(dx),
                math.inf if dy == 0 else (self.half_h + margin) / abs(dy))
        return self.x + t * dx, self.y + t * dy


def _text_size(text: str, size: float, bold: bool = False) -> tuple[float, float]:
    """Width and height of ``text`` in inches at ``size`` points (measured on the font)."""
    from matplotlib.font_manager import FontProperties
    from matplotlib.textpath import TextPath

    prop = FontProperties(size=size, weight="bold" if bold else "normal")
    lines = text.split("\n")
    width = max(TextPath((0, 0), line or " ", size=size, prop=prop).get_extents().width for line in lines)
    return width / 72, len(lines) * size * 1.25 / 72


def _bow(a: tuple[float, float], b: tuple[float, float], bend: float) -> tuple[float, float]:
    """The control point of a quadratic curve from ``a`` to ``b`` whose middle lies ``bend`` inches to
    the left of the straight line (seen from ``a``)."""
    length = math.hypot(b[0] - a[0], b[1] - a[1]) or 1.0
    nx, ny = -(b[1] - a[1]) / length, (b[0] - a[0]) / length
    return (a[0] + b[0]) / 2 + 2 * bend * nx, (a[1] + b[1]) / 2 + 2 * bend * ny


def _quadratic(a: tuple[float, float], c: tuple[float, float], b: tuple[float, float]
               ) -> list[tuple[float, float]]:
    ts = [i / 24 for i in range(25)]
    return [((1 - t) ** 2 * a[0] + 2 * t * (1 - t) * c[0] + t * t * b[0],
             (1 - t) ** 2 * a[1] + 2 * t * (1 - t) * c[1] + t * t * b[1]) for t in ts]


def _spline(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Points along the Catmull-Rom spline through ``points`` (12 a piece)."""
    ext = [points[0], *points, points[-1]]
    out: list[tuple[float, float]] = []
    for k in range(1, len(ext) - 2):
        p0, p1, p2, p3 = ext[k - 1], ext[k], ext[k + 1], ext[k + 2]
        for i in range(12):
            t = i / 12
            x, y = (0.5 * (2 * p1[d] + (p2[d] - p0[d]) * t
                           + (2 * p0[d] - 5 * p1[d] + 4 * p2[d] - p3[d]) * t * t
                           + (3 * p1[d] - p0[d] - 3 * p2[d] + p3[d]) * t ** 3) for d in (0, 1))
            out.append((x, y))
    out.append(points[-1])
    return out


def figure(graph: Any, title: str | None = None) -> Any:
    """The picture as a matplotlib Figure (the caller closes it); see the module docstring.

    Raises:
        MissingDependencyError: matplotlib is not installed.
    """
    plt = _pyplot()
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch
    from matplotlib.path import Path as MplPath

    layout = layered_layout(graph)
    nodes = list(layout.layer)
    texts = {n: node_text(graph.nodes[n]) for n in nodes}
    sizes = {n: _text_size(texts[n], FONT_SIZE) for n in nodes}
    edges = [(u, v, k, d) for u, v, k, d in graph.edges(keys=True, data=True) if (u, v, k) in layout.paths]
    labels = {(u, v, k): edge_text(d) for u, v, k, d in edges}
    label_sizes = {e: _text_size(t, FONT_SIZE - 1, True) for e, t in labels.items()}
    # Columns: each as wide as its widest node; each gap as wide as the widest label placed in it.
    widths = [0.0] * layout.n_layers
    for n in nodes:
        widths[layout.layer[n]] = max(widths[layout.layer[n]], sizes[n][0] + 0.3)
    gaps = [0.9] * max(layout.n_layers - 1, 0)
    for u, v, k, _ in edges:
        lu = layout.layer[u]
        path = layout.paths[(u, v, k)]
        lv = path[0][0] if path else layout.layer[v]
        if lv != lu:
            g = min(lu, lv)
            gaps[g] = max(gaps[g], label_sizes[(u, v, k)][0] + 0.7)
    xs = []
    at = 0.0
    for i, w in enumerate(widths):
        xs.append(at + w / 2)
        at += w + (gaps[i] if i < len(gaps) else 0.0)
    row_h = max(0.95, max(s[1] for s in sizes.values()) + 0.5)
    boxes = {n: _Box(xs[layout.layer[n]], -layout.row[n] * row_h, sizes[n][0] / 2 + 0.15,
                     sizes[n][1] / 2 + 0.1) for n in nodes}
    top = max(b.y + b.half_h for b in boxes.values()) + 0.35
    bottom = min(b.y - b.half_h for b in boxes.values()) - 0.35
    left, right = -0.75, at + 0.3
    per_char = 0.5 * (FONT_SIZE - 1) / 72  # inches a character of the caption takes, about
    caption = textwrap.fill(_caption(graph), width=max(40, int((right - left - 0.2) / per_char)))
    title_size = FONT_SIZE + 1.5
    if title:
        title = textwrap.fill(title, width=max(30, int((right - left - 0.3) / (per_char * title_size
                                                                               / (FONT_SIZE - 1)))))
    head = 0.25 + (title.count("\n") + 1) * 1.25 * title_size / 72 if title else 0.1
    foot = 0.2 + (caption.count("\n") + 1) * 1.2 * (FONT_SIZE - 1) / 72
    height = top - bottom + head + foot
    fig = plt.figure(figsize=(right - left, height))
    ax = fig.add_axes((0, foot / height, 1, (top - bottom) / height))
    ax.set_xlim(left, right)
    ax.set_ylim(bottom, top)
    ax.set_axis_off()
    for n in nodes:
        d, b = graph.nodes[n], boxes[n]
        initial = bool(d.get("initial"))
        fill = INITIAL_FILL if initial else FILL.get(d["kind"], FILL["inner"])
        ax.add_patch(FancyBboxPatch((b.x - b.half_w, b.y - b.half_h), 2 * b.half_w, 2 * b.half_h,
                                    boxstyle="round,pad=0,rounding_size=0.1", facecolor=fill,
                                    edgecolor="black", linewidth=1.6 if initial else 0.9, zorder=3))
        ax.text(b.x, b.y, texts[n], ha="center", va="center", fontsize=FONT_SIZE, zorder=4,
                linespacing=1.1)
        if initial:
            ax.add_patch(FancyArrowPatch((b.x - b.half_w - 0.5, b.y), (b.x - b.half_w - 0.03, b.y),
                                         arrowstyle="-|>", mutation_scale=12, color="black", lw=1.2,
                                         zorder=2))
    pairs: dict[frozenset[Hashable], list[tuple[Hashable, Hashable, str]]] = {}
    for u, v, k, _ in edges:
        if u != v and not layout.paths[(u, v, k)]:
            pairs.setdefault(frozenset((u, v)), []).append((u, v, k))
    bend: dict[tuple[Hashable, Hashable, str], float] = {}
    for group in pairs.values():
        anchor = min(group[0][:2], key=str)
        for i, (u, v, k) in enumerate(group):
            side = 1.0 if u == anchor else -1.0
            bend[(u, v, k)] = side * 0.22 * (i - (len(group) - 1) / 2) if len(group) > 1 else 0.0
            if len(group) > 1 and len({e[0] for e in group}) > 1 and len(group) == 2:
                bend[(u, v, k)] = 0.2  # one each way: both bow to their own left
    for u, v, k, d in edges:
        e = (u, v, k)
        route = bool(d.get("on_route"))
        color = ROUTE_COLOR if route else EDGE_COLOR
        bu, bv = boxes[u], boxes[v]
        way = [(xs[layer], -row * row_h) for layer, row in layout.paths[e]]
        if u == v:  # a loop over the top of the box
            top_y = bu.y + bu.half_h + 0.03
            pts = _quadratic((bu.x - bu.half_w / 3, top_y), (bu.x, top_y + 0.9),
                             (bu.x + bu.half_w / 3, top_y))
        elif way:
            pts = _spline([bu.rim(way[0]), *way, bv.rim(way[-1])])
        else:
            ctrl = _bow((bu.x, bu.y), (bv.x, bv.y), bend.get(e, 0.0))
            pts = _quadratic(bu.rim(ctrl), ctrl, bv.rim(ctrl))
        mid = pts[6] if way else pts[len(pts) * 9 // 20]  # short of the middle: the head shows
        arrow = FancyArrowPatch(path=MplPath(pts), arrowstyle="-|>", mutation_scale=13 if route else 10,
                                color=color, lw=2.4 if route else 1.0, zorder=5 if route else 1,
                                linestyle="--" if d.get("estimate") == 0 and not route else "-")
        ax.add_patch(arrow)
        ax.text(mid[0], mid[1], labels[e], ha="center", va="center", fontsize=FONT_SIZE - 1,
                color=color if route else "black", fontweight="bold" if route else "normal", zorder=6,
                linespacing=1.05, bbox={"boxstyle": "round,pad=0.12", "facecolor": "white",
                                        "edgecolor": "none", "alpha": 0.85})
    if title:
        fig.text(0.5, 1 - 0.12 / height, title, ha="center", va="top", fontsize=title_size, linespacing=1.25)
    fig.text(0.01, 0.08 / height, caption, ha="left", va="bottom", fontsize=FONT_SIZE - 1, color="0.3",
             linespacing=1.2)
    return fig


def _caption(graph: Any) -> str:
    specs = any(d.get("spec") is not None for _, _, d in graph.edges(data=True))
    figures = "estimate p_c (\u2192 the required p_c, rounded up, where higher)" if specs else "estimate p_c"
    route = ", bold: the route" if any(d.get("on_route") for _, _, d in graph.edges(data=True)) else ""
    return (f"arrow: a subsystem's success, labelled with its name and {figures}{route}; its failure "
            "(1 - p_c) leads to the failure state, not drawn")


def write_drawing(graph: Any, path: str | Path, title: str | None = None) -> Path:
    """Write the graph to ``path``: DOT text for ``.dot``, a picture for ``.svg`` or ``.png``.

    Raises:
        ValueError: Another suffix (callers check :data:`SUFFIXES` first, to report it as usage).
        MissingDependencyError: ``.svg`` or ``.png`` without matplotlib.
    """
    out = Path(path)
    suffix = out.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"cannot draw to '{out}': expected a file ending in {', '.join(SUFFIXES)}")
    if suffix == ".dot":
        out.write_text(to_dot(graph, title), encoding="utf-8")
        return out
    fig = figure(graph, title)
    try:
        plt = _pyplot()
        metadata: dict[str, Any] = {"Date": None} if suffix == ".svg" else {"Software": None}
        fig.savefig(out, format=suffix[1:], metadata=metadata, dpi=110)
    finally:
        plt.close(fig)
    return out
