"""reachbox: sound box reachable sets and invariant tubes of partly unknown nonlinear systems.

A reachable set of ``x' = f(x, u, w)`` is over-approximated by one trajectory of a
2n-dimensional mixed-monotone embedding system (thesis ch. 2), computed by a Rust engine from a
traced model. See the README for a tour; the public names are:

* :class:`Box`, :class:`System`, :class:`Tube`, :class:`TubeBatch`
* :class:`ConstantBounds`, :class:`GridBounds`, :class:`GridTable`, :class:`LinearCoord`
* the traceable functions of the engine's op table (listed in ``OP_FUNCTIONS``: ``sin``,
  ``minimum``, ...), :func:`clip` and :func:`param`
* the oriented decompositions :func:`d_sin`, :func:`d_cos`, :func:`d_mul`
* long calls (:mod:`reachbox.long_calls`): :func:`recorded_steps`, :func:`result_limit`,
  :func:`set_result_limit`, :class:`ResultTooLarge`
"""

from __future__ import annotations

import numpy as _np
from numpy.typing import ArrayLike as _ArrayLike

from . import _core
from .bounds import ConstantBounds, GridBounds, GridTable, LinearCoord
from .box import Box
from .long_calls import ResultTooLarge, recorded_steps, result_limit, set_result_limit
from .system import System, Tube, TubeBatch
from . import trace as _trace
from .trace import OP_FUNCTIONS, clip, param

globals().update({_name: getattr(_trace, _name) for _name in OP_FUNCTIONS})

__version__ = _core.__version__

#: the validated method's slack hints carried between similar tubes (see :meth:`System.reach`)
SlackHints = _core.SlackHints

__all__ = [
    "Box", "System", "Tube", "TubeBatch", "SlackHints", "ConstantBounds", "GridBounds", "GridTable", "LinearCoord",
    *OP_FUNCTIONS, "OP_FUNCTIONS", "clip", "param",
    "d_sin", "d_cos", "d_mul", "recorded_steps", "result_limit", "set_result_limit", "ResultTooLarge",
    "__version__",
]


def _f64(*arrays: _ArrayLike, name: str) -> list[_np.ndarray]:
    try:
        arrs = [_np.asarray(a, dtype=_np.float64) for a in arrays]
        b = _np.broadcast_arrays(*arrs)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: arguments must be numeric arrays of broadcastable shapes ({e})") from None
    return [_np.array(x, dtype=_np.float64, order="C") for x in b]  # keeps 0-d shapes


def d_sin(x: _ArrayLike, xhat: _ArrayLike) -> _np.ndarray:
    """Tight oriented decomposition of sin (eq. 2.76): the min of sin over [x, xhat] where
    x <= xhat, the max over [xhat, x] where xhat <= x. Vectorized, broadcasting."""
    a, b = _f64(x, xhat, name="d_sin")
    return _core.d_sin(a, b)[()]


def d_cos(x: _ArrayLike, xhat: _ArrayLike) -> _np.ndarray:
    """Tight oriented decomposition of cos (eq. 2.77); see :func:`d_sin`."""
    a, b = _f64(x, xhat, name="d_cos")
    return _core.d_cos(a, b)[()]


def d_mul(b: _ArrayLike, bhat: _ArrayLike) -> _np.ndarray:
    """Tight decomposition d^{b1 b2} of the product b1 * b2: ``b`` and ``bhat`` have shape (..., 2);
    the min of the product over the box [b, bhat] where b <= bhat, the max over [bhat, b] where
    bhat <= b (when b == bhat both apply and the min branch, a lower bound, is returned; the same
    tie rule holds for d_sin and d_cos). Unordered pairs raise ValueError."""
    bb, hh = _f64(b, bhat, name="d_mul")
    if bb.shape[-1:] != (2,):
        raise ValueError(f"d_mul: b and bhat must have a last axis of length 2, got shape {bb.shape}")
    return _core.d_mul(bb[..., 0].copy(), bb[..., 1].copy(), hh[..., 0].copy(), hh[..., 1].copy())[()]
