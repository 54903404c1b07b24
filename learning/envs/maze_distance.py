"""Path distance through a maze map: how far the ball's centre must roll to a point, around walls and lava.

The paper's continuous reward is minus the distance to the exit (``docs/labyrinth.md``,
"Continuous version"); measured in a straight line, that distance points through walls and
across lava wherever the exit is not in sight, and a subsystem whose way bends (the labyrinth's
c3, c4, c5) is pulled into the wall or the lava before it. :class:`PathDistance` measures the
length of the shortest way instead, on a grid of ``resolution`` metres laid over the map:

- a grid point is free when it lies in a floor or goal cell and outside every closed lava square;
- neighbouring free points are joined along rows, columns and diagonals (a diagonal only where
  both points beside it are free, so no way cuts a wall's corner), at their Euclidean length;
- the target joins the free points of the grid square around it at their straight-line lengths;
- the distance at a position is the smallest (grid distance of a free corner of its grid square)
  + (straight line to that corner), over the square's four corners; in the target's own square,
  the straight line to the target if that is shorter (so the distance there is 0).

Eight directions overestimate a free straight line by at most 1 / cos(22.5 deg) - 1, about 8.2%;
in the open the distance is never below the Euclidean one. Positions from which no free corner
reaches the target (inside a wall, in a closed-off part of the map) get ``inf``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from hlm.errors import ParameterError


class PathDistance:
    """Shortest-way distances to one target over one map (module docstring).

    Args:
        rows: The map, ``#`` walls, ``.`` floor, ``L`` lava, ``G`` goal, 1 m cells, in the map
            frame (origin at the top-left corner, y down).
        target: (x, y) in metres; it must lie on the floor, outside lava.
        resolution: Grid spacing in metres; 1 m must be a whole number of steps.

    Raises:
        ParameterError: A target off the floor or in lava, or a bad resolution.
    """

    def __init__(self, rows: Sequence[str], target: Sequence[float], resolution: float = 0.1) -> None:
        per_cell = round(1.0 / resolution) if resolution > 0 else 0
        if per_cell < 1 or abs(per_cell * resolution - 1.0) > 1e-9:
            raise ParameterError(f"resolution must divide 1 m into whole steps, found {resolution!r}")
        self.h = 1.0 / per_cell
        width, height = len(rows[0]), len(rows)
        self.nx, self.ny = width * per_cell, height * per_cell
        # grid point (i, j) sits at ((i + 0.5) h, (j + 0.5) h): never on a cell's edge
        cells = np.array([[c in ".G" for c in row] for row in rows], dtype=bool)  # [y, x]; lava not free
        free = np.repeat(np.repeat(cells.T, per_cell, axis=0), per_cell, axis=1)  # [i, j]
        self.free = free
        tx, ty = float(target[0]), float(target[1])
        if not (math.isfinite(tx) and math.isfinite(ty)):
            raise ParameterError(f"the target must be finite, found {tuple(target)!r}")
        corners = self._corners(np.array([tx]), np.array([ty]))
        sources = [(int(i), int(j)) for i, j in zip(*corners, strict=True) if self._is_free(i, j)]
        if not sources:
            raise ParameterError(f"the target ({tx:g}, {ty:g}) is not on the floor outside lava")
        self.target = (tx, ty)
        self._target_square = (math.floor(tx / self.h - 0.5), math.floor(ty / self.h - 0.5))
        self.grid = self._solve(sources)

    def _corners(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices (4, n) of the grid square's corners around each position (may be off the grid)."""
        gx, gy = x / self.h - 0.5, y / self.h - 0.5
        i0, j0 = np.floor(gx).astype(np.intp), np.floor(gy).astype(np.intp)
        return (np.stack([i0, i0 + 1, i0, i0 + 1]).ravel(), np.stack([j0, j0, j0 + 1, j0 + 1]).ravel())

    def _is_free(self, i: int, j: int) -> bool:
        return 0 <= i < self.nx and 0 <= j < self.ny and bool(self.free[i, j])

    def _point(self, i: np.ndarray | int, j: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        return (np.asarray(i) + 0.5) * self.h, (np.asarray(j) + 0.5) * self.h

    def _solve(self, sources: list[tuple[int, int]]) -> np.ndarray:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        n = self.nx * self.ny
        index = np.arange(n).reshape(self.nx, self.ny)
        grid_i, grid_j = np.meshgrid(np.arange(self.nx), np.arange(self.ny), indexing="ij")
        free = self.free
        rows_, cols_, lengths = [], [], []
        for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
            valid = (grid_i + di < self.nx) & (grid_j + dj >= 0) & (grid_j + dj < self.ny)
            ai, aj = grid_i[valid], grid_j[valid]
            bi, bj = ai + di, aj + dj
            ok = free[ai, aj] & free[bi, bj]
            if di and dj:  # a diagonal needs both points beside it
                ok &= free[bi, aj] & free[ai, bj]
            rows_.append(index[ai[ok], aj[ok]])
            cols_.append(index[bi[ok], bj[ok]])
            lengths.append(np.full(int(ok.sum()), math.hypot(di, dj) * self.h))
        src = n  # one extra node: the target itself
        si = np.array([i for i, _ in sources])
        sj = np.array([j for _, j in sources])
        px, py = self._point(si, sj)
        rows_.append(np.full(si.size, src))
        cols_.append(index[si, sj])
        lengths.append(np.hypot(px - self.target[0], py - self.target[1]))
        r, c, w = np.concatenate(rows_), np.concatenate(cols_), np.concatenate(lengths)
        graph = coo_matrix((w, (r, c)), shape=(n + 1, n + 1)).tocsr()
        dist = dijkstra(graph, directed=False, indices=src)
        return np.asarray(dist[:n].reshape(self.nx, self.ny))

    def __call__(self, positions: Sequence[float] | np.ndarray) -> np.ndarray:
        """The distance at each (x, y) (an (n, 2) array, or one (2,) position: a 0-d array)."""
        p = np.asarray(positions, dtype=np.float64)
        flat = p.reshape(-1, 2)
        x, y = flat[:, 0], flat[:, 1]
        ci, cj = self._corners(x, y)
        inside = (ci >= 0) & (ci < self.nx) & (cj >= 0) & (cj < self.ny)
        d = np.full(ci.shape, np.inf)
        gi, gj = np.where(inside, ci, 0), np.where(inside, cj, 0)
        px, py = self._point(gi, gj)
        xx, yy = np.tile(x, 4), np.tile(y, 4)
        d[inside] = (self.grid[gi, gj] + np.hypot(px - xx, py - yy))[inside]
        out = d.reshape(4, -1).min(axis=0)
        ti, tj = self._target_square
        near = (np.floor(x / self.h - 0.5) == ti) & (np.floor(y / self.h - 0.5) == tj)
        out[near] = np.minimum(out[near], np.hypot(x[near] - self.target[0], y[near] - self.target[1]))
        result: np.ndarray = out.reshape(p.shape[:-1])
        return result

    def at(self, x: float, y: float) -> float:
        """:meth:`__call__` for one position, in plain floats (a reward per step calls it)."""
        h = self.h
        gx, gy = x / h - 0.5, y / h - 0.5
        if not (math.isfinite(gx) and math.isfinite(gy)):
            return math.inf
        i0, j0 = math.floor(gx), math.floor(gy)
        best = math.inf
        for i in (i0, i0 + 1):
            for j in (j0, j0 + 1):
                if 0 <= i < self.nx and 0 <= j < self.ny:
                    g = float(self.grid[i, j])
                    if g < best:
                        best = min(best, g + math.hypot((i + 0.5) * h - x, (j + 0.5) * h - y))
        if (i0, j0) == self._target_square:
            best = min(best, math.hypot(x - self.target[0], y - self.target[1]))
        return best
