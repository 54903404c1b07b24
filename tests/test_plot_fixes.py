"""The plot fixes of issue 28 (item 6, why 9), on synthetic run records (no training):

- every cap set gets a marker, a cap set a second time included;
- the legends cover no data (they stand outside the panels);
- a run with no training step is drawn against its iterations, and its schedule says so;
- the specification table's columns pair each iteration with its own step counts, and the last
  column is the run's last iteration at its total steps.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest

from tests.test_plots import fake_run, record

STEP = 4096


def run_records(n: int, *, infeasible_end: bool = False) -> list[dict[str, Any]]:
    """Records 0..n-1 of a run training one subsystem of 4,096 steps per iteration (iteration i ends
    at i * 4,096 steps); with ``infeasible_end`` one more record whose synthesis is infeasible and
    which trains nothing (as a run ends infeasible)."""
    records = []
    for i in range(n):
        r = record(i, min(0.9, 0.1 * i), 0.9)
        r["total_steps"] = STEP * i
        r["steps"] = {"a": STEP * ((i + 1) // 2), "b": STEP * (i // 2)}
        r["measured"]["rate"] = 0.9  # the measured line runs where the legend stood
        r["measured"]["ci99"] = [0.86, 0.94]
        records.append(r)
    if infeasible_end:
        last = copy.deepcopy(records[-1])
        last.update(iteration=n, trained=None, status="infeasible", message="infeasible: ...",
                    synthesis={"status": "infeasible", "spec": None, "route": [], "predicted_at_spec": 0.85})
        records.append(last)
    return records


def test_a_cap_set_a_second_time_gets_its_marker_too() -> None:
    from learning.plots.figures import _pyplot, cap_events, task_success_figure

    records = run_records(6)
    records[2]["caps"] = {"a": {"cap": 0.2, "reason": "plateau"}}
    records[3]["caps"] = {}  # lifted: with it the task was infeasible
    records[4]["caps"] = {"a": {"cap": 0.4, "reason": "plateau"}}  # set again
    records[5]["caps"] = {"a": {"cap": 0.4, "reason": "plateau"}, "b": {"cap": 0.9, "reason": "n_max"}}
    assert cap_events(records, "a") == [(2, 0.2, "plateau"), (4, 0.4, "plateau")]
    assert cap_events(records, "b") == [(5, 0.9, "n_max")]
    fig = task_success_figure(records, 0.9)
    try:
        bottom = fig.axes[1]
        marks = [line for line in bottom.get_lines() if line.get_marker() == "x"]
        points = sorted((float(x), float(y)) for line in marks for x, y in line.get_xydata())
        assert points == [(2 * STEP, 0.2), (4 * STEP, 0.4), (5 * STEP, 0.9)]
    finally:
        _pyplot().close(fig)


def test_the_legends_cover_no_line() -> None:
    from learning.plots.figures import _pyplot, task_success_figure

    fig = task_success_figure(run_records(8), 0.9)
    try:
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        whole = fig.bbox
        for ax in fig.axes:
            legend = ax.get_legend()
            assert legend is not None
            box = legend.get_window_extent(renderer)
            assert not box.overlaps(ax.get_window_extent(renderer))  # beside the panel, not on it
            # and inside the picture, not cut off
            assert whole.x0 - 1 <= box.x0 and box.x1 <= whole.x1 + 1 and box.y0 >= whole.y0 - 1
    finally:
        _pyplot().close(fig)


def no_training_run() -> list[dict[str, Any]]:
    """A reuse task whose lower bounds already meet: the initial evaluation and one iteration that
    synthesizes, trains nothing and ends met, at 0 training steps."""
    records = run_records(2)
    for r in records:
        r["total_steps"] = 0
        r["steps"] = {"a": 0, "b": 0}
    records[1].update(trained=None, status="met")
    return records


def test_a_run_without_training_is_drawn_against_its_iterations_and_says_so(tmp_path: Path) -> None:
    from learning.plots.figures import _pyplot, plot_run, schedule_figure, task_success_figure

    records = no_training_run()
    fig = task_success_figure(records, 0.9)
    try:
        bottom = fig.axes[1]
        assert "iteration" in bottom.get_xlabel() and "no training" in bottom.get_xlabel()
        assert list(bottom.get_xticks()) == [0.0, 1.0]
    finally:
        _pyplot().close(fig)
    schedule = schedule_figure(records)
    try:
        (ax,) = schedule.axes
        texts = [t.get_text() for t in ax.texts]
        assert texts == ["no subsystem was trained: 0 training steps in iterations 0-1 (status met)"]
        assert not ax.patches  # no empty bars
        assert not ax.axison  # no axis from 0 to 1
    finally:
        _pyplot().close(schedule)
    paths = plot_run(fake_run(tmp_path / "run", records), out=tmp_path / "plots")
    assert [p.name for p in paths] == ["task_success.png", "schedule.png", "specifications.png",
                                       "specifications.md"]
    assert "it. 1: 0 steps, nothing trained" in paths[3].read_text(encoding="utf-8")
    # a run that is only its initial evaluation draws too
    assert plot_run(fake_run(tmp_path / "one", records[:1]), out=tmp_path / "one_plots")


@pytest.mark.parametrize("infeasible_end", [False, True])
def test_the_last_column_is_the_runs_last_iteration_at_its_total_steps(infeasible_end: bool) -> None:
    """The issue's run: 13 trainings of 4,096 steps (53,248 in all); ended infeasible, its last
    iteration (14) trained nothing."""
    from learning.plots.figures import _table_rows, column_label, specifications_markdown, table_points
    from verification.rounding import lower_fixed

    records = run_records(14, infeasible_end=infeasible_end)
    last = records[-1]
    assert last["total_steps"] == 53_248
    points = table_points(records)
    assert points[-1] is last
    header, rows, _ = _table_rows(records, points)
    assert header[1] == "it. 1: 0 -> 4,096 steps"
    if infeasible_end:  # the last specification, then the last iteration
        assert [r["iteration"] for r in points] == [1, 13, 14]
        assert header[-2:] == ["it. 13: 49,152 -> 53,248 steps",
                               "it. 14: 53,248 steps, nothing trained, infeasible"]
        est = lower_fixed(records[13]["lower"]["a"], 3)  # the bounds the synthesis started from
        assert [row[-1] for row in rows] == [f"- (est {est})"] * 2
    else:
        assert header[-1] == "it. 13: 49,152 -> 53,248 steps"
    assert column_label(records, records[13]) == "it. 13: 49,152 -> 53,248 steps"
    md = specifications_markdown(records)
    assert md.splitlines()[0].endswith(f"| {header[-1]} |")
    if infeasible_end:
        assert md.rstrip().endswith("route at 53,248 steps (it. 14): none (infeasible)")
    # --at: the last iteration synthesized at or before each count
    assert [r["iteration"] for r in table_points(records, at=[0, 49_152])] == [1, 13]
