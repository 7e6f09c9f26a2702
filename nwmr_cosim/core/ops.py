"""The operations layer: one set of math primitives for Python floats and CasADi SX symbols.

The controllers, the tracking-error model (laws/tracking.py), the trajectories' ``sample(t)`` and the
disturbance sources do all their math through an ``Ops`` namespace, so the same Python code
runs fast on floats (the co-simulation path) and can be traced symbolically with CasADi into
C (``nwmr_cosim.export.codegen``, the native FMUs of issue 11):

    FLOAT   math.* functions, builtin abs, and sgn / sat / sig as plain Python functions
            (the project's float definitions; the default everywhere)
    NUMPY   numpy's elementwise functions (metrics over recorded arrays)
    SX      casadi functions; where -> casadi.if_else (CasADi is imported only when SX is
            first used: ``ops.SX`` is created lazily by ``symbolic()``)

A traceable function takes the namespace as an argument (``o=FLOAT``) or reads it from the
object (``self.ops``), binds the functions it needs to locals once per call (attribute
lookups are what made a naive layer 1.4x slower, design.md), and writes

* arithmetic and comparisons with the Python operators (SX overloads them);
* ``abs(x)`` with the builtin (SX supports it; the ``fabs`` entry is the same function);
* an indicator as ``1.0 * (cond)`` (a bool times 1.0 on floats, a 0/1 expression when
  traced): no call on the fast path; an increment times the indicator is exact, so
  ``c + dc * ind`` equals ``c + dc if cond else c`` bit for bit (for finite dc);
* every other data-dependent branch as ``o.where(cond, a, b)`` (both a and b are evaluated; on
  floats ``a if cond else b``), never ``if x > 0`` on a signal: ``bool`` of an SX
  expression raises, so an unconverted branch fails at trace time instead of silently
  tracing one side;
* no constant integer powers (``x ** 3``): CasADi rewrites them as products (x*sq(x)), which
  round differently from C's pow; write the product (``x * x * x``) in both paths;
* choices that change the structure (``switching``, ``robust_term``, ``pi_output``) as
  ordinary Python ``if`` on constants: they are fixed at trace time.

Primitives (floats: exact definitions below, SX: the same selects):

    sgn(x)      sign with sgn(0) = 0
    sat(x, l)   (55): sgn(x) for |x| > l, x / l inside the boundary layer
    sig(x, a)   sig(x)^a = |x|^a sgn(x) (the paper's notation, Sect. 1); 0 at x = 0
    wrap(a)     angle wrapped to (-pi, pi]: a + 2 pi floor((pi - a) / (2 pi))
    rnd(x)      x rounded to the nearest integer (floor(x + 0.5); ties, never hit where it
                is used, go up)

Examples
--------
>>> from nwmr_cosim.core import ops
>>> ops.FLOAT.sat(0.02, 0.04), ops.FLOAT.sgn(-3.0), ops.FLOAT.sig(-4.0, 0.5)
(0.5, -1.0, -2.0)
>>> ops.FLOAT.wrap(-math.pi) == math.pi
True
>>> ops.sat(0.5, 1.0), ops.sat(3.0, 1.0), ops.sgn(-2.0)    # sat of (55), layer 1.0
(0.5, 1.0, -1.0)
"""

from __future__ import annotations

import math
import types

import numpy as np

__all__ = ["Ops", "FLOAT", "NUMPY", "symbolic", "sgn", "sat", "sig", "wrap_angle", "NAMES"]

_PI = math.pi
_TWO_PI = 2.0 * math.pi

NAMES = ("sin", "cos", "atan", "atan2", "sqrt", "floor", "fabs", "exp", "pow", "where",
         "sgn", "sat", "sig", "wrap", "rnd", "guard")


def Ops(kind, **fns):
    """A namespace of the primitives in NAMES, as a plain module object.

    A module, not a class instance: CPython 3.11 specialises attribute reads on exact
    module objects (as for ``math.cos``), about 130 machine instructions less per lookup
    than a __slots__ instance (callgrind), which is most of the layer's float-path cost.
    Modules do not pickle: objects holding one drop it when pickled (ControllerBase).
    """
    missing = [n for n in NAMES if n not in fns]
    if missing:
        raise TypeError(f"Ops({kind!r}) lacks {', '.join(missing)}")
    ns = types.ModuleType(f"nwmr_cosim.core.ops.{kind}", f"ops namespace {kind!r}")
    ns.kind = kind
    for n in NAMES:
        setattr(ns, n, fns[n])
    return ns


# --- float definitions (the project's reference semantics) ------------------------------

def sgn(x):
    """sign(x) with sgn(0) = 0 (float)."""
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def sat(x, layer):
    """(55): sgn(x) outside the boundary layer |x| > layer, x / layer inside it (float)."""
    if x > layer:
        return 1.0
    if x < -layer:
        return -1.0
    return x / layer


def sig(x, a):
    """sig(x)^a = |x|^a sgn(x) (the paper's notation, Sect. 1; float)."""
    if x > 0.0:
        return x ** a
    if x < 0.0:
        return -((-x) ** a)
    return 0.0


def wrap_angle(a):
    """Angle a (rad) wrapped to (-pi, pi] (float)."""
    return a + _TWO_PI * math.floor((_PI - a) / _TWO_PI)


def guard(x, m):
    """(x, 0.0) if |x| >= m, else (+m or -m with the sign of x (+m at 0), 1.0): a value kept
    at least m away from zero, and whether it was moved (float; RSMKC's det guard)."""
    if abs(x) < m:
        return (m if x >= 0.0 else -m), 1.0
    return x, 0.0


def _where(cond, a, b):
    return a if cond else b


def _rnd(x):
    return math.floor(x + 0.5)


FLOAT = Ops("float", sin=math.sin, cos=math.cos, atan=math.atan, atan2=math.atan2,
            sqrt=math.sqrt, floor=math.floor, fabs=abs, exp=math.exp, pow=pow, where=_where,
            sgn=sgn, sat=sat, sig=sig, wrap=wrap_angle, rnd=_rnd, guard=guard)


def _make_numpy():

    def n_sgn(x):
        return np.sign(np.asarray(x, dtype=float))

    def n_sat(x, layer):
        x = np.asarray(x, dtype=float)
        return np.where(x > layer, 1.0, np.where(x < -layer, -1.0, x / layer))

    def n_sig(x, a):
        x = np.asarray(x, dtype=float)
        return np.where(x > 0.0, np.abs(x) ** a, np.where(x < 0.0, -(np.abs(x) ** a), 0.0))

    def n_wrap(a):
        a = np.asarray(a, dtype=float)
        return a + _TWO_PI * np.floor((_PI - a) / _TWO_PI)

    def n_guard(x, m):
        x = np.asarray(x, dtype=float)
        g = np.abs(x) < m
        return np.where(g, np.where(x >= 0.0, m, -m), x), g.astype(float)

    return Ops("numpy", sin=np.sin, cos=np.cos, atan=np.arctan, atan2=np.arctan2,
               sqrt=np.sqrt, floor=np.floor, fabs=np.abs, exp=np.exp, pow=np.power,
               where=np.where, sgn=n_sgn, sat=n_sat, sig=n_sig, wrap=n_wrap, guard=n_guard,
               rnd=lambda x: np.floor(np.asarray(x, dtype=float) + 0.5))


def _make_sx():
    import casadi as ca

    if_else = ca.if_else

    def s_where(cond, a, b):
        return if_else(cond, a, b)

    def s_sgn(x):
        return if_else(x > 0.0, 1.0, if_else(x < 0.0, -1.0, 0.0))

    def s_sat(x, layer):
        return if_else(x > layer, 1.0, if_else(x < -layer, -1.0, x / layer))

    def s_sig(x, a):
        return if_else(x > 0.0, x ** a, if_else(x < 0.0, -((-x) ** a), 0.0))

    def s_wrap(a):
        return a + _TWO_PI * ca.floor((_PI - a) / _TWO_PI)

    def s_guard(x, m):
        g = abs(x) < m
        return if_else(g, if_else(x >= 0.0, m, -m), x), if_else(g, 1.0, 0.0)

    return Ops("sx", sin=ca.sin, cos=ca.cos, atan=ca.atan, atan2=ca.atan2, sqrt=ca.sqrt,
               floor=ca.floor, fabs=abs, exp=ca.exp, pow=lambda x, a: x ** a, where=s_where,
               sgn=s_sgn, sat=s_sat, sig=s_sig, wrap=s_wrap, guard=s_guard,
               rnd=lambda x: ca.floor(x + 0.5))


_CACHE = {"float": FLOAT}


def _by_kind(kind):
    if kind not in _CACHE:
        _CACHE[kind] = {"numpy": _make_numpy, "sx": _make_sx}[kind]()
    return _CACHE[kind]


def symbolic():
    """The SX namespace (imports casadi on first use)."""
    return _by_kind("sx")


def __getattr__(name):          # ops.NUMPY / ops.SX built on first access
    if name == "NUMPY":
        return _by_kind("numpy")
    if name == "SX":
        return _by_kind("sx")
    raise AttributeError(name)
