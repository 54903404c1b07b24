"""hlm.graph, hlm.layout and hlm.draw: the HLM as a networkx graph and its pictures; ``--draw``.

The graph is held to the HLM for every bundled model (nodes, one edge per (state, available
subsystem) pair to succ(c), the file's figures); the route flags to the checked route; the
specification attributes to the synthesis'. The DOT text is read back (by a small reader here:
pydot is not a dependency) and compared with the graph; the SVG must be XML, the PNG a PNG.
"""

from __future__ import annotations

import importlib.util
import json
import re
import xml.etree.ElementTree as ET
from itertools import pairwise
from pathlib import Path
from typing import Any

import pytest
import yaml

from hlm.build import HighLevelModel, build_hlm
from hlm.draw import edge_text, to_dot, write_drawing
from hlm.errors import ParameterError, RouteError
from hlm.graph import Figures, route_edges, to_networkx
from hlm.io import load_model
from hlm.labelled import LabelledHLM, build_labelled_hlm
from hlm.layout import drawn_nodes, layered_layout
from hlm_cli.check import main
from tests.conftest import MODELS
from verification.reachability import max_reach_graph
from verification.synthesis import synthesize

HAS_SPOT = importlib.util.find_spec("spot") is not None
requires_spot = pytest.mark.skipif(not HAS_SPOT, reason="needs Spot: pip install 'hlm-toolkit[ltl]'")
PNG = b"\x89PNG\r\n\x1a\n"
LAB = str(MODELS / "labyrinth.yaml")
CHOICE = str(MODELS / "labyrinth_tasks" / "choice.yaml")


def _bundled() -> list[Any]:
    """Every bundled model file (libraries, which have no ``version:``, left out)."""
    out = []
    for path in sorted([*MODELS.glob("*.yaml"), *MODELS.glob("labyrinth_tasks/*.yaml"),
                        *MODELS.glob("transfer/*.yaml")]):
        if "version" not in yaml.safe_load(path.read_text(encoding="utf-8")):
            continue
        task = "task:" in path.read_text(encoding="utf-8")
        marks = [requires_spot] if task else []
        out.append(pytest.param(path, marks=marks, id=str(path.relative_to(MODELS))))
    return out


def _hlm(path: Path | str) -> HighLevelModel | LabelledHLM:
    model = load_model(str(path))
    return build_labelled_hlm(model) if model.task is not None else build_hlm(model)


@pytest.mark.parametrize("path", _bundled())
def test_the_graph_is_the_hlm(path: Path) -> None:
    hlm = _hlm(path)
    g = to_networkx(hlm)
    assert sorted(g.nodes) == list(range(hlm.n_states))
    for s in hlm.states:
        node = g.nodes[s.index]
        assert node["kind"] == s.kind
        assert node["available"] == tuple(hlm.subsystems[c] for c in s.available)
        assert node["initial"] == (s.index == hlm.initial)
        assert node["atoms"] == (tuple(sorted(s.labels)) if isinstance(hlm, LabelledHLM) else ())
        assert node["label"]
    pairs = [(s.index, hlm.succ[c], hlm.subsystems[c]) for s in hlm.states for c in s.available]
    assert g.number_of_edges() == len(pairs) == hlm.choice_state.size
    assert sorted(g.edges(keys=True), key=str) == sorted(pairs, key=str)
    model = hlm.model
    for u, v, k, d in g.edges(keys=True, data=True):
        sub = model.subsystem(k)
        assert d["name"] == k and v == hlm.succ[hlm.index[k]] and hlm.index[k] in hlm.states[u].available
        assert d["estimate"] == (None if sub.estimate is None else float(sub.estimate))
        assert d["cap"] == sub.max_success_prob
        assert d["spec"] is None and d["on_route"] is False and d["route_step"] is None
    # failure is implicit: only subsystems whose exit set lies in no entry set lead to it
    into_fail = {k for _, v, k in g.edges(keys=True) if v == hlm.fail}
    assert into_fail == {hlm.subsystems[c] for c, s in enumerate(hlm.succ) if s == hlm.fail}
    assert (hlm.fail in drawn_nodes(g)) == bool(into_fail)


@pytest.mark.parametrize("name", ["labyrinth", "labyrinth_lava", "two_rooms_cycle", "shared_entry",
                                  "labyrinth_rollouts"])
def test_the_route_flags_are_the_optimal_meta_policys_route(name: str) -> None:
    hlm = build_hlm(load_model(str(MODELS / f"{name}.yaml")))
    assert isinstance(hlm, HighLevelModel)
    result = max_reach_graph(hlm, hlm.written_estimates())
    g = to_networkx(hlm, route=result.route)
    on = sorted(((d["route_step"], u, k) for u, _, k, d in g.edges(keys=True, data=True) if d["on_route"]),
                key=lambda x: x[0])
    assert [k for _, _, k in on] == list(result.route)
    s = hlm.initial
    for step, u, k in on:  # each step starts where the one before ended
        assert u == s and step >= 1
        s = hlm.succ[hlm.index[k]]
    assert g.graph["route"] == result.route


def test_the_labyrinths_route_and_specification() -> None:
    hlm = build_hlm(load_model(LAB))
    syn = synthesize(hlm, 0.96)
    assert syn.spec is not None
    p = syn.problem
    g = to_networkx(hlm, Figures.of_bounds(hlm.subsystems, p.lower, p.upper, p.capped, p.estimated),
                    synthesis=syn)
    for _, _, k, d in g.edges(keys=True, data=True):
        c = hlm.index[k]
        assert d["spec"] == float(syn.spec[c])
        assert d["lower"] == float(p.lower[c]) and d["upper"] == float(p.upper[c])
        assert d["on_route"] == (k in syn.route)
    assert syn.route == ("c1", "c3", "c8", "c10", "c11")
    # the specification raises the route above its estimates; the label says so, rounded up
    c1 = g.edges[0, hlm.succ[hlm.index["c1"]], "c1"]
    assert c1["spec"] > c1["estimate"] == 0.99
    assert edge_text(c1) == f"c1\n0.99 \u2192 {-(-c1['spec'] * 1000 // 1) / 1000:.3f}"
    assert edge_text(g.edges[0, hlm.succ[hlm.index["c0"]], "c0"]) == "c0\n0.95"


def test_the_labyrinths_layout_has_no_crossings_and_the_goal_last() -> None:
    hlm = build_hlm(load_model(LAB))
    g = to_networkx(hlm, route=max_reach_graph(hlm, hlm.written_estimates()).route)
    layout = layered_layout(g)
    assert layout.layer[hlm.initial] == 0 and layout.layer[hlm.goal] == layout.n_layers - 1 == 5
    assert layout.n_rows == 3
    segments = []
    for u, v, k in g.edges(keys=True):
        points = [(layout.layer[u], layout.row[u]), *layout.paths[(u, v, k)],
                  (layout.layer[v], layout.row[v])]
        segments += list(pairwise(points))
    crossing = [(a, b) for i, a in enumerate(segments) for b in segments[i + 1:]
                if a[0][0] == b[0][0] and (a[0][1] - b[0][1]) * (a[1][1] - b[1][1]) < 0]
    assert crossing == []
    assert layered_layout(g) == layout  # deterministic


def test_a_route_that_leaves_the_hlm_is_refused() -> None:
    hlm = build_hlm(load_model(LAB))
    with pytest.raises(RouteError, match=re.escape("route step 2: 'c4' cannot start in HLM state")):
        route_edges(hlm, ["c1", "c4"])
    with pytest.raises(RouteError, match=re.escape("route step 1: unknown subsystem 'c99'")):
        to_networkx(hlm, route=["c99"])
    with pytest.raises(ParameterError, match=re.escape("estimates: unknown subsystem 'c13'; did you mean")):
        to_networkx(hlm, Figures(estimates={"c13": 0.5}))
    with pytest.raises(ParameterError,
                       match=re.escape("caps: 'c1': expected a probability in [0, 1], found 2.0")):
        to_networkx(hlm, Figures(caps={"c1": 2.0}))


def _read_dot(text: str) -> tuple[dict[str, dict[str, str]], list[tuple[str, str, dict[str, str]]]]:
    """Nodes and edges of :func:`hlm.draw.to_dot`'s text: ``N [a="x", ...];`` and ``N -> M [...];``."""
    attr = re.compile(r'(\w+)="((?:[^"\\]|\\.)*)"')
    nodes: dict[str, dict[str, str]] = {}
    edges = []
    assert text.startswith("digraph ") and text.rstrip().endswith("}")
    for line in text.splitlines():
        m = re.fullmatch(r"  (\d+) -> (\d+) \[(.*)\];", line)
        if m:
            edges.append((m[1], m[2], dict(attr.findall(m[3]))))
            continue
        m = re.fullmatch(r"  (\d+) \[(.*)\];", line)
        if m:
            nodes[m[1]] = dict(attr.findall(m[2]))
    return nodes, edges


@pytest.mark.parametrize("model", [LAB, str(MODELS / "keydoor.yaml"), str(MODELS / "two_rooms_cycle.yaml")])
def test_the_dot_text_holds_the_graph(model: str) -> None:
    hlm = _hlm(model)
    estimates = {n: 0.5 for n in hlm.subsystems}
    g = to_networkx(hlm, Figures(estimates=estimates))
    nodes, edges = _read_dot(to_dot(g, title='a "title"'))
    assert set(nodes) == {str(n) for n in drawn_nodes(g)}
    for n, d in nodes.items():
        node = g.nodes[int(n)]
        assert d["kind"] == node["kind"] and d["label"] == node["label"].replace("\n", "\\n")
    assert sorted((u, v, d["key"]) for u, v, d in edges) == sorted(
        (str(u), str(v), k) for u, v, k in g.edges(keys=True))
    assert all(float(d["estimate"]) == 0.5 and d["on_route"] == "false" for _, _, d in edges)


def test_hlm_check_draws_dot_svg_and_png(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dot, svg, png = tmp_path / "lab.dot", tmp_path / "lab.svg", tmp_path / "lab.png"
    assert main([LAB, "--threshold", "0.95", "--draw", str(dot)]) == 0
    assert f"wrote {dot}" in capsys.readouterr().out
    nodes, edges = _read_dot(dot.read_text(encoding="utf-8"))
    route = [d["key"] for _, _, d in sorted((e for e in edges if e[2]["on_route"] == "true"),
                                            key=lambda e: int(e[2]["route_step"]))]
    assert route == ["c1", "c3", "c8", "c10", "c11"]
    assert len(edges) == 12 and len(nodes) == 12  # fail is drawn: c7 ends in it
    assert main([LAB, "--threshold", "0.96", "--synthesize", "--json", "--draw", str(svg)]) == 0
    assert json.loads(capsys.readouterr().out)["synthesis"]  # --json output stays one JSON object
    root = ET.parse(svg).getroot()
    assert root.tag.endswith("svg") and svg.stat().st_size > 1000
    assert "\u2192" in svg.read_text(encoding="utf-8") or "0.99" in svg.read_text(encoding="utf-8")
    assert main([LAB, "--draw", str(png)]) == 0
    assert png.read_bytes()[:8] == PNG and png.stat().st_size > 10_000


def test_hlm_check_refuses_a_suffix_it_cannot_draw(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    assert main([LAB, "--draw", str(tmp_path / "lab.pdf")]) == 2
    err = capsys.readouterr().err
    assert "argument --draw: expected a file ending in .dot, .svg or .png, found" in err
    assert not (tmp_path / "lab.pdf").exists()
    assert main([LAB, "--draw", str(tmp_path / "no" / "such" / "dir.dot")]) == 2
    assert "--draw: cannot write" in capsys.readouterr().err


def test_a_drawing_to_another_suffix_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=re.escape("expected a file ending in .dot, .svg, .png")):
        write_drawing(to_networkx(build_hlm(load_model(LAB))), tmp_path / "x.jpg")


@requires_spot
def test_hlm_check_draws_a_task_models_labelled_hlm(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    dot = tmp_path / "choice.dot"
    assert main([CHOICE, "--json", "--draw", str(dot)]) == 0
    doc = json.loads(capsys.readouterr().out)
    nodes, edges = _read_dot(dot.read_text(encoding="utf-8"))
    route = [d["key"] for _, _, d in sorted((e for e in edges if e[2]["on_route"] == "true"),
                                            key=lambda e: int(e[2]["route_step"]))]
    assert route == doc["check"]["route"] and route
    atoms = {d["label"].split("\\n")[0]: d.get("atoms") for d in nodes.values()}
    assert any(d["label"] == "goal\\n\u22a8 goal" for d in nodes.values())  # the atom on its own line
    assert atoms["goal"] == "goal" and atoms["lava_exit_door"] == "lava_exit_door" and "fail" not in atoms
    png = tmp_path / "choice.png"
    assert main([CHOICE, "--synthesize", "--draw", str(png)]) == 0
    assert png.read_bytes()[:8] == PNG


TWO = """\
version: 1
name: two
initial: s
target: goal
conditions:
  s: [s]
  m: [m]
  goal: [goal]
subsystems:
  a: {entry: s, exit: m, horizon: 10}
  b: {entry: m, exit: goal, horizon: 10}
"""


def test_hlm_train_plot_draws_the_final_hlm(tmp_path: Path) -> None:
    from learning.plots.figures import final_hlm_graph, plot_run
    from tests.test_plots import SAMPLED_RUN, fake_run

    run = fake_run(tmp_path / "run", SAMPLED_RUN)
    assert "hlm.png" not in [p.name for p in plot_run(run, out=tmp_path / "no_model")]
    (run / "model.yaml").write_text(TWO, encoding="utf-8")
    paths = plot_run(run, out=tmp_path / "plots")
    assert paths[-1].name == "hlm.png" and paths[-1].read_bytes()[:8] == PNG
    last = SAMPLED_RUN[-1]
    g, title = final_hlm_graph(run, SAMPLED_RUN)
    assert "iteration 3" in title and "a \u2192 b" in title
    for _, _, k, d in g.edges(keys=True, data=True):
        assert d["estimate"] == last["estimates"][k] and d["spec"] == last["synthesis"]["spec"][k]
        assert d["on_route"] and d["route_step"] == last["route"].index(k) + 1
