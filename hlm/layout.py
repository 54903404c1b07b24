"""A layered layout of the HLM graph (:func:`hlm.graph.to_networkx`) for :mod:`hlm.draw`.

The layers run from left to right, as Sugiyama's method lays out a directed graph: a depth-first
search from the initial state (the route's edges first) marks the edges that close a cycle, which
count as turned around; each state's layer is its longest path from the initial state over the
rest, and the goal is put in the last layer; an edge that spans several layers runs through a
placeholder in each layer between, so that it bends around the states there; the states of a layer
are then ordered by the mean place of their neighbours in the layer before (sweeping right) or
after (sweeping left), :data:`SWEEPS` sweeps each way, a stable sort: where the means tie the
search's order stays, which puts the route first; of the search's order and each sweep's, the
one with the fewest crossing edges is kept (the first of those tied). The same graph gives the
same layout.

Complexity: O(SWEEPS x (N log N + S^2)) for N states and placeholders and S <= :data:`MAX_COUNTED`
segments, O(SWEEPS x N log N) past it.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import Any

SWEEPS = 4
"""Ordering sweeps each way."""
MAX_COUNTED = 2_000
"""Segments (edge pieces between neighbouring layers) up to which the crossings of each sweep's
order are counted and the order with the fewest kept; a larger graph keeps its last sweep's."""

Edge = tuple[Hashable, Hashable, str]
"""An edge of the graph: (u, v, key)."""


def drawn_nodes(graph: Any) -> list[Hashable]:
    """The nodes drawn: all but an isolated failure state (the failure of a subsystem is implicit;
    the failure state is drawn only where some subsystem's success ends there), in the graph's order."""
    return [n for n, d in graph.nodes(data=True) if not (d["kind"] == "fail" and graph.degree(n) == 0)]


@dataclass(frozen=True)
class Layout:
    """Where :func:`layered_layout` puts the drawn nodes, in layer and row units.

    Attributes:
        layer: Each drawn node's layer (0: the initial state's, unless something leads to it).
        row: Each drawn node's place in its layer (0: top), the layers centred on the fullest.
        paths: Per edge ``(u, v, key)`` between drawn nodes, the (layer, row) points of its
            placeholders, in order from u (``()`` for an edge between neighbouring layers).
        back: The edges that close a cycle (drawn against the layers' order).
        n_layers: The number of layers.
        n_rows: Rows of the fullest layer, placeholders included.
    """

    layer: Mapping[Hashable, int]
    row: Mapping[Hashable, float]
    paths: Mapping[Edge, tuple[tuple[int, float], ...]]
    back: frozenset[Edge]
    n_layers: int
    n_rows: int


def _depth_first(graph: Any, nodes: Sequence[Hashable], start: Hashable) -> tuple[list[Hashable], set[Edge]]:
    """The nodes in depth-first order from ``start`` (then from each node not reached yet), the
    route's edges first, and the edges that close a cycle (to a node on the search's stack)."""
    drawn = set(nodes)
    order: list[Hashable] = []
    back: set[Edge] = set()
    on_stack: set[Hashable] = set()
    seen: set[Hashable] = set()

    def out(n: Hashable) -> list[Edge]:
        edges = [(u, v, k) for u, v, k, d in graph.out_edges(n, keys=True, data=True) if v in drawn]
        return sorted(edges, key=lambda e: not graph.edges[e].get("on_route", False))

    for root in [start, *nodes]:
        if root in seen:
            continue
        seen.add(root)
        on_stack.add(root)
        order.append(root)
        stack = [(root, iter(out(root)))]
        while stack:
            n, it = stack[-1]
            e = next(it, None)
            if e is None:
                on_stack.discard(n)
                stack.pop()
                continue
            v = e[1]
            if v in on_stack:
                back.add(e)
            elif v not in seen:
                seen.add(v)
                on_stack.add(v)
                order.append(v)
                stack.append((v, iter(out(v))))
    return order, back


def _layers(graph: Any, nodes: Sequence[Hashable], order: Sequence[Hashable],
            forward: Mapping[Edge, tuple[Hashable, Hashable]]) -> dict[Hashable, int]:
    """Longest paths over the forward edges (Kahn's order, ties by ``order``); the goal last."""
    place = {n: i for i, n in enumerate(order)}
    succ: dict[Hashable, list[Hashable]] = {n: [] for n in nodes}
    indegree = dict.fromkeys(nodes, 0)
    for a, b in forward.values():
        succ[a].append(b)
        indegree[b] += 1
    layer = dict.fromkeys(nodes, 0)
    ready = sorted((n for n in nodes if indegree[n] == 0), key=place.__getitem__)
    while ready:
        n = ready.pop(0)
        for m in succ[n]:
            layer[m] = max(layer[m], layer[n] + 1)
            indegree[m] -= 1
            if indegree[m] == 0:
                ready.append(m)
                ready.sort(key=place.__getitem__)
    last = max(layer.values())
    for n in nodes:
        if graph.nodes[n]["kind"] == "goal":
            layer[n] = last
    return layer


def _crossings(segments: Sequence[tuple[Hashable, Hashable]], row: Mapping[Hashable, float],
               level: Mapping[Hashable, int]) -> int:
    """How many pairs of segments between neighbouring layers cross (0 past
    :data:`MAX_COUNTED` segments: the order of the last sweep stands)."""
    if len(segments) > MAX_COUNTED:
        return 0
    by_layer: dict[int, list[tuple[float, float]]] = {}
    for a, b in segments:
        by_layer.setdefault(level[a], []).append((row[a], row[b]))
    count = 0
    for items in by_layer.values():
        for i, (a1, b1) in enumerate(items):
            for a2, b2 in items[i + 1:]:
                count += (a1 - a2) * (b1 - b2) < 0
    return count


def layered_layout(graph: Any) -> Layout:
    """The layered layout of :func:`drawn_nodes` (module docstring)."""
    nodes = drawn_nodes(graph)
    start = graph.graph.get("initial", nodes[0])
    order, back = _depth_first(graph, nodes, start if start in nodes else nodes[0])
    drawn = set(nodes)
    edges = [(u, v, k) for u, v, k in graph.edges(keys=True) if u in drawn and v in drawn]
    forward = {e: ((e[1], e[0]) if e in back else (e[0], e[1])) for e in edges if e[0] != e[1]}
    layer = _layers(graph, nodes, order, forward)
    n_layers = max(layer.values()) + 1
    place = {n: i for i, n in enumerate(order)}
    slots: list[list[Hashable]] = [[] for _ in range(n_layers)]
    for n in sorted(nodes, key=place.__getitem__):
        slots[layer[n]].append(n)
    level = dict(layer)
    neighbours: dict[Hashable, list[Hashable]] = {n: [] for n in nodes}
    dummies: dict[Edge, list[Hashable]] = {}
    for e, (a, b) in forward.items():
        chain: list[Hashable] = [a]
        for i in range(layer[a] + 1, layer[b]):
            dummy = ("placeholder", e, i)
            slots[i].append(dummy)
            level[dummy] = i
            neighbours[dummy] = []
            chain.append(dummy)
        chain.append(b)
        for x, y in pairwise(chain):
            neighbours[x].append(y)
            neighbours[y].append(x)
        inner = chain[1:-1]
        dummies[e] = inner[::-1] if e in back else inner
    segments = [(x, y) for x in neighbours for y in neighbours[x] if level[y] == level[x] + 1]
    row = {n: float(i) for items in slots for i, n in enumerate(items)}
    best = (_crossings(segments, row, level), [list(items) for items in slots])
    for sweep in range(2 * SWEEPS):
        right = sweep % 2 == 0
        for i in (range(1, n_layers) if right else range(n_layers - 2, -1, -1)):
            near = i - 1 if right else i + 1

            def centre(n: Hashable, near: int = near) -> float:
                ys = [row[m] for m in neighbours[n] if level[m] == near]
                return sum(ys) / len(ys) if ys else row[n]

            slots[i].sort(key=centre)
            for j, n in enumerate(slots[i]):
                row[n] = float(j)
        crossings = _crossings(segments, row, level)
        if crossings < best[0]:
            best = (crossings, [list(items) for items in slots])
    slots = best[1]
    row = {n: float(i) for items in slots for i, n in enumerate(items)}
    n_rows = max(len(items) for items in slots)
    for items in slots:
        shift = (n_rows - len(items)) / 2
        for n in items:
            row[n] += shift
    paths = {e: tuple((level[d], row[d]) for d in dummies.get(e, ())) for e in edges}
    return Layout(layer={n: layer[n] for n in nodes}, row={n: row[n] for n in nodes}, paths=paths,
                  back=frozenset(back), n_layers=n_layers, n_rows=n_rows)
