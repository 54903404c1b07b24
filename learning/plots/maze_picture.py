"""A continuous run's maze from above (``maze.png``): what the composed system learned to do.

:func:`plot_maze` reopens a run on the continuous labyrinth (``--env
point-maze[:MAP]``) read-only, runs the composed system of its final
meta-policy :func:`learning.estimation.rollouts.run_composed` a few times from the
model's initial state, and draws (:func:`draw_maze`):

- the map: walls (``#``), lava (``L``) and the map's goal cells (``G``), 1 m
  cells, in the map frame (origin at the top-left corner, x to the right, y
  down: the picture's y axis points down);
- the position part of every condition of the model (a ball over (x, y) as a
  disc, boxes as a rectangle; listed states as crosses), labelled with its
  name; the target in green; a region's velocity constraints are not drawn;
- each subsystem as an arrow from its entry conditions to its exit
  condition (black: on the measured route);
- the initial state (a star) and the trajectories of the ball's centre,
  coloured by outcome: reached the target, failure (lava), horizon (a
  subsystem ran out of steps), other (no subsystem, a cycle, the step limit).

The meta-policy is the one the run measured at its last iteration
(:meth:`learning.icrl.loop.ICRLRun._record`): the certificate's where the last
record has a certificate with a route, else the plan at the last estimates
(:func:`verification.reachability.max_reach_graph`). Reopening is read-only:
unlike :meth:`learning.icrl.loop.ICRLRun.resume` it does not rewrite the log, so a
picture may be drawn while the run goes on.

:func:`draw_maze` needs only matplotlib and numpy; :func:`composed_scene`
imports torch, Stable-Baselines3 and MuJoCo (the ``continuous`` extra), lazily.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hlm.model import Condition

OUTCOME_STYLES: Mapping[str, tuple[str, str, str]] = {
    "goal": ("reached the target", "tab:green", "o"),
    "failure": ("failure (lava)", "tab:red", "X"),
    "horizon": ("horizon (out of steps)", "tab:orange", "s"),
}
"""Per outcome of :func:`learning.estimation.rollouts.run_composed`: its legend, colour and end
marker; any other outcome (``no subsystem``, ``cycle``, ``steps``) is drawn as ``other``."""
OTHER_STYLE = ("other (no subsystem, cycle, step limit)", "tab:gray", "v")


@dataclass(frozen=True)
class PositionShape:
    """The projection of a condition onto the position (x, y), as drawn.

    A region constrains each coordinate at most once, so its position part is a disc (a ball over
    x and y, and perhaps more coordinates) or a box (boxes or balls over x or y alone; the map's
    extent along a coordinate that nothing constrains).

    Attributes:
        discs: (cx, cy, r) of the ball that constrains both x and y, if any.
        box: (x0, y0, x1, y1): the constraints on x or y that are no such disc.
        points: The (x, y) of a condition's listed states (empty for a region).
        bounded: Whether anything constrains the position (else the condition is drawn nowhere).
    """

    discs: tuple[tuple[float, float, float], ...]
    box: tuple[float, float, float, float]
    points: tuple[tuple[float, float], ...] = ()
    bounded: bool = True

    @property
    def center(self) -> tuple[float, float]:
        """Where its label goes below: the first disc's centre, else the box's (or first point's)."""
        if self.points:
            return self.points[0]
        if self.discs:
            return self.discs[0][0], self.discs[0][1]
        x0, y0, x1, y1 = self.box
        return (x0 + x1) / 2.0, (y0 + y1) / 2.0

    @property
    def top(self) -> float:
        """The smallest y it reaches (the top of the picture), where its label sits."""
        if self.points:
            return min(y for _, y in self.points)
        if self.discs:
            return min(cy - r for _, cy, r in self.discs)
        return self.box[1]


def position_shape(condition: Condition, width: float, height: float) -> PositionShape:
    """The position part of a condition (coordinates 0 and 1 of its states are x and y).

    Args:
        condition: A region condition or one of listed (x, y, ...) states.
        width, height: The map's extent, for the coordinates nothing constrains.
    """
    region = condition.region
    if region is None:
        pts = tuple((float(x[0]), float(x[1])) for x in condition.states
                    if isinstance(x, tuple) and len(x) >= 2)
        return PositionShape((), (0.0, 0.0, width, height), pts, bounded=bool(pts))
    lo = [0.0, 0.0]
    hi = [width, height]
    discs: list[tuple[float, float, float]] = []
    bounded = False
    for con in region.constraints:
        coords = tuple(con.coords)
        radius = getattr(con, "radius", None)
        if radius is not None and 0 in coords and 1 in coords:
            centre = con.center  # type: ignore[union-attr]
            discs.append((float(centre[coords.index(0)]), float(centre[coords.index(1)]), float(radius)))
            bounded = True
            continue
        for axis in (0, 1):
            if axis not in coords:
                continue
            k = coords.index(axis)
            if radius is not None:
                c = float(con.center[k])  # type: ignore[union-attr]
                a, b = c - float(radius), c + float(radius)
            else:
                a, b = float(con.low[k]), float(con.high[k])  # type: ignore[union-attr]
            lo[axis], hi[axis] = max(lo[axis], a), min(hi[axis], b)
            bounded = True
    return PositionShape(tuple(discs), (lo[0], lo[1], hi[0], hi[1]), bounded=bounded)


@dataclass(frozen=True)
class MazeScene:
    """Everything :func:`draw_maze` draws.

    Attributes:
        rows: The map (``#`` wall, ``L`` lava, ``G`` goal, anything else floor), the top row first.
        conditions: The model's conditions, by name.
        subsystems: Per subsystem: its name, its entry conditions' names and its exit condition's.
        target: The target condition's name ("" for a ``task:`` model).
        initial: The initial state (x, y, ...).
        route: The subsystems the meta-policy runs from the initial state.
        paths: Per rollout, the states it visited, the initial state first.
        outcomes: Per rollout, how it ended (:func:`learning.estimation.rollouts.run_composed`).
        title: The picture's title.
        task: The formula of a ``task:`` model (its atoms drawn as conditions), or None.
    """

    rows: tuple[str, ...]
    conditions: Mapping[str, Condition]
    subsystems: tuple[tuple[str, tuple[str, ...], str], ...]
    target: str
    initial: tuple[float, ...]
    route: tuple[str, ...]
    paths: tuple[tuple[tuple[float, ...], ...], ...] = field(repr=False)
    outcomes: tuple[str, ...]
    title: str = ""
    task: str | None = None


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _map_image(rows: Sequence[str]) -> Any:
    import numpy as np

    colours = {"#": (0.25, 0.25, 0.28), "L": (0.93, 0.35, 0.12), "G": (0.72, 0.90, 0.72)}
    image = np.ones((len(rows), max(len(r) for r in rows), 3))
    for j, row in enumerate(rows):
        for i, ch in enumerate(row):
            if ch in colours:
                image[j, i] = colours[ch]
    return image


def _arrow_label_at(a: tuple[float, float], b: tuple[float, float], rad: float) -> tuple[float, float]:
    """The middle of matplotlib's ``arc3`` curve from ``a`` to ``b`` on axes with y pointing down."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    return (a[0] + b[0]) / 2.0 - rad / 2.0 * dy, (a[1] + b[1]) / 2.0 + rad / 2.0 * dx


def draw_maze(scene: MazeScene, path: str | Path) -> Path:
    """Draw ``scene`` into a PNG at ``path`` (see the module docstring); returns ``path``."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Patch, Rectangle
    from matplotlib.ticker import MaxNLocator

    plt = _pyplot()
    path = Path(path)
    height, width = len(scene.rows), max(len(r) for r in scene.rows)
    scale = min(1.2, max(0.4, 9.0 / max(width, height)))
    fig, ax = plt.subplots(figsize=(width * scale + 3.6, height * scale + 1.1))
    ax.imshow(_map_image(scene.rows), extent=(0, width, height, 0), interpolation="nearest", zorder=0)
    shapes = {name: position_shape(c, float(width), float(height)) for name, c in scene.conditions.items()}
    # conditions: the position part of their regions, or their listed states
    for name, shape in shapes.items():
        colour = "tab:green" if name == scene.target else "tab:blue"
        if not shape.bounded:
            continue
        if shape.points:
            xs, ys = zip(*shape.points, strict=True)
            ax.plot(xs, ys, "+", color=colour, ms=8, mew=1.5, zorder=2)
        else:
            for cx, cy, r in shape.discs:
                ax.add_patch(Circle((cx, cy), r, facecolor=colour, edgecolor=colour, alpha=0.25, lw=1.5,
                                    zorder=2))
            if not shape.discs:
                x0, y0, x1, y1 = shape.box
                ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor=colour, edgecolor=colour,
                                       alpha=0.25, lw=1.5, zorder=2))
        cx, _ = shape.center
        ax.annotate(name, (cx, shape.top), xytext=(0, 2), textcoords="offset points", ha="center",
                    va="bottom", fontsize=7, color="navy" if name != scene.target else "darkgreen",
                    zorder=6, bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.7})
    # subsystems: an arrow from each entry condition to the exit condition
    for name, entries, exit_name in scene.subsystems:
        if exit_name not in shapes or not shapes[exit_name].bounded:
            continue
        on_route = name in scene.route
        b = shapes[exit_name].center
        for entry in entries:
            if entry not in shapes or not shapes[entry].bounded:
                continue
            a = shapes[entry].center
            if math.dist(a, b) < 1e-9:
                continue
            ax.annotate("", xy=b, xytext=a, zorder=3,
                        arrowprops={"arrowstyle": "-|>", "connectionstyle": "arc3,rad=0.2",
                                    "color": "black" if on_route else "dimgray",
                                    "lw": 1.3 if on_route else 0.7, "alpha": 0.6, "shrinkA": 4,
                                    "shrinkB": 4})
            lx, ly = _arrow_label_at(a, b, 0.2)
            ax.text(lx, ly, name, fontsize=7, ha="center", va="center", zorder=6,
                    color="black" if on_route else "dimgray", style="italic",
                    bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.6})
    # trajectories, coloured by outcome, and where they ended
    counts: dict[tuple[str, str, str], int] = {}
    for states, outcome in zip(scene.paths, scene.outcomes, strict=True):
        style = OUTCOME_STYLES.get(outcome, OTHER_STYLE)
        counts[style] = counts.get(style, 0) + 1
        px = [float(s[0]) for s in states]
        py = [float(s[1]) for s in states]
        ax.plot(px, py, color=style[1], lw=1.0, alpha=0.75, zorder=4)
        ax.plot(px[-1:], py[-1:], style[2], color=style[1], ms=5, zorder=5)
    ax.plot([scene.initial[0]], [scene.initial[1]], "*", color="black", mfc="gold", ms=14, zorder=7)
    ax.set_xlim(0, width)
    ax.set_ylim(height, 0)  # the map frame: y down
    ax.set_aspect("equal")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xticks(range(width + 1), minor=True)
    ax.set_yticks(range(height + 1), minor=True)
    ax.grid(which="minor", color="black", alpha=0.08, lw=0.5)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m, down)")
    handles: list[Any] = [
        Line2D([], [], marker="*", color="black", mfc="gold", ms=12, ls="none", label="initial state"),
        Patch(facecolor="tab:blue", alpha=0.35, label="condition (position part)"),
        Patch(facecolor="tab:green", alpha=0.35, label=f"target ({scene.target})" if scene.task is None
              else f"task {scene.task}"),
        Line2D([], [], color="black", lw=1.3, label="subsystem on the route"),
    ]
    if any(name not in scene.route for name, _, _ in scene.subsystems):
        handles.append(Line2D([], [], color="dimgray", lw=0.7, label="other subsystem"))
    chars = set("".join(scene.rows))
    handles += [Patch(facecolor=c, label=what) for ch, c, what in
                (("#", (0.25, 0.25, 0.28), "wall"), ("L", (0.93, 0.35, 0.12), "lava"),
                 ("G", (0.72, 0.90, 0.72), "goal cell (map)")) if ch in chars]
    for style in (*OUTCOME_STYLES.values(), OTHER_STYLE):
        if style in counts:
            task_done = scene.task is not None and style == OUTCOME_STYLES["goal"]
            what = "satisfied the task" if task_done else style[0]
            handles.append(Line2D([], [], color=style[1], marker=style[2], ms=5,
                                  label=f"{what}: {counts[style]}"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=7, frameon=False)
    if scene.title:
        ax.set_title("\n".join(textwrap.wrap(scene.title, 70)), fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def composed_scene(run: str | Path, n_paths: int = 20, seed: int | None = None) -> MazeScene:
    """Reopen a continuous run (read-only) and run ``n_paths`` composed rollouts of its final meta-policy.

    Args:
        run: The run folder.
        n_paths: Rollouts (all kept).
        seed: Their seed (default: the run's).

    Raises:
        RunError: No readable checkpoint, a run with no record, or a run not on the continuous labyrinth.
        MissingDependencyError: The ``continuous`` extra is not installed.
    """
    from learning.adapters.worlds import POINT_MAZE, ContinuousWorld, get_world
    from learning.estimation.rollouts import run_composed
    from learning.icrl.loop import ICRLRun
    from learning.runs.run_folder import RunError, RunFolder
    from learning.training.train import SB3PPOTrainer

    folder = RunFolder(run)
    saved = folder.load()
    if saved.world.split(":")[0] != POINT_MAZE:
        raise RunError(f"{run}: a run on '{saved.world}', not on the continuous labyrinth ({POINT_MAZE}); "
                       "only continuous runs have a maze picture")
    if not saved.records:
        raise RunError(f"{run}: the checkpoint has no record yet")
    spec = f"{POINT_MAZE}:{folder.file(saved.map)}" if saved.map else saved.world
    world = get_world(spec)
    assert isinstance(world, ContinuousWorld)
    reopened = ICRLRun(folder, world, saved.config)  # the run's HLM and tasks, from its model copy
    policies = {name: SB3PPOTrainer.load_policy(folder.file(p.policy_file), world.observe)
                for name, p in saved.subsystems.items() if p.policy_file}
    last = saved.records[-1]
    cert = last.certificate
    planner = reopened.planner
    meta = (cert.policy if cert is not None and cert.route and cert.policy
            else planner.best(dict(last.estimates)).policy)
    comp = run_composed(world, planner.walk(meta), reopened.subsystems, reopened.model_spec.initial, policies,
                        n_paths,
                        saved.config.seed if seed is None else seed,
                        deterministic=saved.config.deterministic, max_steps=saved.config.composite_max_steps,
                        keep_paths=n_paths)
    model = reopened.model_spec
    reached = sum(1 for o in comp.outcomes if o == "goal")
    task = None if model.task is None else model.task.formula
    title = (f"{model.name} on {saved.world}: {len(comp.paths)} composed rollouts of the final meta-policy "
             f"(iteration {last.iteration}, {last.total_steps:,} training steps, route "
             f"{' -> '.join(comp.route) or 'none'}; {reached} "
             f"{'reached the target' if task is None else 'satisfied the task'})")
    return MazeScene(
        rows=tuple(world.rows), conditions=dict(model.conditions),
        subsystems=tuple((s.name, tuple(s.entry), s.exit) for s in model.subsystems),
        target=model.target or "", initial=tuple(float(v) for v in model.initial),  # type: ignore[union-attr]
        route=comp.route, paths=tuple(tuple(tuple(float(v) for v in s) for s in p) for p in comp.paths),
        outcomes=comp.outcomes, title=title, task=task)


def plot_maze(run: str | Path, path: str | Path, n_paths: int = 20, seed: int | None = None) -> Path:
    """``maze.png`` of a continuous run: :func:`composed_scene` drawn by :func:`draw_maze`; returns
    ``path``."""
    return draw_maze(composed_scene(run, n_paths, seed), path)
