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

from typing import Sequence, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _core
from .box import as_vector

__all__ = ["ConstantBounds", "GridTable", "LinearCoord", "GridBounds", "Bounds", "as_bounds"]

class LinearCoord:
    """A table coordinate that is a linear output ``c . x`` of the state, e.g. the position
    ``y = T[0] . z`` of a closed loop written in eigen-coordinates ``z``. Its interval over a box
    (or, in face mode, over a face) is evaluated exactly up to outward rounding.

    ``weights`` is the dense vector ``c`` (zeros are dropped) or a mapping ``{state index: c_j}``.
    """

    def __init__(self, weights: ArrayLike | dict) -> None:
        # the input forms are parsed here; the engine checks the terms (at least one, finite)
        if isinstance(weights, dict):
            items = sorted(weights.items())
            if not all(isinstance(j, (int, np.integer)) and j >= 0 for j, _ in items):
                raise ValueError("LinearCoord: mapping keys must be state indices >= 0")
            terms = [(int(j), float(c)) for j, c in items]
        else:
            c = np.asarray(weights, dtype=np.float64)
            if c.ndim != 1:
                raise ValueError(f"LinearCoord: weights must be a 1-D vector, got shape {c.shape}")
            terms = [(int(j), float(v)) for j, v in enumerate(c)]
        self.terms: list[tuple[int, float]] = [(j, c) for j, c in terms if c != 0.0]
        self._coord = _core.Coord.linear(self.terms)

    def __reduce__(self):  # the engine's coordinate is rebuilt from the terms (pickle)
        return (LinearCoord, (dict(self.terms),))

    def __call__(self, x: ArrayLike) -> NDArray[np.float64]:
        """The output at states ``x`` (shape (..., n))."""
        x = np.asarray(x, dtype=np.float64)
        return sum(c * x[..., j] for j, c in self.terms)  # type: ignore[return-value]

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LinearCoord) and other.terms == self.terms

    def __repr__(self) -> str:
        return "LinearCoord({" + ", ".join(f"{j}: {c:g}" for j, c in self.terms) + "})"


def _coord(c: object) -> "_core.Coord":
    """A table coordinate for the engine: an rb.LinearCoord, a name ``"x2"`` / ``"u0"``, or a
    tuple ``("x", 2)`` (the engine parses the name and reports a bad one)."""
    if isinstance(c, LinearCoord):
        return c._coord
    if isinstance(c, tuple) and len(c) == 2 and isinstance(c[0], str) and isinstance(c[1], (int, np.integer)):
        c = f"{c[0]}{int(c[1])}"
    if not isinstance(c, str):
        c = repr(c)
    return _core.Coord.parse(c)


def _single_coord(on: object) -> bool:
    return isinstance(on, (str, LinearCoord)) or (isinstance(on, tuple) and len(on) == 2 and on[0] in ("x", "u"))


class ConstantBounds:
    """``lower <= w <= upper`` everywhere (arrays of length p)."""

    def __init__(self, lower: ArrayLike, upper: ArrayLike) -> None:
        lo = as_vector(lower, "lower", finite=False)
        hi = as_vector(upper, "upper", lo.shape[0], finite=False)
        self.lower, self.upper = lo, hi
        self._core = _core.Bounds([(float(a), float(b)) for a, b in zip(lo, hi)])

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
    slopes:
        Optional ``{name: (dlower, dupper)}``: the derivatives of the node values with respect to
        a named parameter (arrays shaped like the values), e.g. ``{"beta_hi": (0, std)}`` for an
        upper table ``mean + beta_hi * std``. Tube sensitivities (``reach(..., sensitivity=True)``)
        then include ``d / d name`` (the slope at the node where a query's end is attained).
    """

    def __init__(
        self,
        on: Sequence[object] | str,
        grid: Sequence[ArrayLike] | ArrayLike,
        lower: ArrayLike,
        upper: ArrayLike,
        outside: tuple[float, float] = (-np.inf, np.inf),
        slopes: dict[str, tuple[ArrayLike, ArrayLike]] | None = None,
    ) -> None:
        # the argument forms are read here; the engine checks the grid and the values
        self.on = [on] if _single_coord(on) else list(on)  # type: ignore[arg-type]
        one_axis = (isinstance(grid, np.ndarray) and grid.ndim == 1) or all(np.ndim(v) == 0 for v in grid)  # type: ignore[union-attr]
        self.grid = [np.ascontiguousarray(ax, dtype=np.float64) for ax in ([grid] if one_axis else grid)]  # type: ignore[union-attr]
        self.lower = np.ascontiguousarray(lower, dtype=np.float64)
        self.upper = np.ascontiguousarray(upper, dtype=np.float64)
        self.outside = (float(outside[0]), float(outside[1]))
        if slopes is not None and not isinstance(slopes, dict):
            raise TypeError(f"GridTable: slopes must be a dict {{name: (dlower, dupper)}}, got {type(slopes).__name__}")
        self.slopes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for name, pair in (slopes or {}).items():
            if not isinstance(name, str) or not name.isidentifier():
                raise ValueError(f"GridTable: slope names must be identifiers, got {name!r}")
            try:
                a, b = pair
            except (TypeError, ValueError):
                raise TypeError(f"GridTable: slopes[{name!r}] must be a pair (dlower, dupper)") from None
            try:
                shaped = [np.ascontiguousarray(np.broadcast_to(np.asarray(v, dtype=np.float64), self.lower.shape))
                          for v in (a, b)]
            except ValueError:
                raise ValueError(f"GridTable: slopes[{name!r}] must broadcast to the values' shape {self.lower.shape}, "
                                 f"got {np.shape(a)} and {np.shape(b)}") from None
            self.slopes[name] = (shaped[0], shaped[1])
        self._table = _core.Table([_coord(c) for c in self.on], self.grid, self.lower, self.upper, self.outside,
                                  [(k, a, b) for k, (a, b) in self.slopes.items()])

    def __reduce__(self):  # the engine's table is rebuilt from the arrays (pickle, multiprocessing)
        return (GridTable, (self.on, self.grid, self.lower, self.upper, self.outside, self.slopes or None))

    def __repr__(self) -> str:
        on = ", ".join(c if isinstance(c, str) else repr(c) for c in self.on)
        return f"GridTable(on=[{on}], shape={self.lower.shape})"


class GridBounds:
    """Bounds for all p disturbances: a list with a :class:`GridTable` or a constant ``(lo, hi)``
    pair per disturbance."""

    def __init__(self, components: Sequence[Union[GridTable, tuple[float, float]]]) -> None:
        if isinstance(components, GridTable):
            components = [components]
        self.components = list(components)
        self._core = _core.Bounds([c._table if isinstance(c, GridTable) else c for c in self.components])

    @property
    def p(self) -> int:
        return len(self.components)

    @property
    def param_names(self) -> tuple[str, ...]:
        """The tables' slope parameters (see :class:`GridTable`), by first appearance."""
        return tuple(self._core.param_names)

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
