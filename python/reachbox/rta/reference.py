"""Reference trajectories for runtime assurance (thesis ch. 6.4, 7.5): LQR on the linearisation,
rolled out with the disturbance's current mean.

Sign convention, used everywhere in :mod:`reachbox.rta`: ``u = u_r + K (x - x_r)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import solve_continuous_are

import math
from typing import Any

from .. import _core
from ..bounds import LinearCoord
from ..gp import GaussianProcess, GPBounds, GridPosterior
from ..system import System
from ..trace import abs, clip, exp, param

__all__ = ["Reference", "lqr_gain", "LQRReference", "GPMeans"]

F64 = NDArray[np.float64]


def _matrix(v: ArrayLike, shape: tuple[int, int], name: str) -> F64:
    a = np.asarray(v, dtype=np.float64)
    if a.ndim == 1 and shape[0] == shape[1] and a.shape == (shape[0],):
        a = np.diag(a)
    if a.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def lqr_gain(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike) -> F64:
    """The LQR gain K (m x n) of ``u = u_r + K (x - x_r)`` for ``x' = A x + B u`` (continuous time,
    scipy's Riccati solver): ``K = -R^-1 B^T P``. Raises ValueError when no stabilising solution
    exists or ``A + B K`` is not Hurwitz."""
    A = np.asarray(A, dtype=np.float64)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be square, got shape {A.shape}")
    n = A.shape[0]
    B = np.asarray(B, dtype=np.float64)
    if B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f"B must have shape ({n}, m), got {B.shape}")
    m = B.shape[1]
    Q, R = _matrix(Q, (n, n), "Q"), _matrix(R, (m, m), "R")
    if np.any(np.linalg.eigvalsh(0.5 * (R + R.T)) <= 0):
        raise ValueError("R must be positive definite")
    try:
        P = solve_continuous_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as e:
        raise ValueError(f"the LQR has no stabilising solution (is (A, B) stabilisable?): {e}") from None
    K = -np.linalg.solve(R, B.T @ P)
    poles = np.linalg.eigvals(A + B @ K)
    if not np.all(np.isfinite(poles)) or poles.real.max() >= 0:
        raise ValueError(f"the LQR does not stabilise the linearisation: A + B K has an eigenvalue with real part "
                         f"{poles.real.max():.3g} >= 0")
    return K


@dataclass(frozen=True)
class Reference:
    """A reference trajectory: states ``x`` at ``times`` (steps + 1, n) and inputs ``u`` (steps,
    m), ``u[k]`` the reference input over step k. The tube and the assurance law read ``x_r``
    linear between the samples and ``u_r`` held over each step."""

    times: F64
    x: F64
    u: F64

    @property
    def dt(self) -> float:
        return float(self.times[1] - self.times[0])

    @property
    def steps(self) -> int:
        return int(self.u.shape[0])

    def segment(self, t: ArrayLike, step_of: float | None = None) -> tuple[Any, Any]:
        """The step index holding each time ``t`` (or the time ``step_of``: an integrator stage at a
        step's end still belongs to that step) and the fraction of the step, shaped for
        broadcasting against (..., n) rows."""
        tt = np.asarray(t, dtype=np.float64)
        at = tt if step_of is None else np.asarray(step_of, dtype=np.float64)
        k = np.clip(np.floor((at - self.times[0]) / self.dt).astype(int), 0, self.steps - 1)
        return k, np.clip((tt - self.times[k]) / self.dt, 0.0, 1.0)[..., None]

    def at_many(self, t: ArrayLike, step_of: float | None = None) -> tuple[F64, F64]:
        """``(x_r(t), u_r(t))`` at times ``t`` (scalar or (N,)): the state interpolated linearly, the
        input of the step holding t (or ``step_of``, see :meth:`segment`)."""
        k, a = self.segment(t, step_of)
        return self.x[k] + a * (self.x[k + 1] - self.x[k]), self.u[k]

    def at(self, t: float) -> tuple[F64, F64]:
        """``(x_r(t), u_r(t))`` at one time."""
        return self.at_many(float(t))


class LQRReference:
    """References from the LQR of ``system`` linearised at ``(target, u_target, w = 0)``: the closed
    loop ``u = sat(u* + K clip(x - x*, -error_clip, error_clip))`` rolled out with RK4 under the
    disturbance ``w_mean(x)`` (e.g. the GP mean), the inputs saturated to ``u_bounds`` shrunk by
    ``reserve`` of their range on each side (the assurance law needs authority left around
    ``u_r``).

    ``(x*, u*)`` is ``(target, u_target)``, or with ``trim`` the equilibrium ``trim(target, w)`` for
    the mean disturbance ``w`` at the target (e.g. the tilt and thrust that hover in a steady wind):
    without it a steady disturbance leaves the LQR an offset. ``error_clip`` (n,) bounds the
    deviation the LQR sees, so that far from the target it does not ask for extreme attitudes."""

    def __init__(self, system: System, target: ArrayLike, u_target: ArrayLike, Q: ArrayLike, R: ArrayLike,
                 u_bounds: tuple[ArrayLike, ArrayLike], *, reserve: float = 0.2,
                 trim: Callable[[F64, F64], tuple[ArrayLike, ArrayLike]] | None = None,
                 error_clip: ArrayLike | None = None) -> None:
        if not isinstance(system, System):
            raise TypeError(f"system must be a reachbox.System, got {type(system).__name__}")
        n, m = system.n, system.m
        self.system = system
        self.target = _vector(target, n, "target")
        self.u_target = _vector(u_target, m, "u_target")
        lo, hi = (_vector(v, m, "u_bounds") for v in u_bounds)
        if np.any(lo >= hi):
            raise ValueError("u_bounds must have lower < upper in every input")
        if not 0 <= reserve < 0.5:
            raise ValueError(f"reserve must be in [0, 0.5), got {reserve}")
        self.u_bounds = (lo, hi)
        span = hi - lo
        self.u_sat = (lo + reserve * span, hi - reserve * span)
        if np.any(self.u_target < self.u_sat[0]) or np.any(self.u_target > self.u_sat[1]):
            raise ValueError("u_target must lie inside u_bounds shrunk by the reserve")
        A, B, _ = system.jacobian(self.target, self.u_target, np.zeros(system.p))
        self.A, self.B = A, B
        self.K = lqr_gain(A, B, Q, R)
        if trim is not None and not callable(trim):
            raise TypeError("trim must be a callable (target, w) -> (x_target, u_target)")
        self.trim = trim
        self.error_clip = np.full(n, np.inf) if error_clip is None else np.asarray(error_clip, dtype=np.float64)
        if self.error_clip.shape != (n,) or np.any(np.isnan(self.error_clip)):
            raise ValueError(f"error_clip must have {n} entries (inf: no clip), got shape {self.error_clip.shape}")
        if np.any(~(self.error_clip > 0)):
            raise ValueError("error_clip must be > 0")
        self._clips = bool(np.isfinite(self.error_clip).any())  # (policy: no clip when all are inf)
        self._loop: System | None = None  # the closed loop of generate() with GPMeans
        # (its parameters: the trim the loop steers to)
        self._trim_names = tuple(f"ref_x{j}" for j in range(n)) + tuple(f"ref_u{i}" for i in range(m))
        self._loop_trim: tuple | None = None  # the trim its parameters hold
        self._trim_key: tuple | None = None  # what the current trim was computed from (GPMeans)
        self._now = (self.target, self.u_target)

    def policy(self, x: F64) -> F64:
        """The saturated LQR input at states ``x`` (n,) or (N, n) (towards the current trim)."""
        xt, ut = self._now
        e = np.asarray(x) - xt
        if self._clips:
            e = _clamp(e, -self.error_clip, self.error_clip)
        return _clamp(ut + e @ self.K.T, *self.u_sat)

    def _retrim(self, w_mean: Any, t: float) -> None:
        if self.trim is None:
            return
        key = None
        if isinstance(w_mean, GPMeans):
            # the same data (and time, for time-varying GPs) and target give the same trim: kept
            # (a safety filter plans several candidates from one state)
            key = (w_mean, w_mean.data_version(), float(t) if w_mean.time_varying else None, self.target.tobytes())
            if self._trim_key == key:
                return
        if w_mean is None:
            w = np.zeros(self.system.p)
        elif isinstance(w_mean, GPMeans):  # (the engine's means, as the roll-out's)
            w = np.array(w_mean.native()(self.target, float(t)))
        else:
            w = np.asarray(w_mean(self.target), dtype=np.float64)
        self._trim_key = None
        xt, ut = self.trim(self.target, w)
        xt, ut = _vector(xt, self.system.n, "trim's x_target"), _vector(ut, self.system.m, "trim's u_target")
        if (ut < self.u_sat[0]).any() or (ut > self.u_sat[1]).any():
            raise ValueError(f"the trim input {ut} for the mean disturbance {w} leaves u_bounds shrunk by the reserve")
        self._now = (xt, ut)
        self._trim_key = key

    def generate(self, x0: ArrayLike, *, t0: float, dt: float, steps: int,
                 w_mean: "GPMeans | Callable[[F64], ArrayLike] | None" = None, retrim: bool = True,
                 target: ArrayLike | None = None) -> Reference:
        """The reference from ``x0`` at ``t0`` over ``steps`` steps of ``dt``: the closed loop
        ``x' = f(x, policy(x), w_mean(x))`` (feedback and disturbance evaluated at every RK4
        stage; ``u[k] = policy(x[k])``). With :class:`GPMeans` the roll-out runs in the engine
        (a closed loop traced once, the GP means evaluated natively at every stage);
        a Python callable ``w_mean(x) -> w`` runs in Python; None means ``w = 0``. ``retrim=False``
        keeps the trim of the previous call (a reference continued in pieces). ``target`` moves the
        target from here on (the gain stays: it is the linearisation's at the first target, e.g. a
        hover, the same at any position)."""
        n, p = self.system.n, self.system.p
        x0 = _vector(x0, n, "x0")
        if target is not None:
            target = _vector(target, n, "target")
            if self.trim is not None and not retrim:
                raise ValueError("a new target needs retrim=True (its trim is that target's)")
            self.target = target
            if self.trim is None:
                self._now = (self.target, self.u_target)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive, got {dt}")
        if retrim:
            self._retrim(w_mean, float(t0))
        if isinstance(w_mean, GPMeans):
            if self._loop is None:
                self._loop = self._closed_loop()
            loop = self._loop
            if self._loop_trim is not self._now:  # the trim as the loop's parameters
                loop._params.assign(self._trim_names, np.concatenate(self._now))
                self._loop_trim = self._now
            try:  # (the engine stops at a non-finite state)
                xs = loop._tape.simulate_means(x0, w_mean.native(), loop._params.vector(None), float(dt), int(steps), 1,
                                              float(t0))
            except ValueError as e:
                raise ValueError(f"the reference diverged: {e}") from None
        else:
            wz = np.zeros(p)
            wf = (lambda s: wz) if w_mean is None else (lambda s: np.asarray(w_mean(s), dtype=np.float64).reshape(p))
            f = self.system.eval

            def rhs(s: F64) -> F64:
                if not np.isfinite(s).all():  # (before the disturbance model sees it)
                    raise ValueError("the reference diverged (non-finite state)")
                return f(s, self.policy(s), wf(s))

            x, out = x0.copy(), [x0]
            for _ in range(steps):
                k1 = rhs(x)
                k2 = rhs(x + 0.5 * dt * k1)
                k3 = rhs(x + 0.5 * dt * k2)
                k4 = rhs(x + dt * k3)
                x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                out.append(x)
            xs = np.array(out)
            if not np.all(np.isfinite(xs)):
                raise ValueError("the reference diverged (non-finite state)")
        times = t0 + dt * np.arange(steps + 1)
        return Reference(times, xs, self.policy(xs[:-1]))

    def _closed_loop(self) -> System:
        """The closed loop ``x' = f(x, sat(u* + K clip(x - x*)), w, t)`` with the trim as
        parameters and the disturbances as its inputs ``w`` (the GP means, set at every RK4 stage
        by :meth:`~reachbox._core.Tape.simulate_means`): traced once, whatever the data."""
        K, lo, hi, ec = self.K, self.u_sat[0], self.u_sat[1], self.error_clip
        traced, n, m = self.system.traced, self.system.n, self.system.m

        def f(x, u, w, t):
            e = [x[j] - param(f"ref_x{j}") for j in range(n)]
            e = [clip(e[j], -ec[j], ec[j]) if np.isfinite(ec[j]) else e[j] for j in range(n)]
            uu = [clip(param(f"ref_u{i}") + sum(K[i, j] * e[j] for j in range(n)), lo[i], hi[i]) for i in range(m)]
            return traced(x, uu, w, t)

        return System(f, n=self.system.n, p=self.system.p, name=f"{self.system.name}_lqr_reference")


class GPMeans:
    """The posterior means of a :class:`~reachbox.gp.GPBounds`' GPs (constant parts: their
    midpoints) at states and times: with numpy (calling the object), in the engine
    (:meth:`native`, what :meth:`LQRReference.generate` rolls out with), and as traced expressions
    of the state and time with the GP data entering as parameters (zero-padded to a capacity that
    doubles as observations arrive), so that a traced model can carry them (:func:`with_means`)."""

    def __init__(self, bounds: GPBounds) -> None:
        if not isinstance(bounds, GPBounds):
            raise TypeError(f"bounds must be a reachbox.gp.GPBounds, got {type(bounds).__name__}")
        self.parts: list[tuple[int, list, GaussianProcess]] = []
        self.constants: dict[int, float] = {}
        for k, part in enumerate(bounds.parts):
            if isinstance(part[1], GridPosterior):
                coords = list(part[0])
                for c in coords:
                    _coord_expr(c, None)  # checks the coordinate kind
                self.parts.append((k, coords, part[1].gp))
            else:
                self.constants[k] = 0.5 * (part[0] + part[1])
        self.p = len(bounds.parts)
        #: does a GP have a time-varying kernel (the means then depend on the time)?
        self.time_varying = any(gp.time_decay is not None for _, _, gp in self.parts)
        self._native: tuple | None = None  # (data version, the engine's means)
        self._names: dict[int, tuple[str, ...]] = {}  # (param_names by capacity)

    def capacity(self) -> int:
        """Observation slots of the traced expressions: a GP's window if every GP has one, else
        the next power of two (at least 4) above the most observations."""
        windows = [gp.window for _, _, gp in self.parts]
        if windows and None not in windows:
            return max(windows)
        most = max([gp.n_observations for _, _, gp in self.parts] + [1])
        return 1 << max(2, (most - 1).bit_length())

    def expressions(self, x: Any, t: Any, cap: int) -> list:
        """The p means at the traced state ``x`` and time ``t``: per observation slot j,
        ``a_j exp(rate |t - t_j| - sum_d ((q_d - c_jd) r_d)^2)`` with ``a_j = sf alpha_j`` and
        ``r_d = sqrt(0.5) / l_d`` (the kernel's factors in one exponential: one ``exp`` per slot, the
        fewest ops, as :meth:`native` computes them)."""
        out: list = [0.0] * self.p
        for k, v in self.constants.items():
            out[k] = v
        for k, coords, gp in self.parts:
            q = [_coord_expr(c, x) for c in coords]
            r = [math.sqrt(0.5) / float(l) for l in np.broadcast_to(gp.length_scale, (len(q),))]
            mean = None
            for j in range(cap):
                d2 = None
                for d in range(len(q)):
                    s2 = ((q[d] - param(f"gp{k}_c{j}_{d}", 0.0)) * r[d]) ** 2
                    d2 = s2 if d2 is None else d2 + s2
                if gp.time_decay is not None:
                    rate = 0.5 * math.log(1.0 - gp.time_decay)
                    e = rate * abs(t - param(f"gp{k}_t{j}", 0.0)) - d2
                else:
                    e = -d2
                term = param(f"gp{k}_a{j}", 0.0) * exp(e)
                mean = term if mean is None else mean + term
            out[k] = mean
        return out

    def observe(self, t: float, x: F64, w: ArrayLike) -> None:
        """Add the observed disturbance values ``w`` (p,) at the (checked) state ``x`` and time
        ``t`` to the GPs (the constant parts ignore theirs)."""
        w = _vector(w, self.p, "w")
        for k, coords, gp in self.parts:
            q = np.array([[coord_value(c, x) for c in coords]])
            gp.add(q, np.array([w[k]]), None if gp.time_decay is None else np.array([float(t)]))

    def data_version(self) -> tuple:
        """Changes whenever a GP's data do (a key for parameter values computed from them)."""
        return tuple((gp.version, gp.n_observations) for _, _, gp in self.parts)

    def native(self) -> "_core.PosteriorMeans":
        """The means of the current data as an engine object (for
        :meth:`~reachbox._core.Tape.simulate_means`), built once per data version: term by term
        the operations of :meth:`expressions`, over the observations only."""
        key = self.data_version()
        if self._native is None or self._native[0] != key:
            parts = []
            for k, coords, gp in self.parts:
                nobs = gp.n_observations
                ls = np.broadcast_to(gp.length_scale, (len(coords),))
                tv = gp.time_decay is not None
                parts.append((k, [_coord_terms(c) for c in coords], [float(v) for v in ls], float(gp.signal_variance),
                              np.ascontiguousarray(gp.X[:nobs], dtype=np.float64).reshape(nobs, len(coords)),
                              np.ascontiguousarray(gp._alpha[:nobs], dtype=np.float64) if nobs else np.zeros(0),
                              0.5 * math.log(1.0 - gp.time_decay) if tv else None,
                              np.ascontiguousarray(gp.times[:nobs], dtype=np.float64) if tv else None))
            self._native = (key, _core.PosteriorMeans(self.p, sorted(self.constants.items()), parts))
        return self._native[1]

    def params(self, cap: int) -> dict[str, float]:
        """The parameter values of the current data."""
        return dict(zip(self.param_names(cap), self.param_values(cap).tolist()))

    def param_names(self, cap: int) -> tuple[str, ...]:
        """The names of :meth:`expressions`' parameters at ``cap`` slots, in the order of
        :meth:`param_values`: per GP and slot ``j`` the weight, the centre's coordinates, the time."""
        names = self._names.get(cap)
        if names is None:
            names = []
            for k, coords, gp in self.parts:
                for j in range(cap):
                    names.append(f"gp{k}_a{j}")
                    names += [f"gp{k}_c{j}_{d}" for d in range(len(coords))]
                    if gp.time_decay is not None:
                        names.append(f"gp{k}_t{j}")
            names = self._names[cap] = tuple(names)
        return names

    def param_values(self, cap: int) -> F64:
        """The current data as the values of :meth:`param_names` (empty slots 0)."""
        rows = []
        for k, coords, gp in self.parts:
            nobs = gp.n_observations
            if nobs > cap:
                raise ValueError(f"GP {k} has {nobs} observations, more than the {cap} slots")
            tv = gp.time_decay is not None
            block = np.zeros((cap, 1 + len(coords) + tv))
            if nobs:
                block[:nobs, 0] = float(gp.signal_variance) * gp._alpha[:nobs]
                block[:nobs, 1:1 + len(coords)] = gp.X[:nobs, :len(coords)]
                if tv:
                    block[:nobs, -1] = gp.times[:nobs]
            rows.append(block.ravel())
        return np.concatenate(rows) if rows else np.zeros(0)

    def __call__(self, x: ArrayLike, t: float | None = None) -> F64:
        """The means at state ``x`` (n,) (and time ``t`` for time-varying GPs), with numpy."""
        xa = np.asarray(x, dtype=np.float64)
        w = np.empty(self.p)
        for k, v in self.constants.items():
            w[k] = v
        for k, coords, gp in self.parts:
            q = np.array([[coord_value(c, xa) for c in coords]])
            w[k] = float(gp.predict(q, return_std=False, t=None if gp.time_decay is None else t)[0])
        return w


def coord_value(c: Any, x: F64) -> float:
    """A GP coordinate (``"x<j>"`` or a :class:`LinearCoord`) at the state ``x``."""
    return float(c(x)) if isinstance(c, LinearCoord) else float(x[int(c[1:])])


def _coord_terms(c: Any) -> Any:
    """A GP coordinate in the engine's form: a state index, or ``[(state, weight), ...]``."""
    return list(c.terms) if isinstance(c, LinearCoord) else int(c[1:])


def _coord_expr(c: Any, x: Any) -> Any:
    """A GP coordinate of the state as an expression of ``x`` (None: only check the kind)."""
    if isinstance(c, str) and c.startswith("x") and c[1:].isdigit():
        return None if x is None else x[int(c[1:])]
    if isinstance(c, LinearCoord):
        return None if x is None else sum(w * x[j] for j, w in c.terms)
    raise ValueError(f"only disturbances learned over state coordinates are supported here; {c!r} is not one")


def _clamp(v: ArrayLike, lo: ArrayLike, hi: ArrayLike) -> F64:
    """``np.clip(v, lo, hi)`` (the same values) without np.clip's Python wrapper, which costs
    more than the arithmetic on a control loop's few numbers."""
    return np.minimum(np.maximum(v, lo), hi)


def _vector(v: ArrayLike, size: int, name: str) -> F64:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be an array of {size} numbers") from None
    if a.shape != (size,):
        raise ValueError(f"{name} must have {size} entries, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    return a
