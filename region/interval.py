"""Interval evaluation of CasADi SX Functions in ball arithmetic (python-flint's ``arb``).

The first piece of the certified region (issue 26): every SX Function of the model (the
right-hand side, its exact Jacobian, the fold and Hopf systems) is a straight-line program
of CasADi instructions. :class:`IntervalFunction` walks that program once and evaluates it
on balls (``flint.arb``: a midpoint and a radius, every operation rounded outwards), so
each output is an enclosure of the exact real-number value of the Function over the input
box: every real input in the box gives an output in the enclosure.

Why python-flint's ``arb`` and not mpmath's ``iv``: ``arb`` is FLINT's C library (rigorous
ball arithmetic, maintained with FLINT), 20-100x faster than mpmath's pure-Python
intervals, and has every function the model uses (``atan``, ``atan2``, ``sqrt``, ``sin``,
``cos``, ``exp``, ``log``, ``tanh``, ``min``, ``max``, ``abs``, ``sgn``, ``union``).

The model's kinks are enclosed soundly:

- comparisons (``<``, ``<=``, ``==``, ``!=``) give 1 or 0 where the balls decide them, the
  ball ``[0, 1]`` where they do not; ``not``, ``and``, ``or`` act on such values;
- ``if_else_zero(c, x)`` (CasADi's only conditional in SX: ``if_else(c, a, b)`` is
  ``if_else_zero(c, a) + if_else_zero(not c, b)``) is ``x`` where ``c`` is 1, 0 where it is
  0, and the hull of ``x`` and 0 where the box holds both, so a box straddling a kink
  encloses both sides (loosely: :func:`split_at` splits the box there);
- ``fabs``, ``fmin``, ``fmax``, ``sign`` are ``arb``'s own sound enclosures; a Jacobian's
  ``sign`` over a box that holds the kink is ``[-1, 1]``: the hull of both one-sided
  derivatives (Clarke's generalised Jacobian), which keeps a mean-value (Krawczyk) test
  sound across the kink.

An operation with no sound enclosure on its ball (``sqrt`` or ``log`` of a ball reaching
below 0, a division by a ball holding 0) gives an infinite or NaN ball, never a finite
wrong one: a certificate built on it fails.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

__all__ = ["IntervalFunction", "ball", "hull", "lower", "upper", "width", "is_finite",
           "flint_version", "split_at"]


def _flint() -> Any:
    try:
        import flint
    except ImportError as e:  # pragma: no cover - a declared dependency
        raise ImportError("interval evaluation needs python-flint (pip install "
                          "python-flint)") from e
    return flint


def flint_version() -> str:
    """The python-flint version the enclosures were computed with."""
    return str(_flint().__version__)


def ball(lo: float, hi: float | None = None) -> Any:
    """The ball enclosing ``[lo, hi]`` exactly (both ends inside; ``hi`` default ``lo``: a
    point). ``ValueError`` for NaN or ``lo > hi``."""
    arb = _flint().arb
    hi = lo if hi is None else hi
    lo, hi = float(lo), float(hi)
    if math.isnan(lo) or math.isnan(hi) or lo > hi:
        raise ValueError(f"an interval needs lo <= hi, got [{lo!r}, {hi!r}]")
    a = arb(lo)
    return a if lo == hi else a.union(arb(hi))


def hull(a: Any, b: Any) -> Any:
    """The smallest ball holding both."""
    return a.union(b)


def lower(a: Any) -> float:
    """A float at or below every point of the ball (rounded down)."""
    return float(_round(a.lower(), -1))


def upper(a: Any) -> float:
    """A float at or above every point of the ball (rounded up)."""
    return float(_round(a.upper(), +1))


def width(a: Any) -> float:
    """``upper - lower`` (inf for an unbounded or NaN ball)."""
    if not is_finite(a):
        return math.inf
    return upper(a) - lower(a)


def is_finite(a: Any) -> bool:
    """Is the ball finite (not NaN, bounded)?"""
    return bool(a.is_finite())


def _round(x: Any, direction: int) -> float:
    """A float bounding the exact ``arb`` endpoint ``x`` from below (-1) or above (+1)."""
    v = float(x.mid())
    if not math.isfinite(v) or x == _flint().arb(v):  # (==: both exact and equal)
        return v
    return math.nextafter(v, direction * math.inf)


def _lt(a: Any, b: Any, arb: Any, unknown: Any) -> Any:
    if a < b:
        return arb(1)
    if a >= b:
        return arb(0)
    return unknown


def _le(a: Any, b: Any, arb: Any, unknown: Any) -> Any:
    if a <= b:
        return arb(1)
    if a > b:
        return arb(0)
    return unknown


def _eq(a: Any, b: Any, arb: Any, unknown: Any) -> Any:
    if a == b:  # arb: certainly equal (both exact and equal)
        return arb(1)
    if a != b:  # certainly different (disjoint)
        return arb(0)
    return unknown


def _truth(c: Any) -> int | None:
    """1, 0, or None (undecided) for a boolean ball."""
    if c.is_zero():
        return 0
    if c.is_exact() and c == 1:
        return 1
    if not c.contains(0):
        return 1
    return None


class IntervalFunction:
    """Ball evaluation of the SX Function ``fn`` (module docstring).

    Parameters
    ----------
    fn : casadi.Function
        An SX Function (MX Functions are expanded first).

    Call it with one sequence per input, in the input's nonzero order (column-major for a
    dense input), of balls, floats or pairs (lo, hi). It returns one object array of balls
    per output, shaped like the output (structural zeros are an exact 0).
    """

    def __init__(self, fn: ca.Function) -> None:
        if not fn.is_a("SXFunction"):
            fn = fn.expand()
        self.fn = fn
        ops = []
        for k in range(fn.n_instructions()):
            op = fn.instruction_id(k)
            const = fn.instruction_constant(k) if op == ca.OP_CONST else None
            ops.append((op, tuple(fn.instruction_input(k)), tuple(fn.instruction_output(k)),
                        const))
        self._ops = ops
        self._n_w = fn.sz_w()
        self._prog: Any = None
        self._places: list[Any] | None = None
        self._n_in = [fn.nnz_in(i) for i in range(fn.n_in())]
        self._sp_out = [fn.sparsity_out(i) for i in range(fn.n_out())]
        known = set(_BIN_CODE) | set(_HELPER_CODE) | set(_UNARY_CODE) | {
            ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST}
        names = {getattr(ca, n): n for n in dir(ca) if n.startswith("OP_")}
        bad = sorted({names.get(op, str(op)) for op, *_ in ops if op not in known})
        if bad:
            raise ValueError(f"{fn.name()}: no sound interval rule for {bad}")

    def __call__(self, *args: Any) -> list[np.ndarray]:
        return self.evaluate(*args)[0]

    def evaluate(self, *args: Any) -> tuple[list[np.ndarray], bool]:
        """The outputs (as :meth:`__call__`) and ``smooth``: True when no kink of the
        program lies in the box (every ``fabs`` and ``sign`` argument away from 0, every
        ``fmin``/``fmax`` pair and comparison decided, every ``if_else_zero`` condition
        decided), so the program is smooth (analytic) on the whole box and its derivatives'
        enclosures may be used in a mean-value form of a derivative too. False when a kink
        may lie inside: only first-order mean values are sound there (the Clarke Jacobian).
        """
        if len(args) != len(self._n_in):
            raise ValueError(f"{self.fn.name()} takes {len(self._n_in)} inputs, got "
                             f"{len(args)}")
        ins = []
        arb = _flint().arb
        for i, (a, n) in enumerate(zip(args, self._n_in, strict=True)):
            if isinstance(a, np.ndarray) and a.dtype.kind == "f":
                vals = [arb(v) for v in a.ravel(order="F").tolist()]  # float points: exact
            else:
                vals = [_as_ball(v) for v in (np.asarray(a, dtype=object).ravel(order="F")
                                             if not isinstance(a, (list, tuple)) else a)]
            if len(vals) != n:
                raise ValueError(f"input {i} of {self.fn.name()} has {n} entries, got "
                                 f"{len(vals)}")
            ins.append(vals)
        outs = [[None] * sp.nnz() for sp in self._sp_out]
        kinks: list[int] = []
        self._program()(ins, outs, kinks)
        return self._shape(outs, _flint().arb(0)), not kinks

    def _shape(self, outs: list[list[Any]], zero: Any) -> list[np.ndarray]:
        """The outputs' nonzeros placed in object arrays of the outputs' shapes."""
        if self._places is None:
            self._places = []
            for sp in self._sp_out:
                rows, cols = sp.get_triplet()
                self._places.append((sp.shape, (np.asarray(rows, int), np.asarray(cols, int)),
                                     sp.nnz() == sp.numel()))
        res = []
        for (shape, idx, dense), vals in zip(self._places, outs, strict=True):
            A = np.empty(shape, dtype=object)
            if not dense:
                A.fill(zero)
            if vals:
                tmp = np.empty(len(vals), dtype=object)
                tmp[:] = vals
                A[idx] = tmp
            res.append(A)
        return res

    def _program(self) -> Any:
        """The instructions as one generated Python function of straight-line ``arb``
        operations (compiled once, on first use): the same operations in the same order
        as walking the list, without its dispatch (3-4x faster)."""
        if self._prog is not None:
            return self._prog
        arb = _flint().arb
        consts: list[Any] = []
        lines = ["def _prog(ins, outs, kinks):"]
        kinked = {ca.OP_FMIN, ca.OP_FMAX, ca.OP_LT, ca.OP_LE, ca.OP_EQ, ca.OP_NE,
                  ca.OP_IF_ELSE_ZERO}
        for op, i, o, c in self._ops:
            if op == ca.OP_INPUT:
                lines.append(f" w{o[0]} = ins[{i[0]}][{i[1]}]")
            elif op == ca.OP_OUTPUT:
                lines.append(f" outs[{o[0]}][{o[1]}] = w{i[0]}")
            elif op == ca.OP_CONST:
                consts.append(arb(c))
                lines.append(f" w{o[0]} = C[{len(consts) - 1}]")
            elif op in _BIN_CODE:
                lines.append(f" w{o[0]} = w{i[0]} {_BIN_CODE[op]} w{i[1]}")
            elif op in _UNARY_CODE:
                lines.append(f" w{o[0]} = " + _UNARY_CODE[op].format(f"w{i[0]}"))
            elif op in _HELPER_CODE:
                extra = ", kinks" if op in kinked else ""
                lines.append(f" w{o[0]} = {_HELPER_CODE[op]}(w{i[0]}, w{i[1]}{extra})")
            else:  # pragma: no cover - refused in __init__
                raise ValueError(f"no interval rule for instruction {op}")
        lines.append(" return None")
        unknown = arb(0).union(arb(1))
        env = {"C": consts, "_sq": _sq, "_pow": lambda a, b: _pow(a, b, arb),
               "_fabs_k": _fabs_k, "_sign_k": _sign_k,
               "_fmin": lambda a, b, k: _pair_kink(a, b, k) or a.min(b),
               "_fmax": lambda a, b, k: _pair_kink(a, b, k) or a.max(b),
               "_atan2": lambda a, b: a.atan2(b),
               "_lt": lambda a, b, k: _decided(_lt(a, b, arb, unknown), k),
               "_le": lambda a, b, k: _decided(_le(a, b, arb, unknown), k),
               "_eq": lambda a, b, k: _decided(_eq(a, b, arb, unknown), k),
               "_ne": lambda a, b, k: _decided(1 - _eq(a, b, arb, unknown), k),
               "_not": lambda a: _not(a, arb, unknown),
               # (undecided operands come from comparisons, which recorded their kink)
               "_and": lambda a, b: _and(a, b, arb, unknown),
               "_or": lambda a, b: _or(a, b, arb, unknown),
               "_iez": lambda c, x, k: _iez(c, x, arb, k)}
        exec(compile("\n".join(lines), f"<interval {self.fn.name()}>", "exec"), env)
        self._prog = env["_prog"]
        return self._prog


def _decided(v: Any, kinks: list[int]) -> Any:
    if not (v.is_exact() and (v.is_zero() or v == 1)):
        kinks.append(1)
    return v


def _pair_kink(a: Any, b: Any, kinks: list[int]) -> None:
    """Record a kink of ``fmin``/``fmax`` when the two balls overlap (returns None)."""
    if a.overlaps(b):
        kinks.append(1)


def _fabs_k(a: Any, kinks: list[int]) -> Any:
    if a.contains(0):
        kinks.append(1)
    return _fabs(a)


def _sign_k(a: Any, kinks: list[int]) -> Any:
    if a.contains(0):
        kinks.append(1)
    return _sign(a)


def _not(a: Any, arb: Any, unknown: Any) -> Any:
    t = _truth(a)
    return unknown if t is None else arb(1 - t)


def _and(a: Any, b: Any, arb: Any, unknown: Any) -> Any:
    ta, tb = _truth(a), _truth(b)
    return arb(0) if 0 in (ta, tb) else arb(1) if (ta, tb) == (1, 1) else unknown


def _or(a: Any, b: Any, arb: Any, unknown: Any) -> Any:
    ta, tb = _truth(a), _truth(b)
    return arb(1) if 1 in (ta, tb) else arb(0) if (ta, tb) == (0, 0) else unknown


def _iez(c: Any, x: Any, arb: Any, kinks: list[int]) -> Any:
    t = _truth(c)
    if t is None:
        kinks.append(1)
        return x.union(arb(0))
    return x if t == 1 else arb(0)


def _as_ball(v: Any) -> Any:
    arb = _flint().arb
    if isinstance(v, arb):
        return v
    if isinstance(v, (tuple, list)) and len(v) == 2:
        return ball(v[0], v[1])
    return ball(float(v))


def _pow(a: Any, b: Any, arb: Any) -> Any:
    if b.is_exact() and b.is_integer():
        n = int(b.unique_fmpz())
        if n >= 0:
            return _ipow(a, n)
        return 1 / _ipow(a, -n)
    return a ** b  # arb: NaN where the base reaches below 0


def _ipow(a: Any, n: int) -> Any:
    """``a ** n`` for an integer ``n >= 0`` as the hull of the exact image (arb's own power
    of a ball is its midpoint's power with a radius bound: ``[1.5, 3.5] ** 2`` comes out as
    ``[+/- 12.3]``, below 0, and a ball holding 0 to an odd power as NaN; sound, but it
    throws the kinks' and the squares' tightness away). Monotone on each side of 0."""
    if n == 0:
        return a * 0 + 1
    if n == 1 or not a.is_finite():
        return a if n == 1 else a ** n
    lo, hi = a.lower(), a.upper()
    if n % 2 == 1 or lo >= 0:
        return (lo ** n).union(hi ** n)
    if hi <= 0:
        return (hi ** n).union(lo ** n)
    m = (-lo).max(hi)
    return (m ** n).union(lo * 0)


def _sq(a: Any) -> Any:
    return _ipow(a, 2)


def _sign(a: Any) -> Any:
    return a.sgn()


def _fabs(a: Any) -> Any:
    """``|a|`` as the hull of its exact bounds (``abs`` of an ``arb`` keeps the radius
    around ``|mid|``: sound, but below 0 for a ball holding 0)."""
    if not a.is_finite():
        return abs(a)
    return a.abs_lower().union(a.abs_upper())


#: The generated code of each instruction: infix operators, helper calls, unary templates.
_BIN_CODE = {ca.OP_ADD: "+", ca.OP_SUB: "-", ca.OP_MUL: "*", ca.OP_DIV: "/"}
_HELPER_CODE = {ca.OP_FMIN: "_fmin", ca.OP_FMAX: "_fmax", ca.OP_ATAN2: "_atan2",
    ca.OP_LT: "_lt", ca.OP_LE: "_le", ca.OP_EQ: "_eq", ca.OP_NE: "_ne",
    ca.OP_AND: "_and", ca.OP_OR: "_or", ca.OP_IF_ELSE_ZERO: "_iez",
    ca.OP_CONSTPOW: "_pow", ca.OP_POW: "_pow"}
_UNARY_CODE = {ca.OP_NEG: "-{}", ca.OP_TWICE: "2 * {}", ca.OP_ASSIGN: "{}",
    ca.OP_INV: "1 / {}", ca.OP_SQRT: "{}.sqrt()", ca.OP_EXP: "{}.exp()",
    ca.OP_LOG: "{}.log()", ca.OP_SIN: "{}.sin()", ca.OP_COS: "{}.cos()",
    ca.OP_TAN: "{}.tan()", ca.OP_ATAN: "{}.atan()", ca.OP_ASIN: "{}.asin()",
    ca.OP_ACOS: "{}.acos()", ca.OP_TANH: "{}.tanh()", ca.OP_SINH: "{}.sinh()",
    ca.OP_COSH: "{}.cosh()", ca.OP_SQ: "_sq({})", ca.OP_FABS: "_fabs_k({}, kinks)",
    ca.OP_SIGN: "_sign_k({}, kinks)", ca.OP_NOT: "_not({})"}


def split_at(lo: Sequence[float], hi: Sequence[float], k: int, value: float | None = None
             ) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """The box ``[lo, hi]`` split in coordinate ``k`` at ``value`` (default its middle):
    two boxes sharing that face (a kink's location, where the hull of both sides is loose)."""
    lo, hi = np.array(lo, float), np.array(hi, float)
    v = 0.5 * (lo[k] + hi[k]) if value is None else float(value)
    if not lo[k] < v < hi[k]:
        raise ValueError(f"split value {v!r} is not inside [{lo[k]!r}, {hi[k]!r}]")
    a_hi, b_lo = hi.copy(), lo.copy()
    a_hi[k] = v
    b_lo[k] = v
    return (lo, a_hi), (b_lo, hi)
