"""Gaussian-process bounds on the unknown part of the dynamics (thesis sections 2.5, 4.4, 5.3, 7.3).

A :class:`GaussianProcess` models one unknown function ``g`` of a few coordinates. Its posterior
gives bounds ``mu -/+ sqrt(beta) sigma`` that hold with high probability; :func:`grid_bounds`
turns GPs into a :class:`reachbox.GridBounds` table, with the margin that makes the cell-wise
min / max sound between grid nodes, so the Rust engine answers every box query of the
embedding without calling back into Python.

Kernel (the original code's convention): ``k(x, y) = signal_variance * exp(-|x - y|^2 / (2 l^2))``
with per-dimension length scales ``l``; ``GaussianProcess.from_std`` takes the other convention
(signal standard deviation, kernel ``sf^2 exp(...)``). Time-varying GPs (chapter 7) multiply the
kernel by ``(1 - eps)^(|t - t'| / 2)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import cho_solve, cholesky, solve_triangular
from scipy.linalg.lapack import dpotrs as _potrs
from scipy.special import ndtr, ndtri

from .bounds import GridBounds, GridTable, _single_coord
from .system import _positive
from ._blas import one_blas_thread

__all__ = [
    "GaussianProcess",
    "beta_t",
    "theorem7_grid",
    "lipschitz_margin",
    "GridPosterior",
    "GPBounds",
    "grid_bounds",
    "sampled_box_bounds",
    "z_scores",
    "nested_bounds",
    "asymmetric_probability",
]

F64 = NDArray[np.float64]


def _matrix(X: ArrayLike, d: int | None, name: str) -> F64:
    a = np.asarray(X, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None] if d in (None, 1) else a[None, :]
    if a.ndim != 2:
        raise ValueError(f"{name} must have shape (N, d), got {np.shape(X)}")
    if d is not None and a.shape[1] != d:
        raise ValueError(f"{name} must have d = {d} columns, got {a.shape[1]}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name} contains NaN or inf")
    return a


class GaussianProcess:
    """Zero-mean GP regression with an RBF kernel, exact Cholesky posterior.

    Parameters
    ----------
    length_scale:
        Scalar or per-dimension length scales ``l`` (> 0).
    signal_variance:
        ``sf`` in ``k(x, y) = sf * exp(-|x - y|^2 / (2 l^2))`` (> 0).
    noise_variance:
        Observation noise variance ``sn^2`` (> 0; it also keeps the Cholesky factor regular).
    window:
        Keep only the newest ``window`` observations (sliding window, chapter 7).
    time_decay:
        ``eps`` of the temporal kernel ``(1 - eps)^(|t - t'| / 2)`` (chapter 7); observations
        then carry times and predictions are made at a time.
    """

    def __init__(self, length_scale: ArrayLike, signal_variance: float, noise_variance: float, *,
                 window: int | None = None, time_decay: float | None = None) -> None:
        ls = np.atleast_1d(np.asarray(length_scale, dtype=np.float64))
        if ls.ndim != 1 or not np.all(np.isfinite(ls)) or np.any(ls <= 0):
            raise ValueError(f"length_scale must be positive and finite, got {length_scale}")
        self.length_scale = ls
        self.signal_variance = _positive(signal_variance, "signal_variance")
        self.noise_variance = _positive(noise_variance, "noise_variance")
        if window is not None and (not isinstance(window, (int, np.integer)) or window < 1):
            raise ValueError(f"window must be a positive integer, got {window}")
        self.window = window
        if time_decay is not None:
            e = float(time_decay)
            if not 0.0 <= e < 1.0:
                raise ValueError(f"time_decay eps must be in [0, 1), got {time_decay}")
            time_decay = e
        self.time_decay = time_decay
        self.X = np.zeros((0, 0))
        self.y = np.zeros(0)
        self.times = np.zeros(0)
        self._L = np.zeros((0, 0))
        self._alpha = np.zeros(0)
        self.version = 0  # bumped by fit (a new factorisation); add only appends rows
        self._scaled: tuple | None = None  # (data key, length scales, X / ls, |X / ls|^2) for std_gradients

    @classmethod
    def from_std(cls, length_scale: ArrayLike, signal_std: float, noise_std: float, **kw) -> "GaussianProcess":
        """The sf^2 convention: ``k = signal_std^2 exp(...)``, noise variance ``noise_std^2``."""
        return cls(length_scale, _positive(signal_std, "signal_std") ** 2, _positive(noise_std, "noise_std") ** 2, **kw)

    # ------------------------------------------------------------------ kernel

    def _dim(self) -> int | None:
        """Input dimension if known (from data or per-dimension length scales)."""
        if self.X.size:
            return int(self.X.shape[1])
        return int(self.length_scale.size) if self.length_scale.size > 1 else None

    def _se(self, a: F64, aa: F64, b: F64) -> F64:
        """The squared-exponential part of the kernel between rows already divided by the length
        scales (``aa`` the squared norms of ``a``'s rows)."""
        return self.signal_variance * np.exp(-0.5 * np.maximum(aa[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T, 0.0))

    def kernel(self, A: ArrayLike, B: ArrayLike, ta: ArrayLike | None = None, tb: ArrayLike | None = None) -> F64:
        """``k(A_i, B_j)`` (times the temporal factor when ``time_decay`` is set)."""
        A = np.asarray(A, dtype=np.float64)
        B = np.asarray(B, dtype=np.float64)
        ls = self.length_scale if self.length_scale.size > 1 else np.full(A.shape[1], self.length_scale[0])
        a = A / ls
        K = self._se(a, (a * a).sum(1), B / ls)
        if self.time_decay is not None:
            if ta is None or tb is None:
                raise ValueError("a time-varying GP needs observation and query times")
            dt = np.abs(np.asarray(ta, dtype=np.float64)[:, None] - np.asarray(tb, dtype=np.float64)[None, :])
            # (1 - eps)^(dt / 2) as exp(rate dt), rate = ln(1 - eps) / 2: the form of the traced
            # means (reachbox.rta.GPMeans), and an exp is ~5x cheaper than a power
            K = K * np.exp((0.5 * math.log(1.0 - self.time_decay)) * dt)
        return K

    # ------------------------------------------------------------------ data

    def _check_xy(self, X: ArrayLike, y: ArrayLike, times: ArrayLike | None) -> tuple[F64, F64, F64]:
        Xa = _matrix(X, self._dim(), "X")
        if self.length_scale.size > 1 and Xa.shape[1] != self.length_scale.size:
            raise ValueError(f"X has {Xa.shape[1]} columns but {self.length_scale.size} length scales were given")
        ya = np.atleast_1d(np.asarray(y, dtype=np.float64)).reshape(-1)
        if ya.shape[0] != Xa.shape[0]:
            raise ValueError(f"X has {Xa.shape[0]} rows but y has {ya.shape[0]} values")
        if not np.isfinite(ya).all():
            raise ValueError("y contains NaN or inf")
        if self.time_decay is not None:
            if times is None:
                raise ValueError("a time-varying GP needs the observation times")
            ta = np.atleast_1d(np.asarray(times, dtype=np.float64)).reshape(-1)
            if ta.shape[0] != Xa.shape[0] or not np.isfinite(ta).all():
                raise ValueError("times must be finite, one per observation")
        else:
            ta = np.zeros(Xa.shape[0])
        return Xa, ya, ta

    @one_blas_thread
    def fit(self, X: ArrayLike, y: ArrayLike, times: ArrayLike | None = None) -> "GaussianProcess":
        """Condition on observations ``X`` (N, d), ``y`` (N,) (replacing earlier ones)."""
        Xa, ya, ta = self._check_xy(X, y, times)
        if self.window is not None and Xa.shape[0] > self.window:
            Xa, ya, ta = Xa[-self.window:], ya[-self.window:], ta[-self.window:]
        self.X, self.y, self.times = Xa, ya, ta
        K = self.kernel(Xa, Xa, ta, ta) + self.noise_variance * np.eye(Xa.shape[0])
        self._L = cholesky(K, lower=True, check_finite=False)
        self._alpha = cho_solve((self._L, True), ya, check_finite=False)
        self.version += 1
        return self

    @one_blas_thread
    def add(self, X: ArrayLike, y: ArrayLike, times: ArrayLike | None = None) -> "GaussianProcess":
        """Add observations with an O(N^2) update of the Cholesky factor (a refit when the sliding
        window drops old points)."""
        if self.X.size == 0:
            return self.fit(X, y, times)
        Xa, ya, ta = self._check_xy(X, y, times)
        if self.window is not None and self.X.shape[0] + Xa.shape[0] > self.window:
            return self.fit(np.vstack([self.X, Xa]), np.concatenate([self.y, ya]),
                            np.concatenate([self.times, ta]) if self.time_decay is not None else None)
        K12 = self.kernel(self.X, Xa, self.times, ta)
        K22 = self.kernel(Xa, Xa, ta, ta) + self.noise_variance * np.eye(Xa.shape[0])
        L21 = solve_triangular(self._L, K12, lower=True, check_finite=False).T
        L22 = cholesky(K22 - L21 @ L21.T, lower=True, check_finite=False)
        n0, k = self._L.shape[0], Xa.shape[0]
        L = np.zeros((n0 + k, n0 + k))
        L[:n0, :n0] = self._L
        L[n0:, :n0] = L21
        L[n0:, n0:] = L22
        self._L = L
        self.X = np.vstack([self.X, Xa])
        self.y = np.concatenate([self.y, ya])
        self.times = np.concatenate([self.times, ta])
        self._alpha = cho_solve((L, True), self.y, check_finite=False)
        return self

    @property
    def n_observations(self) -> int:
        return int(self.y.shape[0])

    # ------------------------------------------------------------------ posterior

    @one_blas_thread
    def predict(self, Q: ArrayLike, return_std: bool = True, t: float | None = None) -> F64 | tuple[F64, F64]:
        """Posterior mean (and standard deviation) at query points ``Q`` (M, d); for a
        time-varying GP at time ``t`` (eqs. 7.7-7.11)."""
        Qa = _matrix(Q, self._dim(), "Q")
        if self.time_decay is not None and t is None:
            raise ValueError("a time-varying GP is queried at a time t")
        tq = np.full(Qa.shape[0], float(t) if t is not None else 0.0)
        prior = np.full(Qa.shape[0], self.signal_variance)
        if self.n_observations == 0:
            mean = np.zeros(Qa.shape[0])
            return (mean, np.sqrt(prior)) if return_std else mean
        Ks = self.kernel(self.X, Qa, self.times, tq)
        mean = Ks.T @ self._alpha
        if not return_std:
            return mean
        v = solve_triangular(self._L, Ks, lower=True, check_finite=False)
        var = np.maximum(prior - np.einsum("ij,ij->j", v, v), 0.0)
        return mean, np.sqrt(var)

    def std_gradient(self, q: ArrayLike) -> tuple[float, F64]:
        """The posterior standard deviation at one point ``q`` (d,) and its gradient (time-invariant
        GPs): ``d sigma = -(K^-1 k*)^T (d k* / dq) / sigma``."""
        qa = np.atleast_1d(np.asarray(q, dtype=np.float64))
        if qa.ndim != 1:
            raise ValueError(f"std_gradient: q must be a finite point of dimension {self._dim()}, got {q!r}")
        sd, grad = self.std_gradients(qa[None, :], "std_gradient: q")
        return float(sd[0]), grad[0]

    @one_blas_thread
    def std_gradients(self, Q: ArrayLike, name: str = "std_gradients: Q", *, gradients: bool = True) -> tuple[F64, F64 | None]:
        """:meth:`std_gradient` at the points ``Q`` (M, d) in one solve: stds (M,) and gradients
        (M, d) (0 where the std is 0); with ``gradients=False`` the stds (the same numbers) and
        None."""
        if self.time_decay is not None:
            raise ValueError(f"{name.split(':')[0]}: a time-varying GP's std depends on the time; not supported")
        Qa = np.asarray(Q, dtype=np.float64)
        d = self._dim()
        if Qa.ndim != 2 or (d is not None and Qa.shape[1] != d) or not np.isfinite(Qa).all():
            raise ValueError(f"{name} must be finite points of dimension {d or 'd'}, got shape {Qa.shape}")
        d = Qa.shape[1]
        if self.n_observations == 0:
            return np.full(Qa.shape[0], math.sqrt(self.signal_variance)), np.zeros(Qa.shape) if gradients else None
        # k(X, Q) (N, M) as kernel() computes it, with the scaled observations kept per data
        # version (MPC costs ask at every solver point)
        key = (self.version, self.n_observations)
        if self._scaled is None or self._scaled[0] != key:
            ls = self.length_scale if self.length_scale.size > 1 else np.full(d, self.length_scale[0])
            a = self.X / ls
            self._scaled = (key, ls, a, (a * a).sum(1))
        _, ls, a, aa = self._scaled
        Ks = self._se(a, aa, Qa / ls)
        # K^-1 k* per point in one LAPACK call (cho_solve's potrs without its checks; two
        # triangular solves with a transposed matrix right side were 100x slower); k*^T K^-1 k*
        A, info = _potrs(self._L, Ks, lower=1)
        if info != 0:
            raise ValueError(f"std_gradients: LAPACK potrs failed (info {info})")
        var = self.signal_variance - np.einsum("ij,ij->j", Ks, A)
        if not gradients:
            return np.sqrt(np.where(var > 1e-300, var, 0.0)), None
        # d k*(x_i, q) / dq = k*(x_i, q) (x_i - q) / ls^2, summed against K^-1 k*
        AK = A * Ks
        grad_num = (AK.T @ self.X - AK.sum(axis=0)[:, None] * Qa) / ls ** 2
        live = var > 1e-300
        sd = np.sqrt(np.where(live, var, 0.0))
        grad = np.where(live[:, None], -grad_num / np.where(live, sd, 1.0)[:, None], 0.0)
        return sd, grad

    def log_marginal_likelihood(self) -> float:
        n = self.n_observations
        return float(-0.5 * self.y @ self._alpha - np.log(np.diag(self._L)).sum() - 0.5 * n * math.log(2 * math.pi))

    @one_blas_thread
    def optimize(self, bounds: Sequence[tuple[float, float]] | None = None) -> "GaussianProcess":
        """Fit length scales, signal and noise variance by maximising the log marginal likelihood
        (L-BFGS-B on log parameters, scipy), then refit."""
        from scipy.optimize import minimize

        if self.n_observations == 0:
            raise ValueError("optimize needs observations: call fit first")
        X, y, times = self.X, self.y, self.times
        k = self.length_scale.size
        theta0 = np.log(np.concatenate([self.length_scale, [self.signal_variance, self.noise_variance]]))
        if bounds is None:
            log_bounds = [(-7.0, 7.0)] * (k + 2)
        else:
            log_bounds = [(math.log(_positive(a, "bound")), math.log(_positive(b, "bound"))) for a, b in bounds]

        def nll(theta):
            g = GaussianProcess(np.exp(theta[:k]), math.exp(theta[k]), math.exp(theta[k + 1]),
                                time_decay=self.time_decay)
            try:
                g.fit(X, y, times if self.time_decay is not None else None)
            except np.linalg.LinAlgError:
                return 1e25
            return -g.log_marginal_likelihood()

        res = minimize(nll, theta0, method="L-BFGS-B", bounds=log_bounds)
        self.length_scale = np.exp(res.x[:k])
        self.signal_variance = float(math.exp(res.x[k]))
        self.noise_variance = float(math.exp(res.x[k + 1]))
        return self.fit(X, y, times if self.time_decay is not None else None)

    # ------------------------------------------------------------------ Lipschitz constants

    def lipschitz(self, sqrt_beta_lo: float, sqrt_beta_hi: float | None = None) -> F64:
        """Per-dimension Lipschitz constants of ``mu - s sigma`` and ``mu + s sigma``.

        Both come from the reproducing kernel Hilbert space: the derivative of ``k(x, .)`` along
        dimension k has RKHS norm ``sqrt(sf) / l_k``, so ``|d mu / dx_k| <= ||mu||_H sqrt(sf) / l_k``
        with ``||mu||_H^2 = alpha^T K alpha <= y^T alpha``, and the posterior standard deviation is
        1-Lipschitz in the kernel metric, hence ``|d sigma / dx_k| <= sqrt(sf) / l_k``."""
        s = max(sqrt_beta_lo, sqrt_beta_hi if sqrt_beta_hi is not None else sqrt_beta_lo)
        norm = math.sqrt(max(float(self.y @ self._alpha), 0.0)) if self.n_observations else 0.0
        return (norm + s) * self.lipschitz_slope()

    def lipschitz_slope(self) -> F64:
        """``d lipschitz(s) / d s`` per dimension: the Lipschitz constants of sigma, ``sqrt(sf) / l_k``."""
        d = self.X.shape[1] if self.X.size else max(self.length_scale.size, 1)
        ls = self.length_scale if self.length_scale.size > 1 else np.full(d, self.length_scale[0])
        return math.sqrt(self.signal_variance) / ls


# ---------------------------------------------------------------------- Theorem 7

def beta_t(t: int, eta: float, n: int, p: int, a: float, b: float, r: float) -> float:
    """beta_t of eq. 2.55: ``2 log(p t^2 pi^2 / (3 eta)) + 2 n log(t^2 n b r sqrt(log(2 p n a / eta)))``.

    ``n`` is the dimension of the GP's input, ``p`` the number of unknown functions, ``a, b`` the
    constants of Assumption 4, ``r`` the edge of the hypercube containing the domain."""
    _check_eta(eta)
    if not isinstance(t, (int, np.integer)) or t < 1:
        raise ValueError(f"t must be an integer >= 1, got {t}")
    for name, v in (("n", n), ("p", p)):
        if not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v}")
    a, b, r = _positive(a, "a"), _positive(b, "b"), _positive(r, "r")
    inner = math.log(2 * p * n * a / eta)
    if inner <= 0:
        raise ValueError("log(2 p n a / eta) must be positive (Assumption 4 constants too small)")
    return 2 * math.log(p * t**2 * math.pi**2 / (3 * eta)) + 2 * n * math.log(t**2 * n * b * r * math.sqrt(inner))


def _check_eta(eta: float) -> None:
    if not (isinstance(eta, (float, int)) and 0.0 < float(eta) < 1.0):
        raise ValueError(f"eta must be in (0, 1), got {eta}")


@dataclass(frozen=True)
class Theorem7Grid:
    """The discretisation of Theorem 7 at step t: ``nodes`` per dimension (tau_t rounded up),
    spanning the hypercube ``[origin, origin + r]^n``, and the margin ``1 / t^2``."""

    axes: list[F64]
    margin: float
    sqrt_beta: float
    tau: float


def theorem7_grid(t: int, eta: float, origin: ArrayLike, r: float, p: int, a: float, b: float,
                  max_nodes: int = 4_000_000) -> Theorem7Grid:
    """tau_t = n t^2 b r sqrt(log(2 n p a / eta)) nodes per dimension over the cube of edge r at
    ``origin`` (the uniform grid D_t), margin 1 / t^2 and sqrt(beta_t) (eq. 2.55)."""
    o = np.atleast_1d(np.asarray(origin, dtype=np.float64))
    n = o.shape[0]
    beta = beta_t(t, eta, n, p, a, b, r)
    tau = n * t**2 * b * r * math.sqrt(math.log(2 * n * p * a / eta))
    k = max(2, int(math.ceil(tau)))
    if k**n > max_nodes:
        raise ValueError(f"Theorem 7's grid has {k}^{n} nodes at t = {t}, above max_nodes = {max_nodes}")
    axes = [np.linspace(o[i], o[i] + r, k) for i in range(n)]
    return Theorem7Grid(axes=axes, margin=1.0 / t**2, sqrt_beta=math.sqrt(beta), tau=tau)


# ---------------------------------------------------------------------- tables

def lipschitz_margin(gp: GaussianProcess, axes: Sequence[F64], s_lo: float, s_hi: float,
                     half: F64 | None = None) -> float:
    """Margin that makes the corner min / max of ``mu -/+ s sigma`` sound on every grid cell:
    any point of a cell is within h_k / 2 of a corner along each dimension k (``half``: the axes'
    largest half cells, if known)."""
    L = gp.lipschitz(s_lo, s_hi)
    half = _half_cells(axes) if half is None else half
    return float((L[: half.size] * half).sum())


def _half_cells(axes: Sequence[F64]) -> F64:
    return np.array([0.5 * float(np.max(np.diff(ax))) for ax in axes])


class GridPosterior:
    """Posterior mean and standard deviation of one GP on the nodes of a grid, kept up to date in
    O(N M) per added observation (N observations, M nodes): with ``V = L^-1 k(X, nodes)`` and
    ``w = L^-1 y``, a new observation appends one row to each, ``mu = V^T w`` and
    ``sigma^2 = sf - colsum(V^2)``."""

    def __init__(self, gp: GaussianProcess, axes: Sequence[ArrayLike], t: float | None = None) -> None:
        self.gp = gp
        self.axes = [np.asarray(a, dtype=np.float64) for a in axes]
        self.shape = tuple(a.shape[0] for a in self.axes)
        self.nodes = np.stack(np.meshgrid(*self.axes, indexing="ij"), -1).reshape(-1, len(self.axes))
        self.half_cells = _half_cells(self.axes)  # (per axis, for the Lipschitz margins)
        self.t = t
        self._version = -1
        self._rows = 0

    def _query_times(self) -> F64:
        return np.full(self.nodes.shape[0], self.t if self.t is not None else 0.0)

    def _rebuild(self) -> None:
        gp = self.gp
        n, m = gp.n_observations, self.nodes.shape[0]
        self._V = np.zeros((max(2 * n, 16), m))  # rows beyond n are capacity for added observations
        self._w = np.zeros(self._V.shape[0])
        if n:
            Ks = gp.kernel(gp.X, self.nodes, gp.times, self._query_times())
            self._V[:n] = solve_triangular(gp._L, Ks, lower=True, check_finite=False)
            self._w[:n] = solve_triangular(gp._L, gp.y, lower=True, check_finite=False)
        self.var_sum = np.einsum("ij,ij->j", self._V[:n], self._V[:n])
        self._version, self._rows = gp.version, n

    def _append(self) -> None:
        gp = self.gp
        L = gp._L
        tq = self._query_times()
        n = gp.n_observations
        if n > self._V.shape[0]:
            grow = np.zeros((2 * n, self._V.shape[1]))
            grow[: self._rows] = self._V[: self._rows]
            w = np.zeros(2 * n)
            w[: self._rows] = self._w[: self._rows]
            self._V, self._w = grow, w
        for r in range(self._rows, n):
            kr = gp.kernel(gp.X[r:r + 1], self.nodes, gp.times[r:r + 1], tq)[0]
            row = (kr - L[r, :r] @ self._V[:r]) / L[r, r]
            self._V[r] = row
            self._w[r] = (gp.y[r] - L[r, :r] @ self._w[:r]) / L[r, r]
            self.var_sum += row * row
        self._rows = n

    @one_blas_thread
    def update(self, t: float | None = None, mean: bool = True) -> tuple[F64 | None, F64]:
        """(mean, std) on the nodes, shaped like the grid (``mean=False``: None for the mean).

        For a time-varying GP queried later than the posterior was built, with no observation
        since and none later than the build time, every kernel column carries the same temporal
        factor ``c = (1 - eps)^((t - t_b) / 2)``: the mean scales by c and ``sigma^2 = sf - c^2
        colsum(V^2)``, without a rebuild (a plan's tube pieces ask for later and later times)."""
        gp = self.gp
        scale = 1.0
        if gp.time_decay is not None and t != self.t:
            same = self._version == gp.version and self._rows == gp.n_observations
            if (same and t is not None and self.t is not None and t > self.t
                    and (gp.n_observations == 0 or self.t >= float(gp.times.max()))):
                scale = (1.0 - gp.time_decay) ** ((t - self.t) / 2.0)
            else:
                self.t = t
                self._version = -1  # the temporal factor changes every column
        if self._version != gp.version:
            self._rebuild()
        elif self._rows != gp.n_observations:
            self._append()
        r = self._rows
        sd = np.sqrt(np.maximum(gp.signal_variance - scale * scale * self.var_sum, 0.0)).reshape(self.shape)
        if not mean:
            return None, sd
        mu = scale * (self._V[:r].T @ self._w[:r]) if r else np.zeros(self.nodes.shape[0])
        return mu.reshape(self.shape), sd


class GPBounds:
    """Builds :class:`GridBounds` from GPs and rebuilds them cheaply as observations arrive.

    ``gps[k]`` is the GP of disturbance k (or a constant ``(lo, hi)`` pair) over the coordinates
    ``on[k]`` (e.g. ``"x2"`` or ``["x0", "x1"]``) tabulated on ``grids[k]`` (one node array per
    coordinate). Node values are ``mu - s_lo sigma`` / ``mu + s_hi sigma`` (``sqrt_beta`` sets both)
    widened by ``margin``: ``"lipschitz"`` (from the kernel: sound on every cell), a number (e.g.
    Theorem 7's 1 / t^2 on its grid), or 0.

    The lower table uses the margin of ``mu - s_lo sigma`` and the upper one that of
    ``mu + s_hi sigma`` (each function's own Lipschitz constant).

    ``multipliers=("beta_lo", "beta_hi")`` names ``s_lo`` and ``s_hi`` as parameters: the tables
    carry their derivatives (``-sigma`` minus the margin's slope, and the mirror; one name for
    both sums them), so ``reach(..., sensitivity=True)`` returns ``d / d beta_lo`` and
    ``d / d beta_hi`` (chapter 4's optimised confidence levels); ``update(s_lo=, s_hi=)``
    rebuilds the tables at other levels.

    ``clip=(lo, hi)``: the function is known to lie in ``[lo, hi]`` (e.g. a friction loss in
    [0, 0.8]); the tables are intersected with it.

    ``residual=True``: tables of the residual ``g - mu`` instead, ``-s_lo sigma`` / ``s_hi sigma``
    widened by sigma's own Lipschitz margin, for models that carry the mean themselves (eq. 7.41:
    :func:`reachbox.rta.with_means`).

    With ``monotone=True`` every rebuild is intersected node by node with the previous one: the
    bounds then only tighten, as Theorem 2 needs for tubes that only shrink. This is sound because
    each table's node value bounds the function on the whole neighbourhood its margin covers (the
    half-cell around the node for the Lipschitz margin, the cell above it for Theorem 7's), so at
    any point both tables' values at that node hold, hence their max / min; the margin policy must
    stay the same across updates.
    """

    def __init__(self, gps: Sequence[GaussianProcess | tuple[float, float]], on: Sequence[Sequence[str] | str],
                 grids: Sequence[Sequence[ArrayLike] | ArrayLike | None], *, sqrt_beta: float | None = None,
                 s_lo: float | None = None, s_hi: float | None = None, margin: str | float = "lipschitz",
                 monotone: bool = False, outside: tuple[float, float] = (-np.inf, np.inf),
                 multipliers: tuple[str, str] | None = None, clip: tuple[float, float] | None = None,
                 residual: bool = False) -> None:
        if len(on) != len(gps) or len(grids) != len(gps):
            raise ValueError(f"give one entry of on and grids per GP ({len(gps)}), got {len(on)} and {len(grids)}")
        if sqrt_beta is not None:
            s_lo = s_hi = sqrt_beta
        if s_lo is None or s_hi is None:
            raise ValueError("give sqrt_beta, or both s_lo and s_hi")
        _check_levels(s_lo, s_hi)
        if multipliers is not None:
            if not (isinstance(multipliers, (tuple, list)) and len(multipliers) == 2
                    and all(isinstance(v, str) and v.isidentifier() for v in multipliers)):
                raise ValueError(f"multipliers must be two parameter names (lower, upper), got {multipliers!r}")
            multipliers = (multipliers[0], multipliers[1])
        self.multipliers = multipliers
        if clip is not None:
            try:
                clip = (float(clip[0]), float(clip[1]))
            except (TypeError, ValueError, IndexError):
                raise ValueError(f"clip must be a pair (lo, hi) of numbers, got {clip!r}") from None
            if not clip[0] <= clip[1]:
                raise ValueError(f"clip must have lo <= hi, got {clip}")
        self.clip = clip
        if residual and (clip is not None or monotone):
            raise ValueError("residual tables take neither clip nor monotone")
        self.residual = bool(residual)
        if isinstance(margin, str):
            if margin != "lipschitz":
                raise ValueError(f"margin must be 'lipschitz' or a number, got {margin!r}")
        elif not (math.isfinite(float(margin)) and float(margin) >= 0):
            raise ValueError(f"margin must be >= 0, got {margin}")
        self.s_lo, self.s_hi = float(s_lo), float(s_hi)
        self.margin, self.monotone, self.outside = margin, monotone, outside
        self.parts: list = []
        for k, (gp, coords, grid) in enumerate(zip(gps, on, grids)):
            if not isinstance(gp, GaussianProcess):
                try:
                    lo, hi = (float(v) for v in gp)  # type: ignore[union-attr]
                except (TypeError, ValueError):
                    raise TypeError(f"disturbance {k}: expected a GaussianProcess or a (lo, hi) pair") from None
                self.parts.append((lo, hi))
                continue
            coords = [coords] if _single_coord(coords) else list(coords)
            axes = [grid] if all(np.ndim(v) == 0 for v in grid) else list(grid)  # type: ignore[union-attr]
            if len(axes) != len(coords):
                raise ValueError(f"disturbance {k}: {len(coords)} coordinates but {len(axes)} grid axes")
            self.parts.append((coords, GridPosterior(gp, axes)))
        self._prev: list | None = None
        self._last: tuple | None = None  # (what the last update was made of, its bounds)

    @one_blas_thread
    def update(self, t: float | None = None, *, s_lo: float | None = None, s_hi: float | None = None) -> GridBounds:
        """Bounds from the GPs' current observations (at time ``t`` for time-varying GPs), at the
        levels ``s_lo`` / ``s_hi`` (default: the constructor's)."""
        s_lo = self.s_lo if s_lo is None else s_lo
        s_hi = self.s_hi if s_hi is None else s_hi
        _check_levels(s_lo, s_hi)
        if self.monotone and (s_lo, s_hi) != (self.s_lo, self.s_hi):
            raise ValueError("monotone=True intersects rebuilds at the same levels: s_lo / s_hi cannot change")
        s_lo, s_hi = float(s_lo), float(s_hi)
        # nothing changed since the last call (no observation, no refit, same time and levels):
        # the same tables (control loops ask again at every candidate / piece)
        key = (t, s_lo, s_hi, tuple((part[1].gp.version, part[1].gp.n_observations) for part in self.parts
                                    if isinstance(part[1], GridPosterior)))
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        comps, raw = [], []
        for k, part in enumerate(self.parts):
            if not isinstance(part[1], GridPosterior):
                raw.append(None)
                comps.append(part)
                continue
            coords, post = part
            mu, sd = post.update(t, mean=not self.residual)  # (residual tables: sigma alone)
            if self.margin == "lipschitz":
                half = post.half_cells
                dm = float((post.gp.lipschitz_slope()[: half.size] * half).sum())
                if self.residual:  # sigma alone: its Lipschitz constants times the level
                    m_lo, m_hi = s_lo * dm, s_hi * dm
                else:
                    m_lo = lipschitz_margin(post.gp, post.axes, s_lo, s_lo, half)
                    m_hi = m_lo if s_hi == s_lo else lipschitz_margin(post.gp, post.axes, s_hi, s_hi, half)
            else:
                m_lo = m_hi = float(self.margin)
                dm = 0.0
            if self.residual:
                lo, hi = -s_lo * sd - m_lo, s_hi * sd + m_hi
            else:
                lo, hi = mu - s_lo * sd - m_lo, mu + s_hi * sd + m_hi
            keep_lo = keep_hi = np.ones(lo.shape, dtype=bool)
            if self.clip is not None:  # the function is known to lie in [clip]: intersect (sound)
                keep_lo, keep_hi = lo >= self.clip[0], hi <= self.clip[1]
                lo, hi = np.clip(lo, self.clip[0], None), np.clip(hi, None, self.clip[1])
            if self.monotone and self._prev is not None:
                plo, phi = self._prev[k]
                keep_lo, keep_hi = keep_lo & (lo >= plo), keep_hi & (hi <= phi)  # where the new values stand
                lo, hi = np.maximum(lo, plo), np.minimum(hi, phi)
            raw.append((lo, hi))
            slopes: dict = {}
            if self.multipliers is not None:
                zero = np.zeros(lo.shape)
                for name, dlo, dhi in ((self.multipliers[0], np.where(keep_lo, -sd - dm, 0.0), zero),
                                       (self.multipliers[1], zero, np.where(keep_hi, sd + dm, 0.0))):
                    a, b = slopes.get(name, (zero, zero))
                    slopes[name] = (a + dlo, b + dhi)
            comps.append(GridTable(coords, post.axes, lo, hi, outside=self.outside, slopes=slopes or None))
        self._prev = raw
        out = GridBounds(comps)
        self._last = (key, out)
        return out


def _check_levels(s_lo: object, s_hi: object) -> None:
    for name, v in (("s_lo", s_lo), ("s_hi", s_hi)):
        if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {v}")


def grid_bounds(gps: Sequence[GaussianProcess | tuple[float, float]], on: Sequence[Sequence[str] | str],
                grids: Sequence[Sequence[ArrayLike] | ArrayLike | None], *, t: float | None = None,
                **kw) -> GridBounds:
    """One-shot :class:`GPBounds` (see there for the arguments)."""
    return GPBounds(gps, on, grids, **kw).update(t)


def sampled_box_bounds(gp: GaussianProcess, lower: ArrayLike, upper: ArrayLike, samples: int = 11,
                       sqrt_beta: float = 3.0, t: float | None = None) -> tuple[float, float]:
    """The case-study codes' box bound (ch. 3.4.1): min / max of ``mu -/+ sqrt_beta sigma`` at
    ``samples`` points per dimension over the box. Not sound between samples; for comparison."""
    lo = np.atleast_1d(np.asarray(lower, dtype=np.float64))
    hi = np.atleast_1d(np.asarray(upper, dtype=np.float64))
    axes = [np.linspace(a, b, samples) for a, b in zip(lo, hi)]
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, lo.size)
    mu, sd = gp.predict(mesh, t=t)
    return float((mu - sqrt_beta * sd).min()), float((mu + sqrt_beta * sd).max())


# ---------------------------------------------------------------------- probability levels

def z_scores(levels: Sequence[float]) -> F64:
    """Two-sided normal z-scores of probability levels rho (strictly increasing, in (0, 1)):
    ``P(|Z| <= z) = rho``, so ``[mu - z sigma, mu + z sigma]`` holds with probability rho."""
    r = np.asarray(levels, dtype=np.float64)
    if r.ndim != 1 or r.size == 0 or not np.all((r > 0) & (r < 1)):
        raise ValueError(f"levels must be probabilities in (0, 1), got {levels}")
    if np.any(np.diff(r) <= 0):
        raise ValueError(f"levels must be strictly increasing, got {list(levels)}")
    return ndtri(0.5 + 0.5 * r)


def nested_bounds(gps: Sequence[GaussianProcess | tuple[float, float]], on, grids, levels: Sequence[float],
                  **kw) -> list[GridBounds]:
    """One :class:`GridBounds` per probability level (Assumption 6): nested, and checked to be."""
    zs = z_scores(levels)
    out = [grid_bounds(gps, on, grids, sqrt_beta=float(z), **kw) for z in zs]  # one GridBounds per level
    for a, b in zip(out, out[1:]):
        for ca, cb in zip(a.components, b.components):
            if isinstance(ca, GridTable) and not (np.all(cb.lower <= ca.lower) and np.all(ca.upper <= cb.upper)):
                raise ValueError("bounds for increasing levels are not nested")  # pragma: no cover - by construction
    return out


def asymmetric_probability(s_lo: float, s_hi: float) -> float:
    """P(mu - s_lo sigma <= g <= mu + s_hi sigma) = Phi(s_hi) - Phi(-s_lo) (chapter 4)."""
    if s_lo < 0 or s_hi < 0:
        raise ValueError("s_lo and s_hi must be >= 0")
    return float(ndtr(s_hi) - ndtr(-s_lo))
