"""Figures of an ICRL run, drawn from its ``log.jsonl`` (:func:`learning.runs.run_folder.read_log`).

:func:`plot_run` writes these PNGs into the run folder:

- ``task_success.png``: the HLM's predicted task success and the measured
  success of the composed system (with its 99% Clopper-Pearson interval)
  against total training steps, the threshold, and below them each
  subsystem's estimate (the paper's Figure 3); each time a cap is set it is
  marked (a cap set again after a lift too); the legends stand beside the
  panels, where they cover no line; a run that trained no step is drawn
  against its iterations;
- ``schedule.png``: which subsystem trained when (the training schedule), or,
  for a run that trained no step, a line that says so;
- ``specifications.png``: the synthesized subtask specifications p_c at
  chosen points, with the estimates and the route (the paper's Table 1); the
  same table is also written as ``specifications.md``. A column is an
  iteration, headed by its step counts at its start (when its specification
  was synthesized, from the lower bounds then) and at its end; by default the
  last column is the run's last iteration, ending at its total steps. The
  estimate rounds down, p_c up, and a p_c equal to its estimate prints as it
  (:mod:`verification.rounding`);
- ``hlm.png``, for a run folder with its copy of the model file: the final HLM
  (:mod:`hlm.draw`), its edges labelled with the last record's estimates, caps and synthesized
  specification, the route of its measured meta-policy in bold;
- ``maze.png``, for a continuous run only (``--env point-maze[:MAP]``): the
  maze from above with the conditions' regions and composed rollouts of the
  final meta-policy (:mod:`learning.plots.maze_picture`).

The task-success figure draws, besides the measurement, the HLM certificate's
value per iteration, labelled by its kind (``exact``; ``rollouts``, certified
only at the circled looks; ``sampled``, a bound on the success averaged over
entry states drawn from regions), and the end-to-end certificate's lower bound
on the composed system where the records have one.

Only the maze picture imports torch, Stable-Baselines3 or Gymnasium (lazily);
importing this module imports not even matplotlib.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from learning.runs.run_folder import RunFolder, read_log
from verification.rounding import beside_fixed, lower_fixed, upper_fixed

_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink",
           "tab:gray", "tab:olive", "tab:cyan", "navy", "darkgoldenrod")


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _names(records: Sequence[dict[str, Any]]) -> list[str]:
    return list(records[0]["estimates"])


def _stairs(xs: Sequence[float], ys: Sequence[float], tail: float) -> tuple[list[float], list[float]]:
    """A step function's points with the last value carried ``tail`` further right, so that the
    last iteration's value shows as a step of its own and not only as a rise at the right edge."""
    return [*xs, xs[-1] + tail], [*ys, ys[-1]]


_KIND_LABELS = {
    "exact": "HLM certificate (exact values)",
    "rollouts": "HLM lower bound from rollouts (certified at looks, o)",
    "sampled": "HLM lower bound on success averaged over\nsampled entry states (certified at looks, o)",
}
"""The legend of the HLM certificate's line, by its kind (:data:`learning.runs.records.CertificateKind`)."""


def certificate_label(records: Sequence[dict[str, Any]]) -> str:
    """The legend of the HLM certificate's line: by the kinds of the records' certificates (a
    ``sampled`` one, whose bounds are averages over entry states, names that first)."""
    kinds = {r["certificate"].get("kind") for r in records if r.get("certificate")}
    for kind in ("sampled", "rollouts", "exact"):
        if kind in kinds:
            return _KIND_LABELS[kind]
    return "certified lower bound"  # records of before the kinds


def _axis(records: Sequence[dict[str, Any]]) -> tuple[list[float], str, float]:
    """The x values of the records, the axis label and the tail of the last step: total training
    steps, or the iterations for a run that trained no step (every step count 0)."""
    steps = [float(r["total_steps"]) for r in records]
    if steps[-1] > steps[0]:
        return steps, "total training steps", max(1.0, 0.04 * (steps[-1] - steps[0]))
    return ([float(r["iteration"]) for r in records],
            f"iteration (no training: {int(steps[-1]):,} training steps in all)", 1.0)


def cap_events(records: Sequence[dict[str, Any]], name: str) -> list[tuple[int, float, str]]:
    """Each time a cap of ``name`` is set: ``(record index, cap, reason)`` at every record whose cap
    of ``name`` is new or differs from the previous record's (set again after a lift, or moved)."""
    out = []
    before = None
    for i, r in enumerate(records):
        cap = (r.get("caps") or {}).get(name)
        if cap is not None and cap != before:
            out.append((i, float(cap["cap"]), str(cap["reason"])))
        before = cap
    return out


def task_success_figure(records: Sequence[dict[str, Any]], threshold: float | None = None) -> Any:
    """The figure of :func:`plot_task_success` (a matplotlib Figure; the caller closes it).

    The legends stand to the right of the panels, where they cover no line; every cap set is
    marked (x), a cap set again after a lift included; a run that trained no step is drawn
    against its iterations.
    """
    plt = _pyplot()
    xs_of, xlabel, tail = _axis(records)
    at = {id(r): x for r, x in zip(records, xs_of, strict=True)}
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(12, 7.5), sharex=True,
                                      gridspec_kw={"height_ratios": [1.2, 1]})
    measured = [r["measured"]["rate"] for r in records]
    lo = [r["measured"]["ci99"][0] for r in records]
    hi = [r["measured"]["ci99"][1] for r in records]
    xs, lo_s = _stairs(xs_of, lo, tail)
    top.fill_between(xs, lo_s, _stairs(xs_of, hi, tail)[1], step="post", color="tab:orange", alpha=0.2,
                     label="measured, 99% interval")
    top.step(*_stairs(xs_of, measured, tail), where="post", color="tab:orange", lw=1.5,
             label="measured (composed system)")
    top.plot(xs_of, measured, "o", color="tab:orange", ms=3)
    top.step(*_stairs(xs_of, [r["predicted"] for r in records], tail), where="post", color="tab:blue",
             lw=2, label="predicted (HLM)")
    certs = [(at[id(r)], r["certificate"]["value"]) for r in records if r.get("certificate")]
    if certs:  # with rollouts, a bound between looks guides the synthesis and certifies nothing
        cx, cy = zip(*certs, strict=True)
        top.step(*_stairs(cx, cy, tail), where="post", color="tab:green", ls="--",
                 label=certificate_label(records))
        looks = [(at[id(r)], r["certificate"]["value"]) for r in records
                 if r.get("certificate") and r["certificate"].get("look")]
        if looks:
            top.plot(*zip(*looks, strict=True), "o", color="tab:green", mfc="none", ms=7)
    e2e = [(at[id(r)], r["end_to_end"]) for r in records if r.get("end_to_end")]
    if e2e:
        ex = [x for x, _ in e2e]
        ey = [e["value"] for _, e in e2e]
        confidence = e2e[-1][1]["confidence"]
        top.step(*_stairs(ex, ey, tail), where="post", color="tab:purple", ls="-.", lw=1.5,
                 label=f"end-to-end lower bound (composed system,\nconfidence {confidence:g}; filled: meets)")
        top.plot(ex, ey, "D", color="tab:purple", mfc="none", ms=4)
        met = [(x, e["value"]) for x, e in e2e if e.get("holds")]
        if met:
            top.plot(*zip(*met, strict=True), "D", color="tab:purple", ms=5)
    if threshold is not None:
        top.axhline(threshold, color="black", ls=":", lw=1, label=f"threshold {threshold:g}")
    routes = [r["synthesis"]["route"] if r.get("synthesis") else None for r in records]
    for prev, route, before in zip(records[:-1], routes[1:], routes[:-1], strict=True):
        if route and before and route != before:  # synthesized before the training of that iteration
            top.axvline(at[id(prev)], color="gray", lw=0.8)
            top.annotate("route " + "-".join(route), (at[id(prev)], 0.02),
                         rotation=90, fontsize=7, color="gray", va="bottom", ha="right")
    top.set_ylim(-0.02, 1.02)
    top.set_ylabel("task success probability")
    top.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8)
    top.grid(alpha=0.3)
    for i, name in enumerate(_names(records)):
        est = [r["estimates"][name] for r in records]
        if max(est) <= 0 and not any(r["steps"][name] for r in records):
            continue
        color = _COLORS[i % len(_COLORS)]
        bottom.step(*_stairs(xs_of, est, tail), where="post", color=color, label=name)
        events = cap_events(records, name)
        if events:
            bottom.plot([xs_of[k] for k, _, _ in events], [cap for _, cap, _ in events], ls="none",
                        marker="x", color=color, ms=8, mew=2)
    bottom.set_ylim(-0.02, 1.02)
    bottom.set_xlabel(xlabel)
    bottom.set_ylabel("subsystem estimate  (x: cap set)")
    if bottom.get_legend_handles_labels()[0]:
        bottom.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=7,
                      ncol=1 + len(bottom.get_lines()) // 14)
    bottom.grid(alpha=0.3)
    if xlabel != "total training steps":
        bottom.set_xticks(xs_of)
    fig.tight_layout()
    return fig


def plot_task_success(records: Sequence[dict[str, Any]], path: Path, threshold: float | None = None) -> Path:
    """Predicted and measured task success, and each subsystem's estimate, against total steps.

    The top panel also draws the HLM certificate's value per iteration (labelled by its kind: a
    ``sampled`` certificate bounds the success averaged over entry states drawn from regions, and
    with rollouts a value between looks only guides the synthesis; looks are circled) and, where
    the records have one, the end-to-end certificate's lower bound on the composed system's
    success from the initial state (filled where it meets the threshold). See
    :func:`task_success_figure`.
    """
    fig = task_success_figure(records, threshold)
    fig.savefig(path, dpi=120)
    _pyplot().close(fig)
    return path


def schedule_figure(records: Sequence[dict[str, Any]]) -> Any:
    """The figure of :func:`plot_schedule` (a matplotlib Figure; the caller closes it). A run that
    trained no step gets a line that says so instead of an empty axis."""
    plt = _pyplot()
    names = _names(records)
    last = records[-1]
    if not last["total_steps"]:
        fig, ax = plt.subplots(figsize=(9, 1.6))
        ax.axis("off")
        span = f"iterations 0-{last['iteration']}" if last["iteration"] else "iteration 0"
        ax.text(0.5, 0.5, f"no subsystem was trained: 0 training steps in {span} (status {last['status']})",
                ha="center", va="center", fontsize=10)
        ax.set_title("training schedule")
        fig.tight_layout()
        return fig
    fig, ax = plt.subplots(figsize=(9, 0.35 * len(names) + 1.5))
    for r, prev in zip(records[1:], records[:-1], strict=True):
        name = r.get("trained")
        if not name:
            continue
        i = names.index(name)
        ax.barh(i, r["total_steps"] - prev["total_steps"], left=prev["total_steps"], height=0.6,
                color=_COLORS[i % len(_COLORS)], edgecolor="black", lw=0.3)
    for i, name in enumerate(names):
        label = f"{last['steps'][name]:,}"
        cap = last.get("caps", {}).get(name)
        if cap is not None:
            label += f" (capped {upper_fixed(cap['cap'], 3)}, {cap['reason']})"
        ax.annotate(label, (last["total_steps"], i), xytext=(4, 0), textcoords="offset points",
                    fontsize=7, va="center")
    ax.set_yticks(range(len(names)), names)
    ax.invert_yaxis()
    ax.set_xlim(0, last["total_steps"] * 1.35)
    ax.set_xlabel("total training steps")
    ax.set_title("training schedule (steps per subsystem at the right; caps rounded up)")
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    return fig


def plot_schedule(records: Sequence[dict[str, Any]], path: Path) -> Path:
    """The training schedule: one row per subsystem, a bar for each of its training iterations."""
    fig = schedule_figure(records)
    fig.savefig(path, dpi=120)
    _pyplot().close(fig)
    return path


def _synthesized_at(records: Sequence[dict[str, Any]], r: dict[str, Any]) -> int:
    """Total steps when ``r``'s specification was synthesized (before that iteration's training)."""
    i = records.index(r)
    return int(records[i - 1]["total_steps"]) if i else 0


def column_label(records: Sequence[dict[str, Any]], r: dict[str, Any]) -> str:
    """A table column's heading: the iteration and the total steps at its start (when its
    specification was synthesized) and at its end, e.g. ``it. 13: 49,152 -> 53,248 steps``; an
    iteration that trained nothing has one count, and an infeasible synthesis says so."""
    start, end = _synthesized_at(records, r), int(r["total_steps"])
    label = f"it. {r['iteration']}: " + (f"{start:,} -> {end:,} steps" if end != start
                                         else f"{end:,} steps, nothing trained")
    if not r["synthesis"].get("spec"):
        label += f", {r['synthesis'].get('status', 'no specification')}"
    return label


def table_points(records: Sequence[dict[str, Any]], at: Sequence[int] | None = None) -> list[dict[str, Any]]:
    """The records to tabulate: the last one synthesized at or before each of ``at`` (total steps); by
    default the first iteration with a specification, every iteration whose synthesized route
    changed, and the run's last iteration (its synthesis infeasible or not), so that the last
    column ends at the run's total steps."""
    synthesized = [r for r in records if r.get("synthesis")]
    with_spec = [r for r in synthesized if r["synthesis"].get("spec")]
    if not with_spec:
        return []
    if at is None:
        out = [with_spec[0]]
        for r in with_spec[1:]:
            if r["synthesis"]["route"] != out[-1]["synthesis"]["route"]:
                out.append(r)
        for last in (with_spec[-1], synthesized[-1]):  # the last specification, the last iteration
            if all(r is not last for r in out):
                out.append(last)
        return out
    chosen = []
    for steps in at:
        before = [r for r in synthesized if _synthesized_at(records, r) <= steps]
        r = before[-1] if before else with_spec[0]
        if r not in chosen:
            chosen.append(r)
    return chosen


TABLE_NOTE = ("each column: the specification synthesized at the iteration's start from the lower "
              "bounds then (est); est rounded down, p_c rounded up, p_c equal to its est printed as est")
"""How the specification table's figures round (:mod:`verification.rounding`)."""


def _table_rows(records: Sequence[dict[str, Any]], points: Sequence[dict[str, Any]]
                ) -> tuple[list[str], list[list[str]], list[list[bool]]]:
    names = _names(records)
    header = ["subsystem"] + [column_label(records, r) for r in points]
    rows, bold = [], []
    for name in names:
        row, b = [name], [False]
        for r in points:
            spec = (r["synthesis"].get("spec") or {}).get(name)
            used = spec is not None and name in r["synthesis"]["route"]
            # the estimate the synthesis started from: the previous record's lower bound
            prev = records[records.index(r) - 1] if records.index(r) > 0 else r
            cap = " cap" if name in prev.get("caps", {}) else ""
            lower = prev["lower"][name]
            est = lower_fixed(lower, 3)
            required = "-" if spec is None else beside_fixed(spec, "up", lower, "down", 3)
            row.append(f"{required} (est {est}{cap})")
            b.append(used)
        rows.append(row)
        bold.append(b)
    return header, rows, bold


def plot_specifications(records: Sequence[dict[str, Any]], path: Path, at: Sequence[int] | None = None
                        ) -> Path:
    """The synthesized specifications p_c at chosen points (bold: on the route), as Table 1."""
    plt = _pyplot()
    points = table_points(records, at)
    fig, ax = plt.subplots(figsize=(2.2 + 3.0 * max(1, len(points)), 0.32 * len(_names(records)) + 1.8))
    ax.axis("off")
    if not points:
        ax.text(0.5, 0.5, "no specification was synthesized", ha="center", va="center")
    else:
        header, rows, bold = _table_rows(records, points)
        header = [h.replace(": ", "\n", 1) for h in header]  # iteration above its step counts
        table = ax.table(cellText=rows, colLabels=header, loc="center", cellLoc="center")
        table.auto_set_font_size(False)
        table.set_fontsize(8)
        table.scale(1, 1.3)
        for (i, j), cell in table.get_celld().items():
            if i == 0:
                cell.set_height(2 * cell.get_height())
                cell.set_text_props(weight="bold")
                cell.set_facecolor("#dddddd")
            elif bold[i - 1][j]:
                cell.set_text_props(weight="bold")
                cell.set_facecolor("#e8f0ff")
        ax.set_title("subtask specifications p_c (bold: on the synthesized route; est: lower bound used)",
                     fontsize=9)
        fig.text(0.5, 0.02, TABLE_NOTE, ha="center", va="bottom", fontsize=7, wrap=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _route_text(r: dict[str, Any]) -> str:
    """The route of a record's synthesis; for one without a specification, why (and, where the
    synthesis gives one, the best route under the caps)."""
    syn = r["synthesis"]
    route = " -> ".join(syn.get("route") or ())
    if syn.get("spec"):
        return route
    status = syn.get("status", "no specification")
    return f"none ({status}; the best under the caps: {route})" if route else f"none ({status})"


def specifications_markdown(records: Sequence[dict[str, Any]], at: Sequence[int] | None = None) -> str:
    """The table of :func:`plot_specifications` as Markdown (route entries in bold)."""
    points = table_points(records, at)
    if not points:
        return "no specification was synthesized\n"
    header, rows, bold = _table_rows(records, points)
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row, b in zip(rows, bold, strict=True):
        lines.append("| " + " | ".join(f"**{c}**" if x else c for c, x in zip(row, b, strict=True)) + " |")
    routes = [f"route at {_synthesized_at(records, r):,} steps (it. {r['iteration']}): " + _route_text(r)
              for r in points]
    return "\n".join(lines) + "\n\n" + TABLE_NOTE + "\n\n" + "\n".join(routes) + "\n"


@dataclass(frozen=True)
class _RecordedSpec:
    """A record's synthesis as :func:`hlm.graph.to_networkx` reads it."""

    spec: np.ndarray | None
    route: tuple[str, ...]


def final_hlm_graph(run: str | Path, records: Sequence[dict[str, Any]]) -> tuple[Any, str]:
    """The run's final HLM as a graph (:func:`hlm.graph.to_networkx`) and a title: the HLM of its
    copy of the model file, with the last record's estimates, caps and synthesized specification
    on the edges and the route of its measured meta-policy.

    Raises:
        HLMError: The model file does not load, or the records do not fit it.
    """
    from hlm.build import build_hlm
    from hlm.graph import Figures, to_networkx
    from hlm.io import load_model
    from hlm.labelled import build_labelled_hlm

    last = records[-1]
    model = load_model(str(RunFolder(run).model_file))
    hlm = build_labelled_hlm(model) if model.task is not None else build_hlm(model)
    caps = {n: float(c["cap"]) for n, c in (last.get("caps") or {}).items()}
    figures = Figures(estimates=last["estimates"], caps=caps)
    syn = last.get("synthesis") or {}
    spec = syn.get("spec")
    synthesis = None
    if spec and all(n in spec for n in hlm.subsystems):
        synthesis = _RecordedSpec(np.array([float(spec[n]) for n in hlm.subsystems]), tuple(syn["route"]))
    route = tuple(last["route"])
    graph = to_networkx(hlm, figures, synthesis=synthesis, route=route)
    shown = " \u2192 ".join(route) or "none"
    title = (f"{model.name}: the final HLM (iteration {last['iteration']}, {int(last['total_steps']):,} "
             f"training steps); route {shown}, predicted {float(last['predicted']):.4g}")
    return graph, title


def plot_hlm(run: str | Path, records: Sequence[dict[str, Any]], path: Path) -> Path:
    """``hlm.png``: the picture (:mod:`hlm.draw`) of :func:`final_hlm_graph`."""
    from hlm.draw import write_drawing

    graph, title = final_hlm_graph(run, records)
    return write_drawing(graph, path, title)


def plot_run(run: str | Path, out: str | Path | None = None, at: Sequence[int] | None = None,
             trajectories: int = 20, seed: int | None = None) -> list[Path]:
    """Write a run's figures (and ``specifications.md``); returns the paths written.

    A continuous run (``--env point-maze[:MAP]``) also gets ``maze.png``
    (:func:`learning.plots.maze_picture.plot_maze`): the maze from above with ``trajectories``
    composed rollouts of its final meta-policy (0: no picture), which reopens the run's policies
    and so needs the ``continuous`` extra; the other figures read only the log.

    Raises:
        RunError: The folder has no log (or, for the maze picture, no readable checkpoint).
    """
    import json

    records = read_log(run)
    folder = Path(out) if out is not None else Path(run)
    folder.mkdir(parents=True, exist_ok=True)
    threshold = None
    world = None
    state = Path(run) / "state.json"
    if state.exists():
        saved = json.loads(state.read_text(encoding="utf-8"))
        threshold = saved["config"]["threshold"]
        world = saved.get("world")
    paths = [plot_task_success(records, folder / "task_success.png", threshold),
             plot_schedule(records, folder / "schedule.png"),
             plot_specifications(records, folder / "specifications.png", at)]
    md = folder / "specifications.md"
    md.write_text(specifications_markdown(records, at), encoding="utf-8")
    paths.append(md)
    if RunFolder(run).model_file.exists():
        paths.append(plot_hlm(run, records, folder / "hlm.png"))
    if trajectories > 0 and isinstance(world, str) and world.split(":")[0] == "point-maze":
        from learning.plots.maze_picture import plot_maze  # torch, SB3 and MuJoCo: only for this picture

        paths.append(plot_maze(run, folder / "maze.png", n_paths=trajectories, seed=seed))
    return paths
