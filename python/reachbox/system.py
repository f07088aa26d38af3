"""Traced systems ``x' = f(x, u, w, t)``: point evaluation, box tubes (Theorems 1 and 5) and
true-system simulation, all on one Rust tape."""

from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass, fields
from typing import Any, Callable, Collection, Iterator, Literal, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _core
from .bounds import ConstantBounds, GridBounds, as_bounds
from .box import Box
from .long_calls import (RESULT_UNCHECKED, Progress, Record, check_result_size, note_partial_out, progress_reporter,
                         record_code)
from .trace import TracedModel, trace

__all__ = ["System", "PreparedReach", "SENSITIVITY_WRT", "Tube", "TubeBatch", "Method", "DisturbanceMode", "EmbeddingKind", "METHODS", "DISTURBANCE_MODES",
           "EMBEDDINGS", "theorem"]

# The engine owns the option names and checks them (its message names the argument and lists the
# names); these are their static types for type checkers (a test keeps them equal to the engine's).
Method = Literal["rk4", "euler", "validated"]
DisturbanceMode = Literal["face", "box"]
EmbeddingKind = Literal["natural", "mixed-jacobian", "both"]
EMBEDDINGS: tuple[str, ...] = ("natural", "mixed-jacobian", "both")
METHODS: tuple[str, ...] = tuple(_core.METHODS)
DISTURBANCE_MODES: tuple[str, ...] = tuple(_core.DISTURBANCE_MODES)


def theorem(disturbance: DisturbanceMode, claim: Literal["reach", "invariance"] = "reach") -> str:
    """The thesis theorem a disturbance mode stands for: for tubes ``"box"`` is Theorem 1 and
    ``"face"`` Theorem 5, for forward invariance Theorem 3 and Theorem 6."""
    try:
        return _core.DISTURBANCE_MODES[disturbance][claim]
    except (KeyError, TypeError):
        raise ValueError(f"unknown disturbance {disturbance!r} or claim {claim!r}: expected one of "
                         f"{', '.join(map(repr, DISTURBANCE_MODES))} and 'reach' or 'invariance'") from None

F64 = NDArray[np.float64]
#: the default ``record`` (tested by identity on the hot path, then by value)
_ALL: Any = "all"


def _count(v: Any, name: str, minimum: int = 0) -> int:
    if type(v) is int and v >= minimum:  # the common case first: reach is called in control loops
        return v
    if isinstance(v, bool) or not isinstance(v, (numbers.Integral, np.integer)):
        raise TypeError(f"{name} must be an integer, got {type(v).__name__}")
    if int(v) < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {v}")
    return int(v)


def _positive(v: Any, name: str) -> float:
    if type(v) is float and 0.0 < v < math.inf:
        return v
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number, got {type(v).__name__}") from None
    if not (np.isfinite(x) and x > 0):
        raise ValueError(f"{name} must be a positive finite number, got {v}")
    return x


def _finite(v: Any, name: str) -> float:
    if type(v) is float and -math.inf < v < math.inf:
        return v
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number, got {type(v).__name__}") from None
    if not np.isfinite(x):
        raise ValueError(f"{name} must be finite, got {v}")
    return x


def _float_array(v: Any, name: str) -> F64:
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise TypeError(f"{name} must be an array of numbers: {e}") from None
    if not np.isfinite(a).all():  # one pass in the common case; tell NaN from inf only on error
        raise ValueError(f"{name} contains NaN" if np.isnan(a).any() else f"{name} must be finite")
    return a


def _spec(dt: Any, steps: Any, substeps: Any, t0: Any, inflate: Any) -> tuple[float, int, int, float]:
    """The checked step schedule of a tube: (dt, steps, substeps, t0); inflate must be a bool."""
    if not isinstance(inflate, (bool, np.bool_)):
        raise TypeError(f"inflate must be True or False, got {type(inflate).__name__}")
    return _positive(dt, "dt"), _count(steps, "steps"), _count(substeps, "substeps"), _finite(t0, "t0")


def _hold(hold: Any, steps: int) -> int:
    """The checked move length of a sensitivity call: an integer >= 1 dividing ``steps``."""
    if not isinstance(hold, (int, np.integer)) or isinstance(hold, bool) or hold < 1 or steps % hold:
        raise ValueError(f"hold must be an integer >= 1 dividing steps = {steps}, got {hold!r}")
    return int(hold)


def _schedule(v: Any, k: int, steps: int, name: str, batch: bool) -> F64:
    """A point schedule as (R, rows, k): (k,) constant, (steps, k) zero-order hold, and with
    ``batch`` also (B, steps or 1, k) per problem."""
    a = _float_array(v, name)
    if a.ndim == 0 and k == 1:
        a = a.reshape(1)
    if a.ndim == 1:
        if a.shape[0] != k:
            raise ValueError(f"{name} has shape {a.shape}; expected ({k},) or ({steps}, {k})")
        return a.reshape(1, 1, k)
    if a.ndim == 2:
        if a.shape != (steps, k):
            raise ValueError(f"{name} has shape {a.shape}; expected ({k},) or ({steps}, {k})")
        return a.reshape(1, steps, k)
    if a.ndim == 3 and batch:
        if a.shape[2] != k or a.shape[1] not in (1, steps):
            raise ValueError(f"{name} has shape {a.shape}; expected (B, {steps} or 1, {k})")
        return a
    raise ValueError(f"{name} has shape {a.shape}; expected ({k},) or ({steps}, {k})" + (
        f" or (B, {steps} or 1, {k})" if batch else ""))


def _float64_pair(v: Any) -> bool:
    """Is ``v`` a tuple of two float64 ndarrays of one shape (a control loop's box ends or interval
    inputs, passed to the engine as they are: it checks them finite and ordered in one pass)?"""
    return (type(v) is tuple and len(v) == 2 and type(v[0]) is np.ndarray and type(v[1]) is np.ndarray
            and v[0].dtype == np.float64 and v[1].dtype == np.float64 and v[0].shape == v[1].shape)


def _input_intervals(u: Any, m: int, steps: int, batch: bool = False) -> tuple[F64, F64]:
    """Inputs as (lo, hi) schedules: a point / sequence, a Box, or a tuple (lo, hi) of arrays."""
    if type(u) is np.ndarray and u.dtype == np.float64 and (
            u.shape == (m,) or u.shape == (steps, m) or (batch and u.ndim == 3 and u.shape[2] == m and u.shape[1] in (1, steps))):
        # the control-loop cases, a float64 point or schedule, without the general checks' numpy
        # calls: the engine checks finiteness in one pass and names u as these checks do
        a = u.reshape(1, 1, m) if u.ndim == 1 else u.reshape(1, steps, m) if u.ndim == 2 else u
        return a, a
    if not batch and _float64_pair(u) and u[0].shape in ((m,), (steps, m)):
        # an interval schedule of float64 arrays (a held law's widened inputs): finite and ordered
        # is checked in the engine too, in one pass
        rows = 1 if u[0].ndim == 1 else steps
        return u[0].reshape(1, rows, m), u[1].reshape(1, rows, m)
    if u is None:
        if m:
            raise ValueError(f"u is required: the model has m = {m} inputs")
        z = np.zeros((1, 1, 0))
        return z, z
    if isinstance(u, Box):
        u = (u.lower, u.upper)
    if isinstance(u, tuple) and len(u) == 2 and all(np.ndim(x) >= 1 for x in u):
        lo = _schedule(u[0], m, steps, "u lower", batch)
        hi = _schedule(u[1], m, steps, "u upper", batch)
        if lo.shape != hi.shape:
            raise ValueError(f"u lower and upper differ in shape ({lo.shape} vs {hi.shape})")
        if (lo > hi).any():
            raise ValueError("u: lower end above upper end")
        return lo, hi
    a = _schedule(u, m, steps, "u", batch)
    return a, a


#: what ``reach(..., sensitivity=...)`` can differentiate with respect to
SENSITIVITY_WRT = ("u", "x0", "params")


def _sensitivity_wrt(sensitivity: Any) -> frozenset[str]:
    """The derivatives asked for: True is all of :data:`SENSITIVITY_WRT`; a collection of those
    names must include "u" (the inputs' directions are always carried)."""
    if sensitivity is True:
        return frozenset(SENSITIVITY_WRT)
    if isinstance(sensitivity, str) or not isinstance(sensitivity, (tuple, list, set, frozenset)):
        raise TypeError("sensitivity must be True, False or a collection of names from "
                        f"{SENSITIVITY_WRT}, got {sensitivity!r}")
    wrt = frozenset(sensitivity)
    unknown = sorted(str(v) for v in wrt - set(SENSITIVITY_WRT))
    if unknown:
        raise ValueError(f"sensitivity: unknown names {unknown}; expected names from {SENSITIVITY_WRT}")
    if "u" not in wrt:
        raise ValueError("sensitivity: the names must include 'u' (the inputs' derivatives are always computed)")
    return wrt


class _Params:
    def __init__(self, names: tuple[str, ...], defaults: tuple[float | None, ...]) -> None:
        self.names = names
        self.values: dict[str, float | None] = dict(zip(names, defaults))

    def update(self, values: Mapping[str, Any]) -> None:
        self._vector = None
        for k, v in values.items():
            if k not in self.values:
                known = ", ".join(self.names) or "none"
                raise ValueError(f"unknown parameter {k!r} (the model's parameters: {known})")
            self.values[k] = _finite(v, f"parameter {k!r}")

    def assign(self, names: tuple[str, ...], values: F64) -> None:
        """Set the parameters ``names`` to ``values`` (an array in that order) at once: what a
        control loop does at every new data version (the vector is written by index, the index
        of a tuple of names worked out once)."""
        index = self.__dict__.setdefault("_index", {})
        idx = index.get(names)
        if idx is None:
            pos = {k: i for i, k in enumerate(self.names)}
            unknown = [k for k in names if k not in pos]
            if unknown:
                known = ", ".join(self.names) or "none"
                raise ValueError(f"unknown parameter {unknown[0]!r} (the model's parameters: {known})")
            idx = index[names] = np.array([pos[k] for k in names], dtype=np.intp)
        vals = np.asarray(values, dtype=np.float64)
        if vals.shape != (len(names),):
            raise ValueError(f"{len(names)} parameter values expected, got shape {vals.shape}")
        if not np.isfinite(vals).all():
            i = int(np.flatnonzero(~np.isfinite(vals))[0])
            raise ValueError(f"parameter {names[i]!r} must be finite, got {vals[i]}")
        self.values.update(zip(names, vals.tolist()))
        cached = getattr(self, "_vector", None)
        if cached is None:
            return
        vec = cached.copy()  # (a vector handed out earlier is read-only and stays as it was)
        vec[idx] = vals
        vec.setflags(write=False)
        self._vector = vec

    def vector(self, override: Mapping[str, Any] | None) -> F64:
        cached = getattr(self, "_vector", None)
        if not override and cached is not None:
            return cached
        vals = dict(self.values)
        if override:
            tmp = _Params(self.names, tuple(vals[k] for k in self.names))
            tmp.update(override)
            vals = tmp.values
        missing = [k for k in self.names if vals[k] is None]
        if missing:
            raise ValueError(
                f"parameter {missing[0]!r} has no value: pass params={{{missing[0]!r}: ...}} or call set_params"
            )
        vec = np.asarray([vals[k] for k in self.names], dtype=np.float64)
        if not override:
            vec.setflags(write=False)
            self._vector = vec
        return vec


@dataclass(frozen=True)
class _TubeFields:
    lower: F64
    upper: F64
    times: F64
    inner_lower: F64
    inner_upper: F64
    inner_times: F64
    method: Method
    disturbance: DisturbanceMode
    #: the integration step (0..steps) of each row, at ``times`` (0, 1, ..., steps unless
    #: ``record`` kept fewer)
    sample_steps: NDArray[np.int64] | None = None
    #: ``"natural"``, ``"mixed-jacobian"`` or ``"both"`` (see :meth:`System.reach`)
    embedding: str = "natural"
    #: the reference trajectory x_r (steps + 1, n) of a mixed-Jacobian tube (None otherwise)
    reference: F64 | None = None
    #: with ``reach(..., sensitivity=True)``: derivatives of the box ends, (steps + 1, n, steps, m)
    #: w.r.t. the input values, (steps + 1, n, 2n) w.r.t. the initial ends (lower0, then upper0),
    #: (steps + 1, n, len(param_names)) w.r.t. the model's parameters, then the bound tables'
    #: slope parameters (e.g. the multipliers beta of ``mean -/+ beta std``, see rb.GridTable)
    dlower_du: F64 | None = None
    dupper_du: F64 | None = None
    dlower_dx0: F64 | None = None
    dupper_dx0: F64 | None = None
    dlower_dparams: F64 | None = None
    dupper_dparams: F64 | None = None
    param_names: tuple[str, ...] = ()
    #: ``method="validated"``: the hull of the boxes over each whole step, (steps, n) (rows as
    #: the inner boxes' when ``record`` keeps fewer): between two samples every true trajectory
    #: is inside it, so obstacle checks between samples are exact. None for other methods.
    step_lower: F64 | None = None
    step_upper: F64 | None = None


@functools.lru_cache(maxsize=128)
def _sample_times(t0: float, dt: float, steps: int, substeps: int, record: int = 1) -> tuple[F64, F64, Any]:
    """Sample and inner-box times and the steps kept (None: all), shared (read-only) by the tubes
    of the same schedule."""
    at = np.arange(steps + 1) if record == 1 else np.asarray(_core.recorded_steps(steps, record), dtype=np.int64)
    times = t0 + dt * at
    # (the inner boxes of a step go with the sample that ends it)
    inner_steps = at[at >= 1] - 1
    if substeps:
        inner = t0 + dt * inner_steps[:, None] + dt / (substeps + 1) * np.arange(1, substeps + 1)[None, :]
    else:
        inner = np.empty((inner_steps.size, 0))
    for a in (times, inner, at):
        a.setflags(write=False)
    return times, inner, at


def _tube_times(t0: float, dt: float, steps: int, substeps: int, record: int = 1) -> tuple[F64, F64, Any]:
    if steps * (substeps + 1) <= 100_000:
        return _sample_times(t0, dt, steps, substeps, record)
    return _sample_times.__wrapped__(t0, dt, steps, substeps, record)


def _tube_bytes(b: int, n: int, times: F64, inner_times: F64) -> int:
    """Bytes of the result arrays of b tubes (both ends) holding the samples ``times`` and the
    inner boxes ``inner_times`` (steps kept, substeps)."""
    return 16 * b * n * (times.shape[0] + inner_times.size)


@dataclass(frozen=True)
class Tube(_TubeFields):
    """Boxes over time: ``lower[k]``, ``upper[k]`` at ``times[k]`` (shape (steps + 1, n)), and with
    ``substeps`` the boxes between samples, ``inner_lower`` / ``inner_upper`` (steps, substeps, n),
    at ``inner_times`` (steps, substeps)."""

    @property
    def steps(self) -> int:
        """Integration steps of the tube (its rows minus one, unless ``record`` kept fewer)."""
        if self.sample_steps is not None:
            return int(self.sample_steps[-1])
        return int(self.lower.shape[0] - 1)

    @property
    def final(self) -> Box:
        return Box(self.lower[-1], self.upper[-1])

    def box(self, k: int) -> Box:
        return Box(self.lower[k], self.upper[k])

    def __len__(self) -> int:
        return int(self.lower.shape[0])

    def __iter__(self) -> Iterator[Box]:
        for k in range(len(self)):
            yield self.box(k)

    def dense(self) -> tuple[F64, F64, F64]:
        """All boxes held in time order, sample and inner: (times, lower, upper)."""
        n = self.lower.shape[1]
        s = self.inner_lower.shape[1] if self.inner_lower.ndim == 3 else 0
        if s == 0:
            return self.times, self.lower, self.upper
        # every sample but the initial one comes after the inner boxes of the step it ends
        first = 1 if self.sample_steps is None or (self.sample_steps.size and self.sample_steps[0] == 0) else 0
        body_lo = np.concatenate([self.inner_lower, self.lower[first:, None, :]], axis=1)
        body_hi = np.concatenate([self.inner_upper, self.upper[first:, None, :]], axis=1)
        body_t = np.concatenate([self.inner_times, self.times[first:, None]], axis=1)
        head = slice(0, first)
        lo = np.concatenate([self.lower[head], body_lo.reshape(-1, n)])
        hi = np.concatenate([self.upper[head], body_hi.reshape(-1, n)])
        t = np.concatenate([self.times[head], body_t.reshape(-1)])
        return t, lo, hi

    def escape(self, trajectories: ArrayLike) -> float:
        """Largest distance by which sampled trajectories (shape (..., steps + 1, n), sampled at
        ``times``) leave the tube; 0.0 when all are inside."""
        x = np.asarray(trajectories, dtype=np.float64)
        if x.shape[-2:] != self.lower.shape:
            raise ValueError(f"trajectories must have trailing shape {self.lower.shape}, got {x.shape}")
        out = np.maximum(self.lower - x, x - self.upper)
        return float(max(0.0, np.max(out))) if out.size else 0.0


@dataclass(frozen=True)
class TubeBatch(_TubeFields):
    """B tubes: ``lower`` / ``upper`` of shape (B, steps + 1, n); ``batch[i]`` is a :class:`Tube`."""

    def __len__(self) -> int:
        return int(self.lower.shape[0])

    def __getitem__(self, i: int) -> Tube:
        tube = _built(Tube, self.lower[i], self.upper[i], self.times, self.inner_lower[i], self.inner_upper[i],
                      self.inner_times, self.method, self.disturbance, self.sample_steps)
        if self.step_lower is not None:
            tube.__dict__["step_lower"], tube.__dict__["step_upper"] = self.step_lower[i], self.step_upper[i]
        return tube

    def __iter__(self) -> Iterator[Tube]:
        for i in range(len(self)):
            yield self[i]


_TUBE_FIELDS = tuple(f.name for f in fields(_TubeFields))


def _built(cls: type, *values: Any) -> Any:
    """A Tube / TubeBatch from already validated arrays, without the frozen dataclass's
    field-by-field __init__ (a tenth of a short tube's call)."""
    obj = object.__new__(cls)
    obj.__dict__.update(zip(_TUBE_FIELDS, values))
    return obj


def _bounds_list(w: Any, p: int, count: int) -> list["_core.Bounds"]:
    if isinstance(w, list) and w and not all(isinstance(v, numbers.Real) for v in w):
        if len(w) != count:
            raise ValueError(f"w: give one bounds object or one per problem ({count}), got {len(w)}")
        return [as_bounds(v, p, f"w[{i}]")._core for i, v in enumerate(w)]
    return [as_bounds(w, p)._core]


class PreparedReach:
    """A prepared :meth:`System.reach` (see :meth:`System.prepare`): ``step(lower, upper, u)``
    returns the :class:`Tube` from the box ``[lower, upper]`` (arrays (n,)) with the inputs ``u``
    (a point (m,), a zero-order-hold schedule (steps, m), or an interval as for ``reach``);
    ``step.boxes(lower, upper, u, out=(L, U))`` only its boxes, the fastest call."""

    def __init__(self, system: "System", *, dt: float, steps: int, w: Any, method: Method,
                 disturbance: DisturbanceMode, substeps: int, t0: float, inflate: bool,
                 params: Mapping[str, float] | None, record: Record = "all") -> None:
        self.system = system
        self.dt, self.steps, self.substeps, self.t0 = _spec(dt, steps, substeps, t0, inflate)
        self.method, self.disturbance = method, disturbance
        self._n, self._m = system.n, system.m
        code = record_code(record)
        self._times = _tube_times(self.t0, self.dt, self.steps, self.substeps, code)
        check_result_size(_tube_bytes(1, system.n, *self._times[:2]), "prepare")
        self._core = system._tape.prepare(as_bounds(w, system.p)._core, system._params.vector(params), self.dt,
                                          self.steps, self.substeps, method, disturbance, self.t0, bool(inflate), code)

    def __repr__(self) -> str:
        return (f"PreparedReach({self.system.name!r}, dt={self.dt}, steps={self.steps}, method={self.method!r}, "
                f"disturbance={self.disturbance!r})")

    def __call__(self, lower: ArrayLike, upper: ArrayLike, u: Any = None) -> Tube:
        try:
            # float64 arrays go straight to the engine, which checks them (TypeError otherwise)
            L, U, IL, IU = self._core(lower, upper, u, u)
        except TypeError:
            L, U, IL, IU = self._core(*self._arguments(lower, upper, u))
        times, inner_t, kept = self._times
        return _built(Tube, L, U, times, IL, IU, inner_t, self.method, self.disturbance, kept)

    def boxes(self, lower: ArrayLike, upper: ArrayLike, u: Any = None, *,
              out: tuple[F64, F64] | None = None) -> tuple[F64, F64]:
        """The tube's boxes at its recorded times only, ``(lower, upper)`` arrays (rows, n), the
        same values as ``self(lower, upper, u).lower`` / ``.upper`` without building a
        :class:`Tube`: the fast path of a control loop (the inner boxes of ``substeps`` are
        computed but not returned; call the object for them). ``out=(L, U)`` writes into two
        preallocated float64 C-contiguous writeable arrays of that shape and returns them."""
        if out is None:
            try:
                return self._core.boxes(lower, upper, u, u)
            except TypeError:
                return self._core.boxes(*self._arguments(lower, upper, u))
        try:
            out_lower, out_upper = out
        except (TypeError, ValueError):
            raise TypeError("out must be a pair (lower, upper) of float64 arrays") from None
        try:
            return self._core.boxes(lower, upper, u, u, out_lower, out_upper)
        except TypeError:
            for a, name in ((out_lower, "out[0]"), (out_upper, "out[1]")):
                if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.ndim == 2):
                    raise TypeError(f"{name} must be a 2-D float64 numpy array, got {type(a).__name__}") from None
            return self._core.boxes(*self._arguments(lower, upper, u), out_lower, out_upper)

    def _arguments(self, lower: Any, upper: Any, u: Any) -> tuple[F64, F64, F64, F64]:
        """The box and inputs as the engine takes them (float64 arrays; inputs as intervals)."""
        n = self._n
        lower, upper = _float_array(lower, "lower"), _float_array(upper, "upper")
        if lower.shape != (n,):
            raise ValueError(f"lower must have shape ({n},), got {lower.shape}")
        if upper.shape != (n,):
            raise ValueError(f"upper must have shape ({n},), got {upper.shape}")
        ul, uh = _input_intervals(u, self._m, self.steps)
        return lower, upper, ul[0], uh[0]


class System:
    """A continuous-time system ``x' = f(x, u, w, t)`` with n states, m inputs, p disturbances.

    ``f`` is traced once (see :mod:`reachbox.trace`) into a Rust tape; afterwards ``f`` is never
    called again, so it must not branch on its arguments. ``f`` may read named parameters
    (:func:`reachbox.param`) whose values can change without re-tracing.
    """

    def __init__(self, f: Callable[..., Any], n: int, m: int = 0, p: int = 0, *, name: str | None = None,
                 params: Mapping[str, float] | None = None) -> None:
        n = _count(n, "n", 1)
        m = _count(m, "m")
        p = _count(p, "p")
        self.traced: TracedModel = trace(f, n, m, p)
        self._tape = self.traced.compile()
        self._params = _Params(self.traced.param_names, self.traced.param_defaults)
        if params:
            self._params.update(params)
        self.name = name or getattr(f, "__name__", "system")

    def __getstate__(self) -> dict:
        # the compiled tape is rebuilt from the traced wire format (f itself is not kept)
        return {"traced": self.traced, "params": self.params, "name": self.name}

    def __setstate__(self, state: dict) -> None:
        self.traced = state["traced"]
        self._tape = self.traced.compile()
        self._params = _Params(self.traced.param_names, self.traced.param_defaults)
        self._params.values.update(state["params"])
        self.name = state["name"]

    @property
    def n(self) -> int:
        return self._tape.n

    @property
    def m(self) -> int:
        return self._tape.m

    @property
    def p(self) -> int:
        return self._tape.p

    @property
    def params(self) -> dict[str, float | None]:
        """Current parameter values (a copy)."""
        return dict(self._params.values)

    def set_params(self, **values: float) -> None:
        """Set parameter values (no re-tracing)."""
        self._params.update(values)

    def __repr__(self) -> str:
        return f"System({self.name!r}, n={self.n}, m={self.m}, p={self.p}, ops={len(self._tape)})"

    # ------------------------------------------------------------------ point evaluation

    def eval(self, x: ArrayLike, u: ArrayLike | None = None, w: ArrayLike | None = None, t: ArrayLike = 0.0,
             *, params: Mapping[str, float] | None = None) -> F64:
        """``f(x, u, w, t)`` at points; x (..., n), u (..., m), w (..., p), t (...) broadcast over
        their leading axes. Returns (..., n)."""
        xa, ua, wa = (_float_array(np.zeros(0) if v is None else v, name) for v, name in self._required(x, u, w, "x", "u", "w"))
        lead, (xr, ur, wr), tr = self._rows([("x", xa, self.n), ("u", ua, self.m), ("w", wa, self.p)], t)
        out = self._tape.eval_point(xr, ur, wr, tr, self._params.vector(params))
        return out.reshape(lead + (self.n,))

    def _required(self, x: Any, u: Any, w: Any, *names: str) -> list[tuple[Any, str]]:
        if u is None and self.m:
            raise ValueError(f"{names[1]} is required: the model has m = {self.m} inputs")
        if w is None and self.p:
            raise ValueError(f"{names[2]} is required: the model has p = {self.p} disturbances")
        return list(zip((x, u, w), names))

    def _rows(self, parts: list[tuple[str, F64, int]], t: Any) -> tuple[tuple[int, ...], list[F64], F64]:
        """Arrays (..., k) and times (...) broadcast over their leading axes and flattened to rows:
        (leading shape, [(rows, k) arrays], (rows,) times)."""
        ta = _float_array(t, "t")
        for name, a, k in parts:
            if a.ndim == 0 or a.shape[-1] != k:
                raise ValueError(f"{name} must have a last axis of length {k}, got shape {a.shape}")
        try:
            lead = np.broadcast_shapes(*(a.shape[:-1] for _, a, _ in parts), ta.shape)
        except ValueError:
            shapes = ", ".join(f"{name} {a.shape}" for name, a, _ in parts)
            raise ValueError(f"cannot broadcast {shapes}, t {ta.shape} over leading axes") from None
        rows = int(np.prod(lead))
        flat = [np.ascontiguousarray(np.broadcast_to(a, lead + (k,)).reshape(rows, k)) for _, a, k in parts]
        return lead, flat, np.ascontiguousarray(np.broadcast_to(ta, lead).reshape(rows))

    # ------------------------------------------------------------------ derivatives

    def jacobian(self, x: ArrayLike, u: ArrayLike | None = None, w: ArrayLike | None = None, t: ArrayLike = 0.0,
                 *, params: Mapping[str, float] | None = None) -> tuple[F64, F64, F64]:
        """Point Jacobians ``(df/dx, df/du, df/dw)`` of shapes (..., n, n), (..., n, m), (..., n, p),
        exact (forward mode through the tape), broadcasting over leading axes like :meth:`eval`.

        At a kink one one-sided derivative is returned: ``abs`` at 0 has slope +1, ``minimum`` /
        ``maximum`` (and ``clip``) at a tie take the derivative of their first operand. A point
        where the model is undefined (NaN) raises ``ValueError``."""
        parts = [(name, _float_array(np.zeros(0) if v is None else v, name), k)
                 for (v, name), k in zip(self._required(x, u, w, "x", "u", "w"), (self.n, self.m, self.p))]
        lead, flat, tr = self._rows(parts, t)
        jac = self._tape.jacobian(np.ascontiguousarray(np.concatenate(flat, axis=1)), tr, self._params.vector(params))
        return self._split_columns(jac.reshape(lead + jac.shape[1:]))

    def jacobian_bounds(self, X: Any, U: Any = None, W: Any = None, t: ArrayLike = 0.0, *,
                        params: Mapping[str, float] | None = None) -> tuple[tuple[F64, F64], ...]:
        """Enclosures of every partial derivative over boxes: ``(Mx, Mu, Mw)``, each a pair
        ``(lower, upper)`` of arrays (..., n, n), (..., n, m), (..., n, p) such that for every
        ``x in X, u in U, w in W`` the Jacobian lies between them (outward rounded; at kinks of
        abs / min / max the hull of the one-sided derivatives, so Clarke's generalized Jacobian is
        enclosed; across a pole the whole line).

        ``X`` is an :class:`rb.Box <reachbox.Box>` or a tuple ``(lower, upper)`` of arrays (..., n);
        ``U`` and ``W`` a point (..., m), a Box or such a tuple."""
        lead, lo, hi, tr = self._boxes(X, U, W, t)
        mlo, mhi = self._tape.jacobian_bounds(lo, hi, tr, self._params.vector(params))
        return self._split_pairs(mlo.reshape(lead + mlo.shape[1:]), mhi.reshape(lead + mhi.shape[1:]))

    def mixed_jacobian(self, X: Any, U: Any = None, W: Any = None, center: Any = None,
                       order: ArrayLike | None = None, t: ArrayLike = 0.0, *,
                       params: Mapping[str, float] | None = None) -> tuple[tuple[F64, F64], ...]:
        """The mixed Jacobian of thesis eqs. 7.17, 7.20-7.22 over boxes: ``(Mx, Mu, Mw)``, each a
        pair ``(lower, upper)`` as in :meth:`jacobian_bounds`, such that for every point ``z =
        (x, u, w)`` of the box ``f(z) - f(c) in Mx (x - cx) + Mu (u - cu) + Mw (w - cw)`` (eq. 7.26).

        The variables are the n + m + p entries of ``(x, u, w)``; ``order`` is a permutation of
        their indices (default natural). The column of variable ``order[k]`` encloses its partial
        over the box where the variables ``order[0..k]`` range over their intervals and the others
        sit at the centre. ``center`` is a tuple ``(cx, cu, cw)`` of points in the box (an entry
        None means that part's midpoint) or an array (..., n + m + p); default the midpoints."""
        lead, lo, hi, tr = self._boxes(X, U, W, t)
        c = self._center(center, lead, lo, hi)
        order = self._order(order)
        mlo, mhi, _, _ = self._tape.mixed_jacobian(lo, hi, c, order, tr, self._params.vector(params))
        return self._split_pairs(mlo.reshape(lead + mlo.shape[1:]), mhi.reshape(lead + mhi.shape[1:]))

    def _variable_name(self, j: int) -> str:
        return f"x[{j}]" if j < self.n else f"u[{j - self.n}]" if j < self.n + self.m else f"w[{j - self.n - self.m}]"

    def _boxes(self, X: Any, U: Any, W: Any, t: Any) -> tuple[tuple[int, ...], F64, F64, F64]:
        """Boxes over (x, u, w) as (leading shape, lower rows, upper rows, times)."""
        ends = []
        for (v, name), k in zip(self._required(X, U, W, "X", "U", "W"), (self.n, self.m, self.p)):
            if v is None:
                v = np.zeros(0)
            if name == "X" and not isinstance(v, (Box, tuple)):
                raise TypeError(f"X must be an rb.Box or a tuple (lower, upper) of arrays, got {type(v).__name__}")
            if isinstance(v, Box):
                v = (v.lower, v.upper)
            if isinstance(v, tuple):
                if len(v) != 2:
                    raise ValueError(f"{name} as a tuple must be (lower, upper), got {len(v)} entries")
                a, b = _float_array(v[0], f"{name} lower"), _float_array(v[1], f"{name} upper")
            else:
                a = b = _float_array(v, name)
            ends += [(f"{name} lower", a, k), (f"{name} upper", b, k)]
        lead, flat, tr = self._rows(ends, t)
        lo = np.ascontiguousarray(np.concatenate(flat[0::2], axis=1))
        hi = np.ascontiguousarray(np.concatenate(flat[1::2], axis=1))
        bad = np.argwhere(lo > hi)  # (NaN was refused by _float_array)
        if len(bad):
            r, j = bad[0]
            raise ValueError(f"{self._variable_name(j)}: lower {lo[r, j]} above upper {hi[r, j]}"
                             + (f" (box {r})" if len(lo) > 1 else ""))
        return lead, lo, hi, tr

    def _center(self, center: Any, lead: tuple[int, ...], lo: F64, hi: F64) -> F64:
        rows, vars_ = lo.shape
        mid = 0.5 * (lo + hi)
        if center is None:
            return np.ascontiguousarray(np.clip(mid, lo, hi))
        if isinstance(center, tuple):
            if len(center) != 3:
                raise ValueError(f"center as a tuple must be (cx, cu, cw), got {len(center)} entries")
            parts, at = [], 0
            for v, name, k in zip(center, ("cx", "cu", "cw"), (self.n, self.m, self.p)):
                parts.append(("center " + name, mid[:, at:at + k].reshape(lead + (k,)) if v is None
                              else _float_array(v, "center " + name), k))
                at += k
            try:
                _, flat, _ = self._rows(parts + [("box", lo.reshape(lead + (vars_,)), vars_)], 0.0)
            except ValueError as e:
                raise ValueError(f"center: {e}") from None
            c = np.concatenate(flat[:3], axis=1)
        else:
            a = _float_array(center, "center")
            if a.ndim == 0 or a.shape[-1] != vars_:
                raise ValueError(f"center must be a tuple (cx, cu, cw) or an array (..., {vars_}), got shape {a.shape}")
            try:
                c = np.broadcast_to(a, lead + (vars_,)).reshape(rows, vars_)
            except ValueError:
                raise ValueError(f"center of shape {a.shape} does not broadcast to the boxes' {lead + (vars_,)}") from None
        if c.shape != lo.shape:
            raise ValueError(f"center does not match the boxes: shape {c.shape} vs {lo.shape}")
        out = ~((lo <= c) & (c <= hi))
        if out.any():
            r, j = np.argwhere(out)[0]
            raise ValueError(f"center: {self._variable_name(j)} = {c[r, j]} lies outside the box "
                             f"[{lo[r, j]}, {hi[r, j]}]" + (f" (box {r})" if rows > 1 else ""))
        return np.ascontiguousarray(c, dtype=np.float64)

    def _order(self, order: Any) -> list[int]:
        vars_ = self.n + self.m + self.p
        if order is None:
            return list(range(vars_))
        try:
            a = np.asarray(order)
        except Exception:
            raise TypeError(f"order must be a sequence of integers, got {type(order).__name__}") from None
        if a.ndim != 1 or not (a.size == 0 or np.issubdtype(a.dtype, np.integer)):
            raise TypeError(f"order must be a 1-d sequence of integers, got {a.dtype} of shape {a.shape}")
        if sorted(a.tolist()) != list(range(vars_)):
            raise ValueError(f"order must be a permutation of 0..{vars_ - 1} (the n + m + p = {self.n} + {self.m} + "
                             f"{self.p} variables x, u, w), got {a.tolist()}")
        return [int(j) for j in a]

    def _split_columns(self, a: F64) -> tuple[F64, F64, F64]:
        n, m = self.n, self.m
        return a[..., :n], a[..., n:n + m], a[..., n + m:]

    def _split_pairs(self, lo: F64, hi: F64) -> tuple[tuple[F64, F64], ...]:
        return tuple(zip(self._split_columns(lo), self._split_columns(hi)))  # type: ignore[return-value]

    # ------------------------------------------------------------------ embedding

    def embedding(self, lower: ArrayLike, upper: ArrayLike, u: Any = None, w: Any = None,
                  disturbance: DisturbanceMode = "face", t: float = 0.0, *,
                  params: Mapping[str, float] | None = None) -> tuple[F64, F64]:
        """The embedding vector field at boxes (shape (n,) or (N, n)) with a constant point or
        interval input: returns (d_lower, d_upper) of the same shape."""
        lo = _float_array(lower, "lower")
        hi = _float_array(upper, "upper")
        if lo.shape != hi.shape or lo.shape[-1:] != (self.n,) or lo.ndim > 2:
            raise ValueError(f"lower and upper must both have shape (n,) or (N, n) with n = {self.n}")
        ul, uh = _input_intervals(u, self.m, 1)
        bounds = as_bounds(w, self.p)
        dl, dh = self._tape.embedding(np.ascontiguousarray(np.atleast_2d(lo)), np.ascontiguousarray(np.atleast_2d(hi)),
                                      ul[0, 0].copy(), uh[0, 0].copy(), bounds._core, self._params.vector(params),
                                      disturbance, _finite(t, "t"))
        return (dl[0], dh[0]) if lo.ndim == 1 else (dl, dh)

    # ------------------------------------------------------------------ tubes

    def reach(self, box: Box | tuple[ArrayLike, ArrayLike], u: Any = None, w: Any = None, *, dt: float, steps: int,
              method: Method = "rk4", disturbance: DisturbanceMode = "face", substeps: int = 0, t0: float = 0.0,
              inflate: bool = True, params: Mapping[str, float] | None = None,
              embedding: EmbeddingKind = "natural", reference: ArrayLike | None = None,
              feedback: ArrayLike | None = None, order: ArrayLike | None = None,
              sensitivity: bool | Collection[str] = False, hold: int = 1, record: Record = "all",
              progress: Progress = None, hints: _core.SlackHints | None = None) -> Tube:
        """Box tube from ``box`` over ``steps`` steps of ``dt``.

        ``disturbance="box"`` bounds w over the whole box (Theorem 1, eq. 2.7); ``"face"`` over
        each face (Theorem 5, eq. 2.38), never looser. ``u`` is a point (m,), a zero-order-hold
        sequence (steps, m), or an interval: ``rb.Box`` or a tuple ``(lo, hi)`` of such arrays.
        ``substeps=k`` splits each step into k + 1 micro-steps and keeps the k boxes between
        samples in ``inner_lower`` / ``inner_upper``.

        ``inflate`` (default True) widens every step outward by an estimate of its truncation
        error (RK4 against its embedded third-order pair plus a second difference of the field
        that detects kinks; for Euler twice its difference from Heun). Fixed-step RK4 loses its order where the
        embedding has kinks (an interval crossing 0 in a product or an abs, a min / max changing
        branch), and there the plain tube can miss a true trajectory by ~1e-7; the widening costs
        about 1e-6 of width at dt = 0.01. ``inflate=False`` gives the plain RK4 / Euler tube.

        ``method="validated"`` (here, also with ``embedding="mixed-jacobian"`` or ``"both"``, and in
        :meth:`reach_batch`) proves every box instead of estimating: each step's box and its hull over the whole step
        (``tube.step_lower`` / ``step_upper``) contain every true trajectory, in floating point, by
        a comparison argument checked over the step (see ``rust/core/src/integrate/validated.rs``;
        ``inflate`` is not used). Its boxes are wider than RK4's by O(dt^2) (about dt^2 |x''| / 2
        per unit time: 4e-5 at t = 1 for |x''| ~ 1 at dt = 0.01). A step the check cannot prove is halved (up to 4 times); past that the
        call raises a ValueError naming the step (a function not Lipschitz there: a square root
        or a division at 0, a pole of tan): never an unproven box. With the Jacobian-based
        embedding the proof is for the closed loop with ``x_r(t)`` linear between the reference's
        samples; its mixed Jacobian and disturbance bounds are taken over each step's hull, a loss
        of first order in the step where they change with the box (final widths at dt = 0.01
        against RK4's: < 1 % on the quadrotor and bicycle, 4 % on eq. 7.30, 10 % on an LQR loop
        whose tube grows 1.7x per 0.1 s; ``substeps`` halve it).

        ``embedding="mixed-jacobian"`` is the Jacobian-based embedding of thesis ch. 7.4 (eq. 7.27)
        around a reference trajectory x_r: on each face F of the box the field is ``f(c) + (Mx +
        Mu K)(F - x_r) + Mu (u - u_r) + Mw (W_F - w_r)`` with ``[Mx Mu Mw]`` the mixed Jacobian
        (:meth:`mixed_jacobian`, variables in ``order``) over the box, the inputs and the bounds,
        around ``c = (x_r, u_r, w_r)``; ``u_r`` is the midpoint of ``u``, ``w_r`` the midpoint of
        the bounds at x_r. ``feedback=K`` (m, n) closes the loop as eq. 7.29: the tube holds for
        the true system driven by **u = u_r + K (x - x_r(t))** (eq. 7.28's sign) with ``x_r(t)``
        linear between the samples of ``tube.reference`` (the reference the tube was computed
        with). ``reference`` is x_r(0) (n,), from which the nominal trajectory ``x_r' = f(x_r, u_r,
        w_r)`` is sampled with the tube's method and steps (default: from the box centre), or a
        whole trajectory (steps + 1, n). Eq. 7.30 is this with state-dependent bounds ``w``; eq. 7.41 is this
        on the model with the disturbance written as ``mean(x) + d`` and ``w`` the bounds of ``d``
        (``disturbance="box"`` bounds ``w`` over the whole box as the thesis does, ``"face"`` over
        each face, never looser). ``"both"`` intersects its field with the natural embedding's
        (with feedback, the natural one sees the inputs ``u + K (X - x_r)`` over the box).
        The tube is sound for any reference; one near the middle of the set keeps it tight.

        ``hints``: a :class:`reachbox.SlackHints` carried from call to call by a loop that
        computes similar validated tubes one after another (``method="validated"``, any
        embedding; e.g. a safety filter's certificates): each (micro-)step's proof starts from the
        slack and step halving the same step needed in the last call that used these hints, and
        leaves its own (``hints.checks``: the step checks the call made; on the ASIF's backup tubes
        about half of a cold tube's). What is proven does not change; the slack found does, so the
        boxes differ from a call without hints (or with other hints) by some of the slack: a few
        % of their widths at large steps of a stiff loop, either way (on the ASIF's tubes the
        hinted ones are the tighter).

        ``sensitivity=True`` (natural embedding, point inputs) also returns the derivatives of every
        box end: ``tube.dlower_du`` / ``dupper_du`` (steps + 1, n, steps, m) w.r.t. each held input
        value (a constant ``u`` counts as one value per step), ``dlower_dx0`` / ``dupper_dx0``
        (steps + 1, n, 2n) w.r.t. the initial ends (lower then upper), ``dlower_dparams`` /
        ``dupper_dparams`` (steps + 1, n, P) w.r.t. the parameters ``tube.param_names`` (the model's,
        then the slope parameters of the bound tables, e.g. GP multipliers ``beta_lo``): forward
        mode through the embedding and the integrator (inflate widening included), the derivative
        of the active branch where the embedding is piecewise smooth (at a kink, a one-sided one).
        The tube's values are the same bits as without. ``sensitivity=("u",)`` (or ``("u",
        "params")``, ``("u", "x0")``) computes only those: fewer directions, less work (the
        input-only derivatives of the icy-road tube cost about 5 % less than all); the attributes
        of the others are then None. ``hold=k`` (move blocking, k dividing
        ``steps``, ``u`` constant over each block of k steps) gives ``dlower_du`` / ``dupper_du``
        with respect to the held values instead, shape (steps + 1, n, steps // k, m), at about
        the cost of a tube with ``steps // k`` input values.

        ``record`` picks the boxes kept (natural embedding): ``"all"`` (default), ``"final"`` (the
        last box only), or k (every k-th box from the first, plus the last); a step's inner boxes
        are kept with the sample that ends it. The boxes kept are the same bits as in the full
        tube; ``tube.times`` and ``tube.sample_steps`` say which they are. A result above
        :func:`reachbox.result_limit` raises :class:`reachbox.ResultTooLarge` before anything is
        allocated. ``progress`` (True, or ``progress(done, total)``) reports the steps done; long
        calls stop at Ctrl-C (see :mod:`reachbox.long_calls`).
        """
        # (the default record object first: reach is called in control loops)
        if record is not _ALL and not (isinstance(record, str) and record == "all") or progress is not None:
            if sensitivity is not False or embedding != "natural" or reference is not None or feedback is not None \
                    or order is not None:
                raise ValueError("record and progress apply to the natural embedding's tubes "
                                 "(without sensitivity)")
        if hold != 1 and sensitivity is False:
            raise ValueError("hold applies to sensitivity=True")
        if sensitivity is not False:
            wrt = _sensitivity_wrt(sensitivity)
            if embedding != "natural" or reference is not None or feedback is not None or order is not None:
                raise ValueError("sensitivity=True is available for embedding='natural' only")
            return self._reach_sensitivity(box, u, w, dt, steps, method, disturbance, substeps, t0, inflate, params,
                                           hold, wrt)
        if hints is not None:
            if method != "validated":
                raise ValueError("hints apply to method='validated'")
            if not isinstance(hints, _core.SlackHints):
                raise TypeError(f"hints must be a reachbox.SlackHints, got {type(hints).__name__}")
        if embedding != "natural" or reference is not None or feedback is not None or order is not None:
            return self._reach_mixed(box, u, w, dt, steps, method, disturbance, substeps, t0, inflate, params,
                                     embedding, reference, feedback, order, hints=hints)
        lo, hi = self._box_ends(box)
        return self._reach(lo[None], hi[None], u, w, dt, steps, method, disturbance, substeps, t0,
                           inflate, params, False, None, record, progress, hints)

    def _box(self, box: Any) -> Box:
        """The box of a single tube: an rb.Box or a (lower, upper) pair with n entries."""
        if not isinstance(box, Box):
            if isinstance(box, tuple) and len(box) == 2:
                box = Box(*box)
            else:
                raise TypeError(f"box must be an rb.Box or a (lower, upper) pair, got {type(box).__name__}")
        if box.n != self.n:
            raise ValueError(f"box has {box.n} entries, the system has n = {self.n} states")
        return box

    def _box_ends(self, box: Any) -> tuple[F64, F64]:
        """:meth:`_box`'s ends. A pair of float64 arrays of n entries (a control loop's boxes) is
        passed on as it is: the engine checks the initial box (finite, ordered) in one pass."""
        if _float64_pair(box) and box[0].shape == (self.n,):
            return box
        b = self._box(box)
        return b.lower, b.upper

    def _reach_sensitivity(self, box: Any, u: Any, w: Any, dt: float, steps: int, method: Method,
                           disturbance: DisturbanceMode, substeps: int, t0: float, inflate: bool,
                           params: Mapping[str, float] | None, hold: int = 1,
                           wrt: frozenset[str] = frozenset(SENSITIVITY_WRT)) -> Tube:
        lo, hi = self._box_ends(box)
        dt, steps, substeps, t0 = _spec(dt, steps, substeps, t0, inflate)
        if isinstance(u, (Box, tuple)):
            raise ValueError("sensitivity=True needs point inputs u ((m,) or (steps, m)), not an interval")
        ul, _ = _input_intervals(u, self.m, steps)
        hold = _hold(hold, steps)
        sched = ul[0]
        if hold > 1 and sched.shape[0] > 1 and (sched.reshape(steps // hold, hold, self.m) != sched[::hold, None]).any():
            raise ValueError(f"hold={hold}: u must be constant over each block of {hold} steps")
        bounds = as_bounds(w, self.p)
        L, U, IL, IU, d = self._tape.reach_sensitivity(
            np.ascontiguousarray(lo), np.ascontiguousarray(hi), np.ascontiguousarray(ul[0]),
            bounds._core, self._params.vector(params), dt, steps, substeps, method, disturbance, t0,
            bool(inflate), hold, "x0" in wrt, "params" in wrt)
        n, m = self.n, self.m
        # the engine's directions: initial ends (2n), parameters, then the inputs by block (the
        # first two only if asked for)
        blocks = steps // hold
        u0 = d.shape[2] - blocks * m
        p0 = 2 * n if "x0" in wrt else 0
        lo_d, hi_d = d[:, :n], d[:, n:]
        times, inner_t, kept = _tube_times(t0, dt, steps, substeps)
        tube = _built(Tube, L, U, times, IL, IU, inner_t, method, disturbance, kept)
        extra: dict[str, Any] = {
            "dlower_du": lo_d[:, :, u0:].reshape(steps + 1, n, blocks, m),
            "dupper_du": hi_d[:, :, u0:].reshape(steps + 1, n, blocks, m),
        }
        if "x0" in wrt:
            extra.update(dlower_dx0=lo_d[:, :, :2 * n], dupper_dx0=hi_d[:, :, :2 * n])
        if "params" in wrt:
            extra.update(dlower_dparams=lo_d[:, :, p0:u0], dupper_dparams=hi_d[:, :, p0:u0],
                         param_names=tuple(self._params.names) + tuple(bounds._core.param_names))
        tube.__dict__.update(extra)
        return tube

    def _reach_mixed(self, box: Any, u: Any, w: Any, dt: float, steps: int, method: Method,
                     disturbance: DisturbanceMode, substeps: int, t0: float, inflate: bool,
                     params: Mapping[str, float] | None, embedding: Any, reference: Any, feedback: Any,
                     order: Any, stop: float | None = None, piece: int | None = None,
                     hints: _core.SlackHints | None = None) -> Tube:
        if not isinstance(embedding, str):
            raise TypeError(f"embedding must be a string, one of {', '.join(map(repr, EMBEDDINGS))}")
        if embedding not in EMBEDDINGS:
            raise ValueError(f"unknown embedding {embedding!r}: expected one of {', '.join(map(repr, EMBEDDINGS))}")
        if embedding == "natural":
            raise ValueError("reference, feedback and order belong to embedding='mixed-jacobian' or 'both'")
        if hints is not None:
            if not isinstance(hints, _core.SlackHints):
                raise TypeError(f"hints must be a reachbox.SlackHints, got {type(hints).__name__}")
            if method != "validated":
                raise ValueError("hints apply to method='validated'")
        lo, hi = self._box_ends(box)
        dt, steps, substeps, t0 = _spec(dt, steps, substeps, t0, inflate)
        ul, uh = _input_intervals(u, self.m, steps)
        k = None
        if feedback is not None:
            k = _float_array(feedback, "feedback")
            if k.shape != (self.m, self.n):
                raise ValueError(f"feedback must have shape (m, n) = ({self.m}, {self.n}), got {k.shape}")
            k = np.ascontiguousarray(k)
        if reference is None:
            ref = (0.5 * (lo + hi))[None]
        else:
            ref = _float_array(reference, "reference")
            if ref.shape == (self.n,):
                ref = ref[None]
            elif ref.shape != (steps + 1, self.n):
                raise ValueError(f"reference must be a state ({self.n},) or a trajectory (steps + 1, n) = "
                                 f"({steps + 1}, {self.n}), got shape {ref.shape}")
        # (piece: w is a list of bounds, one per piece of that many steps)
        core = as_bounds(w, self.p)._core if piece is None else [as_bounds(b, self.p)._core for b in w]
        L, U, IL, IU, R, steps_hull = self._tape.reach_mixed(
            np.ascontiguousarray(lo), np.ascontiguousarray(hi), np.ascontiguousarray(ul[0]),
            np.ascontiguousarray(uh[0]), core, self._params.vector(params), dt, steps,
            substeps, method, disturbance, t0, bool(inflate), k, None if order is None else self._order(order),
            np.ascontiguousarray(ref), embedding == "both", stop, piece, hints)
        times, inner_t, kept = _tube_times(t0, dt, L.shape[0] - 1, substeps)
        tube = _built(Tube, L, U, times, IL, IU, inner_t, method, disturbance, kept, embedding, R)
        if steps_hull is not None:
            tube.__dict__["step_lower"], tube.__dict__["step_upper"] = steps_hull
        return tube

    def prepare(self, *, dt: float, steps: int, w: Any = None, method: Method = "rk4",
                disturbance: DisturbanceMode = "face", substeps: int = 0, t0: float = 0.0, inflate: bool = True,
                params: Mapping[str, float] | None = None, record: Record = "all") -> "PreparedReach":
        """:meth:`reach` with everything but the box and the inputs fixed, for control loops: the
        fixed arguments are validated (and the embedding planned) once here; each call
        ``step(lower, upper, u)`` checks only the box and the inputs. The bounds ``w`` and the
        parameter values are taken as they are now (build a new prepared call when they change)."""
        return PreparedReach(self, dt=dt, steps=steps, w=w, method=method, disturbance=disturbance,
                             substeps=substeps, t0=t0, inflate=inflate, params=params, record=record)

    def reach_batch(self, lower0: ArrayLike, upper0: ArrayLike, u: Any = None, w: Any = None, *, dt: float,
                    steps: int, method: Method = "rk4", disturbance: DisturbanceMode = "face", substeps: int = 0,
                    t0: float = 0.0, inflate: bool = True, params: Mapping[str, float] | None = None,
                    out: TubeBatch | None = None, record: Record = "all", progress: Progress = None) -> TubeBatch:
        """B tubes in parallel (Rust threads, GIL released). ``lower0``, ``upper0``: (B, n).
        ``u``: shared as in :meth:`reach`, or per problem (B, steps or 1, m) (also as a (lo, hi)
        tuple). ``w``: one bounds object, or a list of B.

        Memory: result arrays of 1 MiB or more are placed on recycled memory. When the last
        reference to such an array goes, its buffer is held (up to 256 MiB in all, oldest first
        out) for the next call of the same size, so a loop that drops each result does not have
        fresh pages faulted in and zeroed every call (that was ~40 % of a 4096-tube call); an
        array still referenced, or a view of it, is never reused. Batches of 16 MiB of tubes or
        more are written with non-temporal stores (they would not stay in the caches anyway).

        ``out``: a :class:`TubeBatch` of an earlier call with the same B, steps, substeps and
        record; its arrays are overwritten with the new tubes and returned in the new batch (for a
        loop that keeps its previous result alive). If the call raises (a failing problem, or an
        interrupt: the exception carries a note saying so), they hold the rows written so far and
        old contents elsewhere.

        ``record`` and ``progress`` as for :meth:`reach` (progress counts problem-steps, B x
        steps in all): ``record="final"`` keeps B boxes, whatever the horizon."""
        lo = _float_array(lower0, "lower0")
        hi = _float_array(upper0, "upper0")
        if lo.ndim != 2 or lo.shape != hi.shape or lo.shape[1] != self.n:
            raise ValueError(f"lower0 and upper0 must have shape (B, {self.n}), got {lo.shape} and {hi.shape}")
        return self._reach(lo, hi, u, w, dt, steps, method, disturbance, substeps, t0, inflate, params, batch=True,
                           out=out, record=record, progress=progress)

    def _sensitivity_call(self, *, w: Any, dt: float, steps: int, method: Method, disturbance: DisturbanceMode,
                          substeps: int, inflate: bool, hold: int) -> Callable[[F64, F64, F64], tuple[F64, F64, F64, F64]]:
        """``reach(box, u, w, sensitivity=("u",), hold=hold, ...)`` with everything but the box and
        the inputs fixed and checked once (TubeMPC's inner loop): ``fn(lower, upper, u)`` with ``u``
        the (steps, m) schedule returns ``(L, U, dL, dU)``, the box ends (steps + 1, n) and their
        derivatives w.r.t. the moves (steps + 1, n, steps / hold * m), the same numbers as the
        tube's ``dlower_du`` / ``dupper_du``. The engine checks the box and the inputs."""
        dt, steps, substeps, t0 = _spec(dt, steps, substeps, 0.0, inflate)
        hold = _hold(hold, steps)
        core, pv, n = as_bounds(w, self.p)._core, self._params.vector(None), self.n
        tape = self._tape

        def call(lower: F64, upper: F64, u: F64) -> tuple[F64, F64, F64, F64]:
            L, U, _, _, d = tape.reach_sensitivity(lower, upper, u, core, pv, dt, steps, substeps, method, disturbance,
                                                   t0, bool(inflate), hold, False, False)
            return L, U, d[:, :n], d[:, n:]

        return call

    def _out_arrays(self, out: Any, b: int, rows: int, inner: int, substeps: int) -> tuple[F64, F64, F64, F64]:
        """The arrays of ``out`` as the engine writes them: (B, rows, n), float64, C-contiguous."""
        if not isinstance(out, TubeBatch):
            raise TypeError(f"out must be a TubeBatch of an earlier reach_batch call, got {type(out).__name__}")
        n = self.n
        want = {"lower": (b, rows, n), "upper": (b, rows, n),
                "inner_lower": (b, inner, substeps, n), "inner_upper": (b, inner, substeps, n)}
        arrays = []
        for name, shape in want.items():
            a = getattr(out, name)
            if not isinstance(a, np.ndarray) or a.dtype != np.float64 or a.shape != shape:
                got = a.shape if isinstance(a, np.ndarray) else type(a).__name__
                raise ValueError(f"out.{name} must be a float64 array of shape {shape} for this call, got {got}")
            if not (a.flags.c_contiguous and a.flags.writeable):
                raise ValueError(f"out.{name} must be C-contiguous and writeable")
            arrays.append(a.reshape(b, -1, n) if a.ndim == 4 else a)
        return arrays[0], arrays[1], arrays[2], arrays[3]

    def _reach(self, lo: F64, hi: F64, u: Any, w: Any, dt: float, steps: int, method: Method, disturbance: DisturbanceMode,
               substeps: int, t0: float, inflate: bool, params: Mapping[str, float] | None, batch: bool,
               out: Any = None, record: Any = "all", progress: Progress = None,
               hints: _core.SlackHints | None = None) -> Any:
        dt, steps, substeps, t0 = _spec(dt, steps, substeps, t0, inflate)
        code = 1 if record is _ALL else record_code(record)
        # (a single box is checked in Rust: finite and ordered)
        if batch and (lo > hi).any():
            raise ValueError("lower0 has an entry above upper0")
        b = lo.shape[0]
        ul, uh = _input_intervals(u, self.m, steps, batch)
        if ul.shape[0] not in (1, b):
            raise ValueError(f"u has {ul.shape[0]} problems, expected {b}")
        bounds = _bounds_list(w, self.p, b) if batch else [as_bounds(w, self.p)._core]
        pv = self._params.vector(params)
        times, inner_t, kept = _tube_times(t0, dt, steps, substeps, code)
        arrays = None if out is None else self._out_arrays(out, b, times.shape[0], inner_t.shape[0], substeps)
        what = "reach_batch" if batch else "reach"
        if out is None and 16 * b * lo.shape[1] * (steps + 1) * (substeps + 1) >= RESULT_UNCHECKED:
            check_result_size(_tube_bytes(b, lo.shape[1], times, inner_t), what)
        # the arrays come in their final shapes: (B, rows, n) and (B, inner rows, substeps, n),
        # without the leading axis for a single reach
        report, close = (None, None) if progress is None else progress_reporter(progress, what)
        try:
            L, U, IL, IU, steps_hull = self._tape.reach(np.ascontiguousarray(lo), np.ascontiguousarray(hi),
                                            np.ascontiguousarray(ul), np.ascontiguousarray(uh), bounds, pv, dt,
                                            steps, substeps, method, disturbance, t0, bool(inflate), arrays,
                                            not batch, code, report, hints)
        except BaseException as e:
            if out is not None:
                note_partial_out(e, what)
            raise
        finally:
            if close is not None:
                close()
        if out is not None:
            # written in place: the batch holds out's own arrays
            L, U, IL, IU = out.lower, out.upper, out.inner_lower, out.inner_upper
        tube = _built(TubeBatch if batch else Tube, L, U, times, IL, IU, inner_t, method, disturbance, kept)
        if steps_hull is not None:
            tube.__dict__["step_lower"], tube.__dict__["step_upper"] = steps_hull
        return tube

    # ------------------------------------------------------------------ simulation

    def simulate(self, x0: ArrayLike, u: ArrayLike | None = None, w: ArrayLike | None = None, *, dt: float,
                 steps: int, substeps: int = 10, t0: float = 0.0,
                 params: Mapping[str, float] | None = None, record: Record = "all",
                 progress: Progress = None) -> F64:
        """Point trajectories of the true system with RK4 (``substeps`` RK4 steps per ``dt``,
        inputs and disturbances held over each ``dt``).

        ``x0``: (n,) or (B, n). ``u``: (m,), (steps, m) or (B, steps or 1, m). ``w``: disturbance
        values, (p,), (steps, p) or (B, steps or 1, p). Returns (steps + 1, n) or (B, steps + 1, n).
        ``record`` keeps fewer samples, as for :meth:`reach` (the rows are the steps
        ``reachbox.recorded_steps(steps, record)``); ``progress`` reports trajectory-steps done.
        """
        dt = _positive(dt, "dt")
        steps = _count(steps, "steps")
        substeps = _count(substeps, "substeps", 1)
        t0 = _finite(t0, "t0")
        x = _float_array(x0, "x0")
        single = x.ndim == 1
        x = np.atleast_2d(x)
        if x.ndim != 2 or x.shape[1] != self.n:
            raise ValueError(f"x0 must have shape ({self.n},) or (B, {self.n}), got {np.shape(x0)}")
        if isinstance(w, (ConstantBounds, GridBounds)):
            raise TypeError("simulate takes disturbance values w, not bounds: sample values inside the bounds")
        if u is None and self.m:
            raise ValueError(f"u is required: the model has m = {self.m} inputs")
        if w is None and self.p:
            raise ValueError(f"w is required: the model has p = {self.p} disturbances")
        ua = _schedule(np.zeros(0) if u is None else u, self.m, steps, "u", True)
        wa = _schedule(np.zeros(0) if w is None else w, self.p, steps, "w", True)
        for name, a in (("u", ua), ("w", wa)):
            if a.shape[0] not in (1, x.shape[0]):
                raise ValueError(f"{name} has {a.shape[0]} trajectories, x0 has {x.shape[0]}")
        code = record_code(record)
        rows = steps + 1 if code == 1 else len(_core.recorded_steps(steps, code))
        check_result_size(8 * x.shape[0] * rows * self.n, "simulate")
        report, close = progress_reporter(progress, "simulate")
        try:
            out = self._tape.simulate(np.ascontiguousarray(x), np.ascontiguousarray(ua), np.ascontiguousarray(wa),
                                      self._params.vector(params), dt, steps, substeps, t0, code, report)
        finally:
            if close is not None:
                close()
        return out[0] if single else out
