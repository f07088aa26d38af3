"""Costs of a tube MPC over the box centres at the move boundaries (thesis eqs. 3.17, 3.18 and
the altitude cost of 3.4.2). A cost is ``value(lo, hi, dlo, dhi) -> (J, dJ)`` with ``lo, hi`` the
boxes at the move boundaries (D + 1, n) and ``dlo, dhi`` their derivatives (D + 1, n, nz) or None.
Costs add (``a + b``) and scale (``2.0 * a``)."""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]

__all__ = ["Cost", "GoalDistance", "CenterSum", "CenterStd", "CallableCost"]


class Cost:
    def value(self, lo: F64, hi: F64, dlo: F64 | None, dhi: F64 | None) -> tuple[float, F64 | None]:
        raise NotImplementedError

    def check(self, n: int) -> None:
        """Raise ValueError if the cost does not fit n states."""

    def _part(self, n: int) -> tuple | None:
        """This cost as the engine's margin program computes it (the same bits), or None."""
        return None

    def __add__(self, other: "Cost") -> "Cost":
        if not isinstance(other, Cost):
            return NotImplemented
        return _Sum([self, other])

    def __rmul__(self, c: float) -> "Cost":
        return _Scaled(float(c), self)


def _dims(dims: Sequence[int] | None, k: int | None, what: str) -> NDArray | None:
    if dims is None:
        return None
    d = np.asarray(dims)
    if d.ndim != 1 or not np.issubdtype(d.dtype, np.integer) or (d < 0).any() or (k is not None and d.shape[0] != k):
        raise ValueError(f"{what}: dims must be state indices >= 0{'' if k is None else f', one per coordinate ({k})'}, got {dims!r}")
    return d


class GoalDistance(Cost):
    """Eq. 3.17: ``sum_d ||C_d - C_goal||`` over the box centres at the move boundaries, on the
    states ``dims`` (default all). The norm is smoothed as ``sqrt(|.|^2 + eps^2)`` (eps = 1e-9, so
    its gradient exists at the goal)."""

    def __init__(self, center: ArrayLike, dims: Sequence[int] | None = None, eps: float = 1e-9) -> None:
        self.center = np.atleast_1d(np.asarray(center, dtype=np.float64))
        if self.center.ndim != 1 or not np.isfinite(self.center).all():
            raise ValueError(f"GoalDistance: center must be a finite 1-D vector, got {center!r}")
        self.dims = _dims(dims, self.center.shape[0], "GoalDistance")
        self.eps = float(eps)

    def check(self, n: int) -> None:
        d = self.dims if self.dims is not None else np.arange(self.center.shape[0])
        if self.dims is None and self.center.shape[0] != n:
            raise ValueError(f"GoalDistance: center has {self.center.shape[0]} entries but n = {n}; give dims")
        if (d >= n).any():
            raise ValueError(f"GoalDistance: dims {d.tolist()} out of range for n = {n}")

    def _part(self, n):
        dims = self.dims if self.dims is not None else np.arange(n)
        return ("goal", [int(i) for i in dims], self.center, self.eps ** 2)

    def value(self, lo, hi, dlo, dhi):
        i = self.dims if self.dims is not None else np.arange(lo.shape[1])
        e = 0.5 * (lo[:, i] + hi[:, i]) - self.center
        r = np.sqrt((e * e).sum(axis=1) + self.eps ** 2)
        J = float(r.sum())
        if dlo is None:
            return J, None
        dC = 0.5 * (dlo[:, i] + dhi[:, i])  # (D + 1, k, nz)
        return J, np.einsum("dk,dkz->z", e / r[:, None], dC)


class CenterSum(Cost):
    """``weight * sum_d C_d[dim]``: e.g. ``CenterSum(2, -1.0)`` maximises the altitude of the box
    centres (3.4.2's exploration cost)."""

    def __init__(self, dim: int, weight: float = 1.0) -> None:
        if not isinstance(dim, (int, np.integer)) or dim < 0:
            raise ValueError(f"CenterSum: dim must be a state index >= 0, got {dim!r}")
        self.dim, self.weight = int(dim), float(weight)

    def check(self, n: int) -> None:
        if self.dim >= n:
            raise ValueError(f"CenterSum: dim {self.dim} out of range for n = {n}")

    def _part(self, n):
        return ("center", self.dim, self.weight)

    def value(self, lo, hi, dlo, dhi):
        J = self.weight * float(0.5 * (lo[:, self.dim] + hi[:, self.dim]).sum())
        if dlo is None:
            return J, None
        return J, self.weight * 0.5 * (dlo[:, self.dim] + dhi[:, self.dim]).sum(axis=0)


def _stack(values: list) -> tuple[F64, F64]:
    """Per-point (std, gradient) pairs as arrays (k,), (k, d)."""
    return (np.array([float(v[0]) for v in values]),
            np.array([np.asarray(v[1], dtype=np.float64) for v in values]))


class CenterStd(Cost):
    """Eq. 3.18's exploration cost ``-sum_d (alpha s(C_d) - ||C_d - C_goal|| e^{-alpha s(C_d)})``
    with ``s(C) = std(C[dims])``: ``std`` a callable returning the standard deviation and its
    gradient at points (k,), or a :class:`reachbox.GaussianProcess` (its posterior std, every
    box centre in one solve)."""

    def __init__(self, std: Any, dims: Sequence[int], goal: ArrayLike, alpha: float = 5.0) -> None:
        from ..gp import GaussianProcess

        if isinstance(std, GaussianProcess):
            self._batched = lambda C, gradients: std.std_gradients(C, gradients=gradients)
        elif callable(std):
            self._batched = lambda C, gradients: _stack([std(c) for c in C])
        else:
            raise TypeError("CenterStd: std must be a GaussianProcess or a callable point -> (std, gradient)")
        self.std, self.alpha = std, float(alpha)
        self.goal = np.atleast_1d(np.asarray(goal, dtype=np.float64))
        self.dims = _dims(dims, self.goal.shape[0], "CenterStd")

    def check(self, n: int) -> None:
        if (self.dims >= n).any():
            raise ValueError(f"CenterStd: dims {self.dims.tolist()} out of range for n = {n}")

    def value(self, lo, hi, dlo, dhi):
        i, a = self.dims, self.alpha
        C = 0.5 * (lo[:, i] + hi[:, i])
        s, ds = self._batched(C, dlo is not None)
        e = C - self.goal
        r = np.sqrt(np.einsum("dk,dk->d", e, e) + 1e-18)
        x = np.exp(-a * s)
        J = -float((a * s - r * x).sum())
        if dlo is None:
            return J, None
        dJ_dC = -(a * ds - (e / r[:, None]) * x[:, None] + (r * a * x)[:, None] * ds)
        return J, np.einsum("dk,dkz->z", dJ_dC, 0.5 * (dlo[:, i] + dhi[:, i]))


class CallableCost(Cost):
    """A user cost ``fun(lo, hi) -> (J, dJ_dlo, dJ_dhi)`` over the move-boundary boxes (D + 1, n),
    with its gradient (arrays shaped like ``lo``)."""

    def __init__(self, fun: Callable[[F64, F64], tuple[float, F64, F64]]) -> None:
        if not callable(fun):
            raise TypeError("CallableCost: fun must be callable")
        self.fun = fun

    def value(self, lo, hi, dlo, dhi):
        J, gl, gh = self.fun(lo, hi)
        gl, gh = np.asarray(gl, dtype=np.float64), np.asarray(gh, dtype=np.float64)
        if gl.shape != lo.shape or gh.shape != hi.shape:
            raise ValueError(f"CallableCost: gradients must have shape {lo.shape}, got {gl.shape} and {gh.shape}")
        if dlo is None:
            return float(J), None
        return float(J), np.einsum("dk,dkz->z", gl, dlo) + np.einsum("dk,dkz->z", gh, dhi)


class _Sum(Cost):
    def __init__(self, parts: list[Cost]) -> None:
        self.parts = [q for p in parts for q in (p.parts if isinstance(p, _Sum) else [p])]

    def check(self, n: int) -> None:
        for p in self.parts:
            p.check(n)

    def value(self, lo, hi, dlo, dhi):
        vals = [p.value(lo, hi, dlo, dhi) for p in self.parts]
        J = sum(v[0] for v in vals)
        return J, None if dlo is None else sum(v[1] for v in vals)


class _Scaled(Cost):
    def __init__(self, c: float, cost: Cost) -> None:
        self.c, self.cost = c, cost

    def check(self, n: int) -> None:
        self.cost.check(n)

    def value(self, lo, hi, dlo, dhi):
        J, g = self.cost.value(lo, hi, dlo, dhi)
        return self.c * J, None if g is None else self.c * g
