"""A grid of cells over a box, for values memoised per cell (speed only, never accuracy).

The distance speed-ups keep, per cell, facts that hold for every point in it:
a lower bound of the distance to the mesh-only faces, or which closed-form
features can be nearest. Both come from the cell's centre and its
half-diagonal, since a distance changes by at most the distance moved. Cells
are filled on first use, so only the cells that points actually fall in are
ever computed, and a session of frames computes each once.

>>> g = CellGrid(np.zeros(3), np.array([10.0, 10.0, 4.0]), 2.0)
>>> g.dims.tolist(), round(g.half_diagonal_mm, 4)
([5, 5, 2], 1.7321)
>>> flat, inside = g.cells(np.array([[1.0, 1.0, 1.0], [9.5, 0.5, 3.9], [11.0, 0.0, 0.0]]))
>>> flat.tolist(), inside.tolist()
([0, 41, 40], [True, True, False])
>>> g.centres(np.array([0, 40])).tolist()
[[1.0, 1.0, 1.0], [9.0, 1.0, 1.0]]
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MAX_CELLS", "CellGrid"]

MAX_CELLS = 1 << 20
"""Most cells a grid has; a larger box gets coarser cells (weaker bounds, the same answers)."""


class CellGrid:
    """Cubic cells over the box ``lo``..``hi``.

    Parameters
    ----------
    lo, hi : (3,) float, mm
    cell_mm : float, mm
        The side wanted; doubled until the grid has at most ``MAX_CELLS``.

    Attributes
    ----------
    cell_mm : float, mm
    dims : (3,) int
    half_diagonal_mm : float, mm
        The largest distance from a cell's centre to a point of the cell.
    """

    def __init__(self, lo: np.ndarray, hi: np.ndarray, cell_mm: float) -> None:
        self.lo = np.asarray(lo, dtype=float)
        extent = np.maximum(np.asarray(hi, dtype=float) - self.lo, 1e-9)
        cell = float(cell_mm)
        while np.prod(np.ceil(extent / cell)) > MAX_CELLS:
            cell *= 2
        self.cell_mm = cell
        self.dims = np.maximum(np.ceil(extent / cell).astype(np.int64), 1)
        self.size = int(np.prod(self.dims))
        self.half_diagonal_mm = cell * math.sqrt(3) / 2

    def cells(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Each point's cell (flat index) and whether the point lies in the grid at all.

        Parameters
        ----------
        points_mm : (n, 3) float, mm

        Returns
        -------
        flat : (n,) int
            Clipped to the grid for points outside it.
        inside : (n,) bool
        """
        rel = (np.asarray(points_mm, dtype=float) - self.lo) / self.cell_mm
        within = (rel >= 0) & (rel <= self.dims)
        inside = within[:, 0] & within[:, 1] & within[:, 2]  # np.all(axis=1), faster on three columns
        idx = np.clip(np.floor(rel).astype(np.int64), 0, self.dims - 1)
        return np.ravel_multi_index(idx.T, tuple(self.dims)), inside

    def centres(self, flat: np.ndarray) -> np.ndarray:
        """(k, 3) float, mm: the centres of cells ``flat``."""
        return self.lo + (np.column_stack(np.unravel_index(flat, tuple(self.dims))) + 0.5) * self.cell_mm
