"""Hyperrectangles ``[lower, upper]`` and the southeast-order helpers of the thesis."""

from __future__ import annotations

from typing import Iterator

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Box", "as_vector"]


def as_vector(v: ArrayLike, name: str, n: int | None = None, *, finite: bool = True) -> NDArray[np.float64]:
    """A validated 1-D float64 array (raises TypeError / ValueError naming ``name``)."""
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise TypeError(f"{name} must be an array of numbers: {e}") from None
    if a.ndim == 0:
        a = a.reshape(1)
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {a.shape}")
    if n is not None and a.shape[0] != n:
        raise ValueError(f"{name} must have {n} entries, got {a.shape[0]}")
    if np.isnan(a).any():
        raise ValueError(f"{name} contains NaN")
    if finite and not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    return a


class Box:
    """The hyperrectangle ``[lower, upper] = {x : lower <= x <= upper}`` (componentwise).

    Endpoints may be infinite (for safe regions), never NaN, and ``lower <= upper``.
    """

    __slots__ = ("_lower", "_upper")

    def __init__(self, lower: ArrayLike, upper: ArrayLike) -> None:
        lo = as_vector(lower, "lower", finite=False)
        hi = as_vector(upper, "upper", lo.shape[0], finite=False)
        # (comparisons: np.isposinf / isneginf cost several times more, boxes are made in loops)
        if (lo > hi).any():
            i = int(np.nonzero(lo > hi)[0][0])
            raise ValueError(f"Box: lower[{i}] = {lo[i]} is above upper[{i}] = {hi[i]}")
        if (lo == np.inf).any() or (hi == -np.inf).any():
            raise ValueError("Box: a lower end of +inf or an upper end of -inf contains no point")
        lo.setflags(write=False)
        hi.setflags(write=False)
        self._lower = lo
        self._upper = hi

    @classmethod
    def from_center(cls, center: ArrayLike, half_width: ArrayLike) -> "Box":
        c = as_vector(center, "center")
        r = as_vector(half_width, "half_width", c.shape[0])
        if (r < 0).any():
            raise ValueError("half_width must be >= 0")
        return cls(c - r, c + r)

    @property
    def lower(self) -> NDArray[np.float64]:
        return self._lower

    @property
    def upper(self) -> NDArray[np.float64]:
        return self._upper

    @property
    def n(self) -> int:
        return int(self._lower.shape[0])

    @property
    def center(self) -> NDArray[np.float64]:
        return 0.5 * (self._lower + self._upper)

    @property
    def width(self) -> NDArray[np.float64]:
        return self._upper - self._lower

    def volume(self) -> float:
        return float(np.prod(self.width))

    def contains(self, points: ArrayLike, tol: float = 0.0) -> NDArray[np.bool_] | bool:
        """Whether points (shape (..., n)) lie in the box, with an absolute tolerance ``tol``."""
        x = np.asarray(points, dtype=np.float64)
        if x.shape[-1:] != (self.n,):
            raise ValueError(f"points must have last axis {self.n}, got shape {x.shape}")
        r = np.all((x >= self._lower - tol) & (x <= self._upper + tol), axis=-1)
        return bool(r) if r.ndim == 0 else r

    def contains_box(self, other: "Box") -> bool:
        """``other`` inside ``self``: eq. 2.1, ``(self.lower, self.upper) <=_SE (other.lower, other.upper)``."""
        self._check(other)
        return bool(np.all(self._lower <= other._lower) and np.all(other._upper <= self._upper))

    def intersects(self, other: "Box") -> bool:
        """Non-empty intersection (Observation 1, eq. 3.15)."""
        self._check(other)
        return bool(np.all(self._lower <= other._upper) and np.all(other._lower <= self._upper))

    def intersection(self, other: "Box") -> "Box | None":
        self._check(other)
        lo = np.maximum(self._lower, other._lower)
        hi = np.minimum(self._upper, other._upper)
        return Box(lo, hi) if np.all(lo <= hi) else None

    def hull(self, other: "Box") -> "Box":
        self._check(other)
        return Box(np.minimum(self._lower, other._lower), np.maximum(self._upper, other._upper))

    def partition(self, k: int | ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Uniform partition into ``prod(k)`` sub-boxes; returns (lower, upper) of shape (K, n)."""
        ks = np.broadcast_to(np.asarray(k, dtype=int), (self.n,))
        if (ks < 1).any():
            raise ValueError("partition counts must be >= 1")
        edges = [np.linspace(self._lower[i], self._upper[i], ks[i] + 1) for i in range(self.n)]
        idx = np.stack(np.meshgrid(*[np.arange(c) for c in ks], indexing="ij"), -1).reshape(-1, self.n)
        lo = np.stack([edges[i][idx[:, i]] for i in range(self.n)], -1)
        hi = np.stack([edges[i][idx[:, i] + 1] for i in range(self.n)], -1)
        return lo, hi

    def sample(self, count: int, rng: np.random.Generator | int | None = None, corners: bool = False) -> NDArray[np.float64]:
        """``count`` uniform points (shape (count, n)); with ``corners`` the 2^n vertices come first."""
        g = np.random.default_rng(rng)
        if not np.isfinite(self._lower).all() or not np.isfinite(self._upper).all():
            raise ValueError("cannot sample an unbounded box")
        pts = g.uniform(self._lower, self._upper, size=(count, self.n))
        if corners:
            v = self.vertices()[:count]
            pts[: len(v)] = v
        return pts

    def vertices(self) -> NDArray[np.float64]:
        bits = (np.arange(2**self.n)[:, None] >> np.arange(self.n)) & 1
        return np.where(bits == 1, self._upper, self._lower)

    def _check(self, other: "Box") -> None:
        if not isinstance(other, Box):
            raise TypeError(f"expected a Box, got {type(other).__name__}")
        if other.n != self.n:
            raise ValueError(f"boxes of different dimension ({self.n} and {other.n})")

    def __iter__(self) -> Iterator[NDArray[np.float64]]:
        yield self._lower
        yield self._upper

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Box) and np.array_equal(self._lower, other._lower) and np.array_equal(self._upper, other._upper)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        lo = np.array2string(self._lower, precision=6, separator=", ")
        hi = np.array2string(self._upper, precision=6, separator=", ")
        return f"Box(lower={lo}, upper={hi})"
