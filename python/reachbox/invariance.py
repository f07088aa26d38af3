"""Forward-invariant boxes (thesis section 2.4.2): Theorems 3, 4 and 6, Proposition 1, Corollary 1.

* :func:`is_forward_invariant` checks a box by Theorem 3 (disturbance bounds over the box) or
  Theorem 6 (bounds over each face): the embedding must point into the box on every face,
  ``d_lower >= 0`` and ``d_upper <= 0`` (eqs. 2.21 / 2.48). The field is computed with outward
  rounding, so a passed check is a proof, up to the bounds' own probability.
* :func:`equilibrium_sequence` runs the recursion of eqs. 2.23-2.25 (Theorem 4): freeze the
  bounds on the current box, find the equilibrium of the frozen embedding, repeat; it reports
  every iterate, from which k the ordering condition (2.26) held, and convergence. Started from a
  previous equilibrium with tighter bounds it is Proposition 1.
* :func:`largest_invariant_box` grows a box around a centre until it stops being invariant or
  meets an obstacle (the search of ch. 2.6.3).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import root

from .bounds import ConstantBounds, GridBounds, as_bounds
from .box import Box
from .system import DisturbanceMode, System, theorem

__all__ = ["InvarianceCheck", "is_forward_invariant", "EquilibriumSequence", "equilibrium_sequence",
           "largest_invariant_box", "project_box"]

F64 = NDArray[np.float64]
_EPS = float(np.finfo(np.float64).eps)  # (np.finfo is slow to construct: once, not per box)
Gamma = Callable[[F64, F64], tuple[ArrayLike, ArrayLike]]


@dataclass(frozen=True)
class InvarianceCheck:
    """Result of a Theorem 3 / Theorem 6 check: the embedding field on the box and the faces on
    which it points outward (``failing_lower[i]``: on the lower face of x_i, d_lower_i < 0)."""

    invariant: bool
    d_lower: F64
    d_upper: F64
    failing_lower: tuple[int, ...]
    failing_upper: tuple[int, ...]
    theorem: str

    def __bool__(self) -> bool:
        return self.invariant


def is_forward_invariant(sys: System, box: Box, w: Any = None, u: Any = None, *, disturbance: DisturbanceMode = "face",
                         t: float = 0.0) -> InvarianceCheck:
    """Is ``box`` forward invariant for ``x' = f(x, u, w)``? ``disturbance="box"`` is Theorem 3
    (bounds over the whole box, eq. 2.20), ``"face"`` Theorem 6 (bounds over each face, eqs.
    2.46-2.47), never more conservative. ``u`` is a constant point or interval input (closed-loop
    systems trace their controller into ``f`` and take no ``u``)."""
    if not isinstance(box, Box):
        raise TypeError(f"box must be an rb.Box, got {type(box).__name__}")
    dl, dh = sys.embedding(box.lower, box.upper, u=u, w=w, disturbance=disturbance, t=t)
    fl = tuple(int(i) for i in np.nonzero(dl < 0)[0])
    fh = tuple(int(i) for i in np.nonzero(dh > 0)[0])
    return InvarianceCheck(not fl and not fh, dl, dh, fl, fh, theorem(disturbance, "invariance"))


def _gamma_of(gamma: Any, p: int) -> Gamma:
    """Bounds as a function of the box: a callable (lower, upper) -> (w_lo, w_hi), or a bounds
    object queried over the box."""
    if callable(gamma) and not isinstance(gamma, (ConstantBounds, GridBounds)):
        return gamma
    b = as_bounds(gamma, p, "gamma")
    if isinstance(b, ConstantBounds):
        return lambda lo, hi: (b.lower, b.upper)
    return lambda lo, hi: tuple(a[0] for a in b.query(lo, hi))  # type: ignore[return-value]


@dataclass
class EquilibriumSequence:
    """The iterates ``[x^k, xbar^k]`` of eqs. 2.23-2.25 with their frozen bounds ``w^k``."""

    lower: list[F64] = field(default_factory=list)
    upper: list[F64] = field(default_factory=list)
    w_lower: list[F64] = field(default_factory=list)
    w_upper: list[F64] = field(default_factory=list)
    ordered_from: int | None = None
    converged: bool = False

    @property
    def box(self) -> Box:
        return Box(self.lower[-1], self.upper[-1])

    @property
    def boxes(self) -> list[Box]:
        return [Box(a, b) for a, b in zip(self.lower, self.upper)]


def _frozen_equilibrium(sys: System, lo: F64, hi: F64, w: ConstantBounds, u: Any,
                        horizon: float) -> tuple[F64, F64]:
    """Equilibrium of the embedding with the bounds frozen (eq. 2.24): integrate the embedding
    from the box with a stiff solver (the frozen embedding is monotone, so from an invariant box
    it converges monotonically), then polish with a root solve."""
    from scipy.integrate import solve_ivp

    n = sys.n

    def field_(z):
        a, b = z[:n], z[n:]
        a, b = np.minimum(a, b), np.maximum(a, b)
        dl, dh = sys.embedding(a, b, u=u, w=w, disturbance="box")
        return np.concatenate([dl, dh])

    z0 = np.concatenate([lo, hi])
    settled = lambda t, z: float(np.max(np.abs(field_(z)))) - 1e-10
    settled.terminal = True  # type: ignore[attr-defined]
    sol = solve_ivp(lambda t, z: field_(z), (0.0, horizon), z0, method="LSODA", rtol=1e-10, atol=1e-12,
                    events=settled)
    z = sol.y[:, -1]
    polished = root(field_, z, method="hybr", tol=1e-14)
    if polished.success and np.max(np.abs(field_(polished.x))) <= np.max(np.abs(field_(z))):
        z = polished.x
    return np.minimum(z[:n], z[n:]), np.maximum(z[:n], z[n:])


def equilibrium_sequence(sys: System, box1: Box, gamma: Any, u: Any = None, *, tol: float = 1e-5,
                         max_iter: int = 100, horizon: float = 100.0) -> EquilibriumSequence:
    """Theorem 4's recursion from ``box1`` (Proposition 1 when ``box1`` is an equilibrium for
    looser bounds). ``gamma(lower, upper) -> (w_lo, w_hi)`` bounds the disturbance on a box (or
    give a bounds object). Stops when the sum of absolute changes of the box ends is below ``tol``
    (the original code's rule). ``ordered_from`` is the first k with ``x^k <= x^{k+1}`` and
    ``xbar^{k+1} <= xbar^k`` (eq. 2.26), from which every iterate is forward invariant."""
    if not isinstance(box1, Box):
        raise TypeError(f"box1 must be an rb.Box, got {type(box1).__name__}")
    g = _gamma_of(gamma, sys.p)
    seq = EquilibriumSequence()
    lo, hi = box1.lower.copy(), box1.upper.copy()
    seq.lower.append(lo)
    seq.upper.append(hi)
    for k in range(max_iter):
        wl, wh = (np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in g(lo, hi))
        seq.w_lower.append(wl)
        seq.w_upper.append(wh)
        nlo, nhi = _frozen_equilibrium(sys, lo, hi, ConstantBounds(wl, wh), u, horizon)
        if seq.ordered_from is None and np.all(lo <= nlo + 1e-12) and np.all(nhi <= hi + 1e-12):
            seq.ordered_from = k + 1  # iterates are numbered from 1 as in the thesis
        change = float(np.abs(nlo - lo).sum() + np.abs(nhi - hi).sum())
        lo, hi = nlo, nhi
        seq.lower.append(lo)
        seq.upper.append(hi)
        if change < tol:
            seq.converged = True
            break
    return seq


def project_box(box: Box, output: ArrayLike) -> Box:
    """The interval hull of ``C x`` over the box (exact for a linear map: centre ``C c``, radius
    ``|C| r``), widened by a few ulps so rounding cannot shrink it."""
    C = np.atleast_2d(np.asarray(output, dtype=np.float64))
    if C.shape[1] != box.n:
        raise ValueError(f"output must have {box.n} columns (one per state), got shape {C.shape}")
    c, r = C @ box.center, np.abs(C) @ (0.5 * box.width)
    slack = 8 * _EPS * (np.abs(C) @ np.maximum(np.abs(box.lower), np.abs(box.upper)))
    return Box(c - r - slack, c + r + slack)


def largest_invariant_box(sys: System, center: ArrayLike, shape: ArrayLike, w: Any = None, u: Any = None, *,
                          disturbance: DisturbanceMode = "face", obstacles: Sequence[Box] = (), dims: Sequence[int] | None = None,
                          output: ArrayLike | None = None, scale_max: float = 100.0, samples: int = 200,
                          refine: int = 30) -> tuple[Box | None, float]:
    """Grow ``center +- s * shape`` and return the largest invariant box (Theorem 3 or 6) that
    meets no obstacle, with its scale s. Obstacles are boxes in the coordinates ``dims`` (default:
    all) or, with ``output`` (a k x n matrix), in the outputs ``C x`` (e.g. the positions of a
    closed loop written in eigen-coordinates). Scans s on a geometric grid up to ``scale_max``,
    then bisects at the last change."""
    c = np.asarray(center, dtype=np.float64)
    r = np.asarray(shape, dtype=np.float64)
    if output is not None and dims is not None:
        raise ValueError("give dims or output, not both")
    idx = list(range(c.size)) if dims is None else list(dims)

    def box_at(s: float) -> Box | None:
        try:
            return Box(c - s * r, c + s * r)
        except ValueError:
            return None

    def free(b: Box) -> bool:
        proj = project_box(b, output) if output is not None else Box(b.lower[idx], b.upper[idx])
        return not any(proj.intersects(o) for o in obstacles)

    def ok(s: float) -> bool:
        b = box_at(s)
        if b is None or not free(b):
            return False
        try:
            return bool(is_forward_invariant(sys, b, w, u, disturbance=disturbance))
        except ValueError:
            return False

    def scan(ss: F64) -> list[bool]:
        """``ok`` at every scale, the obstacle-free boxes through one embedding call."""
        boxes = [box_at(s) for s in ss]
        cand = [i for i, b in enumerate(boxes) if b is not None and free(b)]
        res = [False] * len(ss)
        if cand:
            lo = np.stack([boxes[i].lower for i in cand])
            hi = np.stack([boxes[i].upper for i in cand])
            try:
                dl, dh = sys.embedding(lo, hi, u=u, w=w, disturbance=disturbance)
            except ValueError:
                return [ok(s) for s in ss]
            inv = ~(dl < 0).any(axis=1) & ~(dh > 0).any(axis=1)  # is_forward_invariant's test
            for i, v in zip(cand, inv):
                res[i] = bool(v)
        return res

    scales = np.geomspace(scale_max * 1e-4, scale_max, samples)
    good = [s for s, v in zip(scales, scan(scales)) if v]
    if not good:
        return None, 0.0
    best = max(good)
    above = [s for s in scales if s > best]
    if above:
        lo, hi = best, min(above)
        for _ in range(refine):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        best = lo
    return Box(c - best * r, c + best * r), float(best)
