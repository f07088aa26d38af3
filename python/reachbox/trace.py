"""Tracing Python model functions into tapes.

A model ``f(x, u, w, t)`` is called once with symbolic arguments: ``x``, ``u`` and ``w`` are numpy
object arrays of :class:`Expr`, ``t`` is an :class:`Expr`. Every arithmetic operation records a
node in an expression DAG; identical subexpressions are recorded once (hash-consing), so they are
evaluated once. The DAG becomes a Rust tape (``reachbox._core.Tape``) evaluated on points and on
intervals.

Supported: ``+ - * /``, unary ``-``, ``**`` with int / float exponents (and ``c ** e`` for a
constant ``c > 0``), the functions below (also as numpy ufuncs: ``np.sin(x[0])`` works), Python
and numpy scalar constants, and named parameters (:func:`param`). Branching on symbolic values
(``if x[0] > 0``) cannot be traced: use :func:`minimum`, :func:`maximum`, :func:`clip`.
"""

from __future__ import annotations

import math
import numbers
import threading
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from . import _core

# The op table lives in the engine (rust/core/src/ops.rs): names, codes, arities, the numpy ufuncs
# that trace to each op, commutativity, and the docstrings of the exported functions.
_OP_INFO = _core.OP_INFO
_OPCODES: dict[str, tuple[int, int]] = {name: (code, arity) for name, code, arity, *_ in _OP_INFO}
_COMMUTATIVE = {name for name, _, _, _, comm, _ in _OP_INFO if comm}
#: The functions exported as ``rb.<name>`` (traceable, numpy otherwise), read off the op table.
OP_FUNCTIONS: tuple[str, ...] = tuple(name for name, *_, doc in _OP_INFO if doc)

__all__ = ["Expr", "Param", "param", *OP_FUNCTIONS, "clip", "TracedModel", "trace"]

_state = threading.local()


def _current() -> "_Tracer":
    tr = getattr(_state, "tracer", None)
    if tr is None:
        raise TypeError(
            "symbolic values exist only while a model is being traced: call them inside the "
            "function given to rb.System"
        )
    return tr


class _Tracer:
    def __init__(self) -> None:
        self.nodes: list[tuple[str, int, int, float]] = []
        self.memo: dict[tuple, int] = {}
        self.params: dict[str, int] = {}
        self.param_defaults: dict[str, float | None] = {}

    def node(self, op: str, a: int = 0, b: int = 0, c: float = 0.0) -> "Expr":
        if op in _COMMUTATIVE and a > b:
            a, b = b, a
        key = (op, a, b, float(c).hex())
        idx = self.memo.get(key)
        if idx is None:
            idx = len(self.nodes)
            self.nodes.append((op, a, b, float(c)))
            self.memo[key] = idx
        return Expr(self, idx)

    def lift(self, v: Any) -> "Expr":
        """An operand as a node of this trace."""
        if isinstance(v, Param):
            return v._bind(self)
        if isinstance(v, Expr):
            if v._tr is not self:
                raise TypeError("an expression from another trace was mixed into this model")
            return v
        c = _as_constant(v)
        return self.node("const", c=c)


def _as_constant(v: Any) -> float:
    if isinstance(v, (bool, np.bool_)):
        return float(v)
    if isinstance(v, numbers.Real) or (isinstance(v, np.ndarray) and v.ndim == 0 and v.dtype.kind in "iuf"):
        c = float(v)
        if not math.isfinite(c):
            raise ValueError(f"model constant {c} is not finite")
        return c
    if isinstance(v, np.ndarray):
        raise TypeError(
            f"a numpy array of shape {v.shape} met a symbolic scalar: index the state "
            "(x[0], x[1], ...) and combine scalars, or use an object array of expressions"
        )
    raise TypeError(f"unsupported operand of type {type(v).__name__} in a traced model")


def _tracer_of(*args: Any) -> _Tracer:
    for a in args:
        if isinstance(a, Expr) and a._tr is not None:
            return a._tr
    return _current()


def _unary(op: str, x: Any, c: float = 0.0) -> "Expr":
    tr = _tracer_of(x)
    return tr.node(op, tr.lift(x)._id, 0, c)


def _binary(op: str, x: Any, y: Any) -> "Expr":
    tr = _tracer_of(x, y)
    return tr.node(op, tr.lift(x)._id, tr.lift(y)._id)


def _power(x: Any, e: Any) -> "Expr":
    if isinstance(e, Expr):
        # c ** e = exp(e log c) for a constant c > 0
        c = _as_constant(x)
        if c <= 0:
            raise TypeError(f"{c} ** (symbolic) is only traced for a positive base")
        return _unary("exp", _binary("mul", e, math.log(c)))
    k = _as_constant(e)
    if k == int(k) and abs(k) < 2**31:
        k = int(k)
        if k == 0:
            return _tracer_of(x).lift(1.0)
        if k == 1:
            return _tracer_of(x).lift(x)
        if k == 2:
            return _unary("sqr", x)
        if k == -1:
            return _binary("div", 1.0, x)
        return _unary("powi", x, float(k))
    if k == 0.5:
        return _unary("sqrt", x)
    return _unary("powf", x, k)


_NO_TRUTH = (
    "symbolic expressions have no truth value or order: the model is traced once, so it cannot "
    "branch on the state; use rb.minimum, rb.maximum or rb.clip instead"
)


class Expr:
    """A symbolic scalar in a traced model."""

    __slots__ = ("_tr", "_id")
    __array_priority__ = 1000.0

    def __init__(self, tr: _Tracer | None, idx: int) -> None:
        self._tr = tr
        self._id = idx

    def __repr__(self) -> str:
        if self._tr is None:
            return "Expr(unbound)"
        op, a, b, c = self._tr.nodes[self._id]
        return f"Expr(#{self._id} {op})"

    __hash__ = object.__hash__

    def __add__(self, o: Any) -> "Expr":
        return _binary("add", self, o)

    def __radd__(self, o: Any) -> "Expr":
        return _binary("add", o, self)

    def __sub__(self, o: Any) -> "Expr":
        return _binary("sub", self, o)

    def __rsub__(self, o: Any) -> "Expr":
        return _binary("sub", o, self)

    def __mul__(self, o: Any) -> "Expr":
        return _binary("mul", self, o)

    def __rmul__(self, o: Any) -> "Expr":
        return _binary("mul", o, self)

    def __truediv__(self, o: Any) -> "Expr":
        return _binary("div", self, o)

    def __rtruediv__(self, o: Any) -> "Expr":
        return _binary("div", o, self)

    def __neg__(self) -> "Expr":
        return _unary("neg", self)

    def __pos__(self) -> "Expr":
        return self

    def __pow__(self, e: Any) -> "Expr":
        return _power(self, e)

    def __rpow__(self, b: Any) -> "Expr":
        return _power(b, self)

    def __abs__(self) -> "Expr":
        return _unary("abs", self)

    def __bool__(self) -> bool:
        raise TypeError(_NO_TRUTH)

    def __lt__(self, o: Any) -> bool:
        raise TypeError(_NO_TRUTH)

    __le__ = __gt__ = __ge__ = __lt__

    def __eq__(self, o: Any) -> bool:  # type: ignore[override]
        raise TypeError(_NO_TRUTH)

    def __ne__(self, o: Any) -> bool:  # type: ignore[override]
        raise TypeError(_NO_TRUTH)

    def __float__(self) -> float:
        raise TypeError(
            "a symbolic expression cannot become a float: the model must use reachbox or numpy "
            "functions (rb.sin, np.sin, ...), not math.* or float()"
        )

    __int__ = __index__ = __float__  # type: ignore[assignment]

    def __array_ufunc__(self, ufunc: np.ufunc, method: str, *inputs: Any, **kwargs: Any) -> Any:
        fn = _UFUNCS.get(ufunc)
        if method != "__call__" or kwargs or fn is None:
            supported = ", ".join(sorted(u.__name__ for u in _UFUNCS))
            raise TypeError(
                f"numpy.{ufunc.__name__} ({method}) is not supported in traced models; supported: {supported}"
            )
        if any(isinstance(i, np.ndarray) and i.ndim > 0 for i in inputs):
            return np.frompyfunc(fn, len(inputs), 1)(*inputs)
        return fn(*inputs)


class Param(Expr):
    """A named model parameter whose value can change without re-tracing (see :func:`param`)."""

    __slots__ = ("name", "default")

    def __init__(self, name: str, default: float | None = None) -> None:
        super().__init__(None, -1)
        if not isinstance(name, str) or not name:
            raise TypeError("a parameter name must be a non-empty string")
        if default is not None:
            default = float(default)
            if not math.isfinite(default):
                raise ValueError(f"parameter {name!r}: default {default} is not finite")
        self.name = name
        self.default = default

    def __repr__(self) -> str:
        return f"param({self.name!r}, {self.default!r})"

    def _bind(self, tr: _Tracer) -> Expr:
        if self.name not in tr.params:
            tr.params[self.name] = len(tr.params)
            tr.param_defaults[self.name] = self.default
        elif self.default is not None:
            prev = tr.param_defaults[self.name]
            if prev is None:
                tr.param_defaults[self.name] = self.default
            elif prev != self.default:
                raise ValueError(f"parameter {self.name!r} given two defaults ({prev} and {self.default})")
        return tr.node("param", tr.params[self.name])


def param(name: str, default: float | None = None) -> Param:
    """A named parameter of a traced model (``rb.param("k", 2.0)``). Its value is set with
    ``System.set_params`` or the ``params=`` argument of ``eval``/``reach``/``simulate``."""
    return Param(name, default)


def _elementwise(fn: Callable[..., Any], np_fn: Callable[..., Any], *args: Any) -> Any:
    if any(isinstance(a, Expr) for a in args):
        return fn(*args)
    if any(isinstance(a, np.ndarray) and a.dtype == object for a in args):
        return np.frompyfunc(lambda *xs: _elementwise(fn, np_fn, *xs), len(args), 1)(*args)
    return np_fn(*args)


def _op_node(op: str, arity: int) -> Callable[..., Any]:
    """The node of op ``op`` from its operands."""
    return (lambda a: _unary(op, a)) if arity == 1 else (lambda a, b: _binary(op, a, b))


def _make_function(op: str, arity: int, np_fn: Callable[..., Any], doc: str) -> Callable[..., Any]:
    node = _op_node(op, arity)
    if arity == 1:
        def f(x: Any) -> Any:
            return _elementwise(node, np_fn, x)
    else:
        def f(a: Any, b: Any) -> Any:  # type: ignore[misc]
            return _elementwise(node, np_fn, a, b)
    f.__name__ = f.__qualname__ = op
    f.__doc__ = doc
    return f


# rb.sin, rb.minimum, ...: one function per exported op of the table
_FUNCTIONS: dict[str, Callable[..., Any]] = {
    name: _make_function(name, arity, getattr(np, ufuncs[0]), doc)
    for name, _code, arity, ufuncs, _comm, doc in _OP_INFO if doc
}
globals().update(_FUNCTIONS)


def clip(a: Any, lo: Any, hi: Any) -> Any:
    """``minimum(maximum(a, lo), hi)`` (symbolic inside a model, numpy otherwise)."""
    return _FUNCTIONS["minimum"](_FUNCTIONS["maximum"](a, lo), hi)


# numpy ufuncs met by symbolic values, from the op table, plus the two tracing rules that are not
# ops (``+x`` and ``**``, which picks sqr / powi / powf / sqrt / exp-log by its exponent)
_UFUNCS: dict[np.ufunc, Callable[..., Any]] = {np.positive: lambda a: a, np.power: _power}
for _name, _code, _arity, _ufuncs, _comm, _doc in _OP_INFO:
    for _u in _ufuncs:
        _UFUNCS[getattr(np, _u)] = _op_node(_name, _arity)


# numpy applies a unary ufunc to an object array by calling the method of the ufunc's name on each
# element (np.sin(x) calls x[i].sin())
for _name, _code, _arity, _ufuncs, _comm, _doc in _OP_INFO:
    if _arity == 1:
        for _u in _ufuncs:
            setattr(Expr, _u, _op_node(_name, 1))


@dataclass(frozen=True)
class TracedModel:
    """The result of tracing: the wire format of a tape plus parameter names and defaults."""

    codes: np.ndarray
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    outputs: np.ndarray
    n: int
    m: int
    p: int
    param_names: tuple[str, ...]
    param_defaults: tuple[float | None, ...]

    def __call__(self, x: Any, u: Any, w: Any, t: Any) -> list:
        """The model's expressions re-emitted on the arguments of another trace: a traced model
        used inside another model (closed loops, references). Its parameters keep their names."""
        names = {code: name for name, (code, _) in _OPCODES.items()}
        args = {"x": x, "u": u, "w": w}
        tr = _tracer_of(*(v for k in "xuw" for v in np.asarray(args[k], dtype=object).reshape(-1)), t)
        vals: list[Expr] = []
        for code, a, b, c in zip(self.codes.tolist(), self.a.tolist(), self.b.tolist(), self.c.tolist()):
            op = names[code]
            if op in args:
                v = tr.lift(args[op][a])
            elif op == "t":
                v = tr.lift(t)
            elif op == "const":
                v = tr.lift(c)
            elif op == "param":
                v = Param(self.param_names[a], self.param_defaults[a])._bind(tr)
            else:
                arity = _OPCODES[op][1]
                v = tr.node(op, vals[a]._id, vals[b]._id if arity == 2 else 0, c)
            vals.append(v)
        return [vals[o] for o in self.outputs.tolist()]

    def compile(self) -> "_core.Tape":
        return _core.Tape(
            self.codes.tolist(), self.a.tolist(), self.b.tolist(), self.c.tolist(),
            self.outputs.tolist(), self.n, self.m, self.p, len(self.param_names),
        )


def _symbols(tr: _Tracer, kind: str, k: int) -> np.ndarray:
    arr = np.empty(k, dtype=object)
    for i in range(k):
        arr[i] = tr.node(kind, i)
    return arr


def trace(f: Callable[..., Any], n: int, m: int, p: int) -> TracedModel:
    """Trace ``f(x, u, w, t)`` into a tape of n outputs (dead nodes pruned)."""
    if not callable(f):
        raise TypeError(f"the model must be a callable f(x, u, w, t), got {type(f).__name__}")
    tr = _Tracer()
    prev = getattr(_state, "tracer", None)
    _state.tracer = tr
    try:
        x, u, w = _symbols(tr, "x", n), _symbols(tr, "u", m), _symbols(tr, "w", p)
        t = tr.node("t")
        try:
            out = f(x, u, w, t)
        except TypeError as e:
            raise TypeError(f"while tracing the model: {e}") from e
        if isinstance(out, (Expr, numbers.Real)):
            out = [out]
        try:
            outs = list(np.asarray(out, dtype=object).reshape(-1)) if not isinstance(out, (list, tuple)) else list(out)
        except Exception as e:  # pragma: no cover - exotic return types
            raise TypeError(f"the model must return a sequence of n = {n} expressions, got {type(out).__name__}") from e
        if len(outs) != n:
            raise ValueError(f"the model returned {len(outs)} outputs, expected n = {n}")
        out_ids = []
        for i, o in enumerate(outs):
            if isinstance(o, np.ndarray) and o.ndim == 0:
                o = o.item()
            try:
                out_ids.append(tr.lift(o)._id)
            except TypeError as e:
                raise TypeError(f"output {i} of the model: {e}") from e
    finally:
        _state.tracer = prev

    # Keep only nodes the outputs need, renumbered in order.
    live = np.zeros(len(tr.nodes), dtype=bool)
    for i in out_ids:
        live[i] = True
    for i in range(len(tr.nodes) - 1, -1, -1):
        if live[i]:
            op, a, b, _ = tr.nodes[i]
            arity = _OPCODES[op][1]
            if arity >= 1:
                live[a] = True
            if arity == 2:
                live[b] = True
    new_id = np.cumsum(live) - 1
    codes, aa, bb, cc = [], [], [], []
    for i, (op, a, b, c) in enumerate(tr.nodes):
        if not live[i]:
            continue
        code, arity = _OPCODES[op]
        codes.append(code)
        aa.append(int(new_id[a]) if arity >= 1 else a)
        bb.append(int(new_id[b]) if arity == 2 else 0)
        cc.append(c)
    names = tuple(sorted(tr.params, key=tr.params.__getitem__))
    # parameter indices are assigned at first use; renumbering keeps them
    return TracedModel(
        codes=np.asarray(codes, dtype=np.uint8),
        a=np.asarray(aa, dtype=np.uint32),
        b=np.asarray(bb, dtype=np.uint32),
        c=np.asarray(cc, dtype=np.float64),
        outputs=np.asarray([int(new_id[i]) for i in out_ids], dtype=np.uint32),
        n=n, m=m, p=p,
        param_names=names,
        param_defaults=tuple(tr.param_defaults[k] for k in names),
    )
