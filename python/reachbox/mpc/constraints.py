"""Constraints of a tube MPC over the tube's boxes (thesis eq. 3.8).

Each constraint maps the tube's box ends ``lo, hi`` (K + 1, n) to margins that must be ``>= 0``
(:class:`Avoid`: ``> 0``, an obstacle is closed). The exact margins are mins and maxes of
box-face distances, which are not smooth; for the solver each constraint also has a smooth
version that is a *lower bound* of the exact margin (log-sum-exp with temperature ``tau``):
``smax_tau(a) = tau log sum exp(a / tau) - tau log(len(a)) <= max(a)`` and
``smin_tau(a) = -tau log sum exp(-a / tau) <= min(a)``. A point the solver finds feasible for the
smooth margins is therefore feasible for the exact ones, and feasibility is always decided with the
exact margins on a fresh tube (``TubeMPC`` re-verifies every plan).

Boxes checked: every sample box and, between samples, the hull of two consecutive boxes (the thesis
checks "a large number of time instances between the sampling times"; the hull covers every
trajectory that stays within the two boxes' hull over the step, which the RK4 tube's sampling at the
integration step resolves; a proof for the whole step is the validated-integration mode's job).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .. import _core

F64 = NDArray[np.float64]

__all__ = ["Constraint", "Avoid", "AvoidAll", "FinalIn", "FinalInAny", "StayIn", "smooth_max", "smooth_min"]


def smooth_max(a: F64, tau: float, axis: int = -1) -> tuple[F64, F64]:
    """Lower bound of ``max(a, axis)`` by log-sum-exp and its weights (the gradient)."""
    k = a.shape[axis]
    top = np.max(a, axis=axis, keepdims=True)
    e = np.exp((a - top) / tau)
    s = e.sum(axis=axis, keepdims=True)
    val = top + tau * np.log(s) - tau * np.log(k)
    return np.squeeze(val, axis), e / s


def smooth_min(a: F64, tau: float, axis: int = -1) -> tuple[F64, F64]:
    """Lower bound of ``min(a, axis)`` by log-sum-exp and its weights (the gradient)."""
    v, wts = smooth_max(-a, tau, axis)
    k = a.shape[axis]
    return -v - tau * np.log(k), wts


def _box_pair(lower: ArrayLike, upper: ArrayLike, dims: Sequence[int] | None, what: str) -> tuple[F64, F64, F64 | None]:
    lo = np.atleast_1d(np.asarray(lower, dtype=np.float64))
    hi = np.atleast_1d(np.asarray(upper, dtype=np.float64))
    if lo.ndim != 1 or lo.shape != hi.shape:
        raise ValueError(f"{what}: lower and upper must be 1-D of one length, got shapes {lo.shape} and {hi.shape}")
    if np.isnan(lo).any() or np.isnan(hi).any():
        raise ValueError(f"{what}: lower / upper contain NaN")
    bad = np.nonzero(lo > hi)[0]
    if bad.size:
        i = int(bad[0])
        raise ValueError(f"{what}: lower[{i}] = {lo[i]} is above upper[{i}] = {hi[i]} (an inverted box)")
    if dims is None:
        d = None
    else:
        d = np.asarray(dims)
        if d.ndim != 1 or d.shape[0] != lo.shape[0] or not np.issubdtype(d.dtype, np.integer):
            raise ValueError(f"{what}: dims must list one integer state index per box coordinate ({lo.shape[0]}), got {dims!r}")
        if len(set(d.tolist())) != d.shape[0] or (d < 0).any():
            raise ValueError(f"{what}: dims must be distinct state indices >= 0, got {dims!r}")
    return lo, hi, d


@dataclass
class Margins:
    """Margins ``g`` (c,) of a constraint and, with derivatives of the box ends, ``G`` (c, nz)."""
    g: F64
    G: F64 | None


class Constraint:
    """A constraint on the tube's boxes: ``margins(lo, hi, dlo, dhi, tau)`` (tau None: exact)."""

    strict = False  #: whether the exact margins must be > 0 (else >= 0)
    dims: F64 | None

    def check(self, n: int) -> None:
        """Raise ValueError if the constraint does not fit n states."""
        d = self.dims if self.dims is not None else np.arange(self._width())
        if self.dims is None and self._width() != n:
            raise ValueError(f"{self!r}: has {self._width()} coordinates but the system has n = {n} states; give dims")
        if (d >= n).any():
            raise ValueError(f"{self!r}: dims {d.tolist()} out of range for n = {n} states")

    def _width(self) -> int:
        raise NotImplementedError

    def _idx(self, n: int) -> F64:
        return self.dims if self.dims is not None else np.arange(n)

    def margins(self, lo: F64, hi: F64, dlo: F64 | None, dhi: F64 | None, tau: float | None) -> Margins:
        raise NotImplementedError

    def _part(self, n: int) -> tuple | None:
        """This constraint as a part of the engine's margin program (:func:`margin_program`), or
        None where the engine has no such part (the margins are then computed here)."""
        return None


def margin_program(constraints: Sequence[Constraint], n: int, cost: Any = None, stride: int = 1) -> "_core.MarginProgram | None":
    """The margins of ``constraints`` (in order, as their ``margins`` concatenated) in one engine
    call per point, with ``cost`` (at every ``stride``-th box) where the engine has it, or None if
    a constraint is not built in (a user subclass, FinalInAny)."""
    # (exact types only: a subclass may compute other margins, as a study's ReachIn does)
    parts = [c._part(n) if type(c) in _BUILT_IN else None for c in constraints]
    if any(p is None for p in parts):
        return None
    return _core.MarginProgram(parts, n, cost_part(cost, n), stride)


def cost_part(cost: Any, n: int) -> tuple | None:
    """``cost`` as the margin program computes it, or None (not built in, or a subclass)."""
    from .costs import CenterSum, GoalDistance

    return cost._part(n) if type(cost) in (GoalDistance, CenterSum) else None


_HULLS: list = [None]


def _step_hulls(lo: F64, hi: F64, dlo: F64 | None, dhi: F64 | None):
    """Sample boxes and hulls of consecutive boxes: (2K + 1, n) ends and their derivatives
    (computed once per tube evaluation and shared by the constraints that check them: the last
    call's arrays are kept, so identity means the same tube)."""
    last = _HULLS[0]
    if last is not None and all(a is b for a, b in zip(last[0], (lo, hi, dlo, dhi))):
        return last[1]
    out = _compute_hulls(lo, hi, dlo, dhi)
    _HULLS[0] = ((lo, hi, dlo, dhi), out)
    return out


def _compute_hulls(lo: F64, hi: F64, dlo: F64 | None, dhi: F64 | None):
    hl, hh = np.minimum(lo[:-1], lo[1:]), np.maximum(hi[:-1], hi[1:])
    L, H = np.concatenate([lo, hl]), np.concatenate([hi, hh])
    if dlo is None:
        return L, H, None, None
    pick_lo = (lo[:-1] <= lo[1:])[..., None]
    pick_hi = (hi[:-1] >= hi[1:])[..., None]
    dL = np.concatenate([dlo, np.where(pick_lo, dlo[:-1], dlo[1:])])
    dH = np.concatenate([dhi, np.where(pick_hi, dhi[:-1], dhi[1:])])
    return L, H, dL, dH


class _Inclusion(Constraint):
    """Boxes (chosen by ``_boxes``) inside ``[lower, upper]`` on ``dims``."""

    def __init__(self, lower: ArrayLike, upper: ArrayLike, dims: Sequence[int] | None = None) -> None:
        self.lower, self.upper, self.dims = _box_pair(lower, upper, dims, type(self).__name__)
        self._cached_sides = None

    def _width(self) -> int:
        return self.lower.shape[0]

    def __repr__(self) -> str:
        d = "" if self.dims is None else f", dims={self.dims.tolist()}"
        return f"{type(self).__name__}({self.lower.tolist()}, {self.upper.tolist()}{d})"

    def _boxes(self, lo, hi, dlo, dhi):
        raise NotImplementedError

    def _sides(self, n: int):
        # the coordinates of the finite ends (an unbounded side constrains nothing) and those
        # ends, kept per n (margins are evaluated many times per solve)
        cached = self._cached_sides
        if cached is None or cached[0] != n:
            i = self._idx(n)
            a, b = np.isfinite(self.lower), np.isfinite(self.upper)
            cached = self._cached_sides = (n, i[a], self.lower[a], i[b], self.upper[b])
        return cached[1:]

    #: whether every box of the tube is checked (else the final one)
    _every = False

    def _part(self, n):
        ia, la, ib, ub = self._sides(n)
        return ("inside", self._every, [int(i) for i in ia], la, [int(i) for i in ib], ub)

    def margins(self, lo, hi, dlo, dhi, tau):
        L, H, dL, dH = self._boxes(lo, hi, dlo, dhi)
        ia, la, ib, ub = self._sides(lo.shape[1])
        g = np.concatenate([(L[:, ia] - la).ravel(), (ub - H[:, ib]).ravel()])
        G = None
        if dL is not None:
            G = np.concatenate([dL[:, ia].reshape(-1, dL.shape[-1]), -dH[:, ib].reshape(-1, dH.shape[-1])])
        return Margins(g, G)


class FinalIn(_Inclusion):
    """The final box inside ``[lower, upper]`` (on the states ``dims``, default all)."""

    def _boxes(self, lo, hi, dlo, dhi):
        return lo[-1:], hi[-1:], None if dlo is None else dlo[-1:], None if dhi is None else dhi[-1:]

    def margins(self, lo, hi, dlo, dhi, tau):
        # (the one box's rows directly: the general path's per-call cost, asked for at every point)
        ia, la, ib, ub = self._sides(lo.shape[1])
        g = np.concatenate([lo[-1, ia] - la, ub - hi[-1, ib]])
        return Margins(g, None if dlo is None else np.concatenate([dlo[-1, ia], -dhi[-1, ib]]))


class StayIn(_Inclusion):
    """Every box of the tube (samples and step hulls) inside ``[lower, upper]`` on ``dims``."""

    _every = True

    def _boxes(self, lo, hi, dlo, dhi):
        return _step_hulls(lo, hi, dlo, dhi)


class Avoid(Constraint):
    """A box obstacle ``[lower, upper]`` in the state coordinates ``dims``, never intersected by any
    box of the tube (samples and step hulls): separated along at least one coordinate,
    ``max_d max(O_lo,d - B_hi,d, B_lo,d - O_hi,d) > 0``."""

    strict = True

    def __init__(self, lower: ArrayLike, upper: ArrayLike, dims: Sequence[int]) -> None:
        self.lower, self.upper, self.dims = _box_pair(lower, upper, dims, "Avoid")
        self._dims_list = [int(v) for v in self.dims]  # (as the engine takes them)

    def _width(self) -> int:
        return self.lower.shape[0]

    def __repr__(self) -> str:
        return f"Avoid({self.lower.tolist()}, {self.upper.tolist()}, dims={self.dims.tolist()})"

    def margins(self, lo, hi, dlo, dhi, tau):
        return _separations(self.lower[None], self.upper[None], self._dims_list, lo, hi, dlo, dhi, tau)

    def _part(self, n):
        return ("avoid", self.lower[None], self.upper[None], self._dims_list)


class AvoidAll(Constraint):
    """Several :class:`Avoid` obstacles over the same coordinates, evaluated together (what
    :class:`~reachbox.mpc.TubeMPC` makes of them: one pass over the boxes for all obstacles).
    Margins are box-major: box b, obstacle k at ``b * len(obstacles) + k``."""

    strict = True

    def __init__(self, obstacles: Sequence[Avoid]) -> None:
        obstacles = list(obstacles)
        if not obstacles or any(not np.array_equal(o.dims, obstacles[0].dims) for o in obstacles):
            raise ValueError("AvoidAll: obstacles over the same dims")
        self.obstacles = obstacles
        self.dims = obstacles[0].dims
        self.lower = np.array([o.lower for o in obstacles])
        self.upper = np.array([o.upper for o in obstacles])
        self._dims_list = obstacles[0]._dims_list

    def check(self, n: int) -> None:
        for o in self.obstacles:
            o.check(n)

    def __repr__(self) -> str:
        return f"AvoidAll({self.obstacles!r})"

    def margins(self, lo, hi, dlo, dhi, tau):
        return _separations(self.lower, self.upper, self._dims_list, lo, hi, dlo, dhi, tau)

    def _part(self, n):
        return ("avoid", self.lower, self.upper, self._dims_list)


def _separations(olo: F64, ohi: F64, i: list[int], lo, hi, dlo, dhi, tau) -> Margins:
    """Separation margins of every box (samples and step hulls) from every obstacle (k, d):
    ``max_f a_f`` over the 2d face separations (exact) or its log-sum-exp lower bound
    (:func:`smooth_max`'s formula) and that bound's derivative, box-major (in the engine:
    ``reachbox_core::margins``, the same numbers as the numpy formulas, ~4x faster)."""
    con = np.ascontiguousarray
    d = (con(dlo), con(dhi)) if dlo is not None and tau is not None else (None, None)
    g, G = _core.separations(con(olo), con(ohi), i, con(lo), con(hi), *d, tau)
    return Margins(g, G)


class FinalInAny(Constraint):
    """The final box inside at least one of the sets (:class:`FinalIn` each): the max over the
    sets of their min margins (smooth: soft max of soft mins)."""

    def __init__(self, sets: Sequence[FinalIn]) -> None:
        sets = list(sets)
        if not sets or not all(isinstance(s, FinalIn) for s in sets):
            raise TypeError("FinalInAny takes a non-empty list of FinalIn")
        self.sets = sets
        self.dims = None

    def check(self, n: int) -> None:
        for s in self.sets:
            s.check(n)

    def __repr__(self) -> str:
        return f"FinalInAny({self.sets!r})"

    def margins(self, lo, hi, dlo, dhi, tau):
        parts = [s.margins(lo, hi, dlo, dhi, tau) for s in self.sets]
        if tau is None:
            return Margins(np.array([max(p.g.min() for p in parts)]), None)
        mins = [smooth_min(p.g, tau) for p in parts]
        v = np.array([m[0] for m in mins])
        g, wts = smooth_max(v, tau)
        G = None
        if dlo is not None:
            G = sum(w * (mw @ p.G) for w, (_, mw), p in zip(wts, mins, parts))[None, :]
        return Margins(np.array([g]), G)


#: the constraints the engine's margin program computes (:func:`margin_program`)
_BUILT_IN = (Avoid, AvoidAll, FinalIn, StayIn)
