"""Disturbance bounds (the gamma functions of Assumption 1) as data Rust can query in its hot loop.

* :class:`ConstantBounds` - ``w`` in a fixed box, whatever the state.
* :class:`GridTable` - one disturbance's lower / upper values on the nodes of a rectilinear grid
  over a few state or input coordinates; a box query returns the min (max) over the nodes of every
  grid cell that meets the box (Theorem 7's grid minimum), answered with sparse tables.
* :class:`GridBounds` - one entry per disturbance: a :class:`GridTable` or a constant pair.

``reachbox.gp`` builds tables from Gaussian processes (with the margins that make the cell-wise
min / max sound between nodes).
"""

from __future__ import annotations

import re
from typing import Sequence, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _core
from .box import as_vector

__all__ = ["ConstantBounds", "GridTable", "LinearCoord", "GridBounds", "Bounds", "as_bounds"]

_COORD = re.compile(r"^([xu])(\d+)$")


class LinearCoord:
    """A table coordinate that is a linear output ``c . x`` of the state, e.g. the position
    ``y = T[0] . z`` of a closed loop written in eigen-coordinates ``z``. Its interval over a box
    (or, in face mode, over a face) is evaluated exactly up to outward rounding.

    ``weights`` is the dense vector ``c`` (zeros are dropped) or a mapping ``{state index: c_j}``.
    """

    def __init__(self, weights: ArrayLike | dict) -> None:
        if isinstance(weights, dict):
            items = sorted(weights.items())
            if not all(isinstance(j, (int, np.integer)) and j >= 0 for j, _ in items):
                raise ValueError("LinearCoord: mapping keys must be state indices >= 0")
            terms = [(int(j), float(c)) for j, c in items]
        else:
            c = np.asarray(weights, dtype=np.float64)
            if c.ndim != 1:
                raise ValueError(f"LinearCoord: weights must be a 1-D vector, got shape {c.shape}")
            terms = [(int(j), float(v)) for j, v in enumerate(c) if v != 0.0]
        terms = [(j, c) for j, c in terms if c != 0.0]
        if not terms:
            raise ValueError("LinearCoord: needs at least one nonzero weight")
        if not all(np.isfinite(c) for _, c in terms):
            raise ValueError("LinearCoord: weights must be finite")
        self.terms: list[tuple[int, float]] = terms

    def __call__(self, x: ArrayLike) -> NDArray[np.float64]:
        """The output at states ``x`` (shape (..., n))."""
        x = np.asarray(x, dtype=np.float64)
        return sum(c * x[..., j] for j, c in self.terms)  # type: ignore[return-value]

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LinearCoord) and other.terms == self.terms

    def __repr__(self) -> str:
        return "LinearCoord({" + ", ".join(f"{j}: {c:g}" for j, c in self.terms) + "})"


def _parse_coord(c: object) -> tuple:
    if isinstance(c, LinearCoord):
        return ("lin", c.terms)
    if isinstance(c, str):
        mt = _COORD.match(c.strip())
        if mt:
            return mt.group(1), int(mt.group(2))
    elif isinstance(c, tuple) and len(c) == 2 and c[0] in ("x", "u") and isinstance(c[1], (int, np.integer)) and c[1] >= 0:
        return str(c[0]), int(c[1])
    raise ValueError(f"coordinate {c!r}: expected 'x<i>' or 'u<i>' (e.g. 'x2', 'u0'), a tuple ('x', 2), "
                     "or an rb.LinearCoord")


def _single_coord(on: object) -> bool:
    return isinstance(on, (str, LinearCoord)) or (isinstance(on, tuple) and len(on) == 2 and on[0] in ("x", "u"))


class ConstantBounds:
    """``lower <= w <= upper`` everywhere (arrays of length p)."""

    def __init__(self, lower: ArrayLike, upper: ArrayLike) -> None:
        lo = as_vector(lower, "lower", finite=False)
        hi = as_vector(upper, "upper", lo.shape[0], finite=False)
        if (lo > hi).any():
            i = int(np.nonzero(lo > hi)[0][0])
            raise ValueError(f"ConstantBounds: lower[{i}] = {lo[i]} > upper[{i}] = {hi[i]}")
        self.lower, self.upper = lo, hi
        self._core = _core.Bounds([("const", float(a), float(b)) for a, b in zip(lo, hi)])

    @property
    def p(self) -> int:
        return int(self.lower.shape[0])

    def __reduce__(self):  # the Rust object is rebuilt from the arrays (pickle, multiprocessing)
        return (ConstantBounds, (self.lower, self.upper))

    def __repr__(self) -> str:
        return f"ConstantBounds(lower={self.lower.tolist()}, upper={self.upper.tolist()})"


class GridTable:
    """Bounds of one disturbance tabulated on a grid.

    Parameters
    ----------
    on:
        The coordinates the table is indexed by, e.g. ``["x2"]`` (altitude z of the quadrotor) or
        ``["x0", "x1"]``; inputs are ``"u<i>"``; :class:`LinearCoord` indexes by an output ``c . x``.
    grid:
        One strictly increasing 1-D array of nodes per coordinate (a single array for 1-D).
    lower, upper:
        Values at the nodes, shape ``(len(grid[0]), ..., len(grid[d-1]))``, ``lower <= upper``.
        The cell-wise min of ``lower`` (max of ``upper``) over a cell's corner nodes must bound
        the disturbance on the whole cell.
    outside:
        Bounds used for any part of a query outside the grid (default: unbounded, so a tube that
        leaves the grid stops with an error instead of silently using wrong bounds).
    """

    def __init__(
        self,
        on: Sequence[object] | str,
        grid: Sequence[ArrayLike] | ArrayLike,
        lower: ArrayLike,
        upper: ArrayLike,
        outside: tuple[float, float] = (-np.inf, np.inf),
    ) -> None:
        coords = [_parse_coord(on)] if _single_coord(on) else [_parse_coord(c) for c in on]  # type: ignore[union-attr]
        one_axis = all(np.ndim(v) == 0 for v in grid)  # type: ignore[union-attr]
        axes_in = [grid] if one_axis else list(grid)  # type: ignore[arg-type]
        if len(axes_in) != len(coords):
            raise ValueError(f"GridTable: {len(coords)} coordinates but {len(axes_in)} grid axes")
        axes = []
        for k, ax in enumerate(axes_in):
            a = as_vector(ax, f"grid[{k}]")
            if a.shape[0] < 2:
                raise ValueError(f"grid[{k}] needs at least 2 nodes")
            if np.any(np.diff(a) <= 0):
                raise ValueError(f"grid[{k}] must be strictly increasing")
            axes.append(a)
        shape = tuple(a.shape[0] for a in axes)
        lo = np.asarray(lower, dtype=np.float64)
        hi = np.asarray(upper, dtype=np.float64)
        for name, t in (("lower", lo), ("upper", hi)):
            if t.shape != shape:
                raise ValueError(f"GridTable: {name} has shape {t.shape}, the grid has {shape}")
            if np.isnan(t).any():
                raise ValueError(f"GridTable: {name} contains NaN")
        if (lo > hi).any():
            idx = np.unravel_index(int(np.argmax(lo > hi)), shape)
            raise ValueError(f"GridTable: lower > upper at node {tuple(int(i) for i in idx)}")
        olo, ohi = float(outside[0]), float(outside[1])
        if not olo <= ohi:
            raise ValueError("GridTable: outside must be (lo, hi) with lo <= hi")
        self.on = coords
        self.grid = axes
        self.lower, self.upper = lo, hi
        self.outside = (olo, ohi)

    def _spec(self) -> tuple:
        return ("table", self.on, self.grid, np.ascontiguousarray(self.lower.ravel()),
                np.ascontiguousarray(self.upper.ravel()), self.outside[0], self.outside[1])

    def __repr__(self) -> str:
        on = ", ".join(f"{k}{i}" if k != "lin" else repr(LinearCoord(dict(i))) for k, i in self.on)
        return f"GridTable(on=[{on}], shape={self.lower.shape})"


class GridBounds:
    """Bounds for all p disturbances: a list with a :class:`GridTable` or a constant ``(lo, hi)``
    pair per disturbance."""

    def __init__(self, components: Sequence[Union[GridTable, tuple[float, float]]]) -> None:
        if isinstance(components, GridTable):
            components = [components]
        specs = []
        for k, c in enumerate(components):
            if isinstance(c, GridTable):
                specs.append(c._spec())
            else:
                try:
                    lo, hi = (float(v) for v in c)  # type: ignore[union-attr]
                except (TypeError, ValueError):
                    raise TypeError(f"GridBounds component {k}: expected a GridTable or a (lo, hi) pair") from None
                if not lo <= hi:
                    raise ValueError(f"GridBounds component {k}: lo {lo} > hi {hi}")
                specs.append(("const", lo, hi))
        self.components = list(components)
        self._core = _core.Bounds(specs)

    @property
    def p(self) -> int:
        return len(self.components)

    def __reduce__(self):  # the Rust object is rebuilt from the components (pickle, multiprocessing)
        return (GridBounds, (self.components,))

    def query(self, lower: ArrayLike, upper: ArrayLike, u_lower: ArrayLike | None = None,
              u_upper: ArrayLike | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Bounds over boxes of states (shape (N, n) or (n,)) and inputs; returns (lo, hi) (N, p)."""
        return _query(self._core, lower, upper, u_lower, u_upper)

    def __repr__(self) -> str:
        return f"GridBounds({self.components!r})"


def _query(core: "_core.Bounds", lower: ArrayLike, upper: ArrayLike, u_lower: ArrayLike | None,
           u_upper: ArrayLike | None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    lo = np.atleast_2d(np.asarray(lower, dtype=np.float64))
    hi = np.atleast_2d(np.asarray(upper, dtype=np.float64))
    if u_lower is None:
        ul = np.zeros((lo.shape[0], 0))
    else:
        ul = np.atleast_2d(np.asarray(u_lower, dtype=np.float64))
    uh = ul if u_upper is None else np.atleast_2d(np.asarray(u_upper, dtype=np.float64))
    ul = np.broadcast_to(ul, (lo.shape[0], ul.shape[1])).copy()
    uh = np.broadcast_to(uh, (lo.shape[0], uh.shape[1])).copy()
    return core.query(np.ascontiguousarray(lo), np.ascontiguousarray(hi), ul, uh)


Bounds = Union[ConstantBounds, GridBounds]


def as_bounds(w: object, p: int, name: str = "w") -> "ConstantBounds | GridBounds":
    """Normalise a disturbance argument: bounds objects pass through, a (lo, hi) pair becomes
    :class:`ConstantBounds`, ``None`` is allowed only when p == 0."""
    if w is None:
        if p:
            raise ValueError(f"{name}: the model has p = {p} disturbances; give bounds (rb.ConstantBounds or rb.GridBounds)")
        b = ConstantBounds(np.zeros(0), np.zeros(0))
    elif isinstance(w, (ConstantBounds, GridBounds)):
        b = w
    elif isinstance(w, (tuple, list)) and len(w) == 2:
        b = ConstantBounds(*w)
    else:
        raise TypeError(f"{name} must be rb.ConstantBounds, rb.GridBounds or a (lower, upper) pair, got {type(w).__name__}")
    if b.p != p:
        raise ValueError(f"{name}: the model has p = {p} disturbances but the bounds have {b.p}")
    return b
