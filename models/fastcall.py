"""Low-overhead numeric calls of CasADi Functions (CasADi's buffer interface).

A plain ``Function.__call__`` from Python costs tens of microseconds of wrapping; the
buffer interface evaluates the same compiled expression graph on preallocated numpy
arrays in about a microsecond. :class:`FastFunction` owns its buffers: one instance is
not to be shared between threads.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from typing import Any, TypeVar

import casadi as ca
import numpy as np

__all__ = ["FastFunction", "per_thread_cache", "shared_fast_function"]

_T = TypeVar("_T")
_LOCAL = threading.local()


def per_thread_cache(fn: Callable[..., _T]) -> Callable[..., _T]:
    """Like ``functools.cache``, but one cache per thread: for factories of
    :class:`FastFunction` objects, whose buffers must never be shared between threads."""
    key = f"{fn.__module__}.{fn.__qualname__}"

    @functools.wraps(fn)
    def wrapper(*args: Any) -> _T:
        caches = getattr(_LOCAL, "caches", None)
        if caches is None:
            caches = _LOCAL.caches = {}
        cache = caches.setdefault(key, {})
        if args not in cache:
            if len(cache) > 512:
                cache.clear()
            cache[args] = fn(*args)
        return cache[args]

    return wrapper


class FastFunction:
    """Numeric evaluation of a CasADi Function with dense inputs and outputs.

    Parameters
    ----------
    fn : casadi.Function
        Every input and output must be dense (build outputs with ``casadi.densify``).

    Calling it with numeric arguments returns a tuple of numpy arrays (one per output,
    shaped like the output; column vectors are returned 1-D).
    """

    def __init__(self, fn: ca.Function) -> None:
        for i in range(fn.n_in()):
            if not fn.sparsity_in(i).is_dense():
                raise ValueError(f"input {fn.name_in(i)} of {fn.name()} must be dense")
        for i in range(fn.n_out()):
            if not fn.sparsity_out(i).is_dense():
                raise ValueError(f"output {fn.name_out(i)} of {fn.name()} must be dense")
        self.fn = fn
        self._buf, self._trigger = fn.buffer()
        self._in = [np.zeros(fn.size_in(i)[0] * fn.size_in(i)[1]) for i in range(fn.n_in())]
        self._out_shape = [fn.size_out(i) for i in range(fn.n_out())]
        self._out = [np.zeros(r * c) for r, c in self._out_shape]
        for i, a in enumerate(self._in):
            self._buf.set_arg(i, memoryview(a))
        for i, a in enumerate(self._out):
            self._buf.set_res(i, memoryview(a))

    def __call__(self, *args: Any) -> tuple[np.ndarray, ...]:
        if len(args) != len(self._in):
            raise TypeError(f"{self.fn.name()} takes {len(self._in)} arguments, got {len(args)}")
        for dst, a in zip(self._in, args, strict=True):
            dst[:] = np.asarray(a, float).reshape(-1, order="F")
        self._trigger()
        res = []
        for (r, c), a in zip(self._out_shape, self._out, strict=True):
            res.append(a.copy() if c == 1 else a.reshape((r, c), order="F").copy())
        return tuple(res)

    @property
    def input_buffers(self) -> list[np.ndarray]:
        """The live input buffers (flat, column-major): write into them, then
        :meth:`evaluate`. For hot loops whose inputs are partly constant."""
        return self._in

    @property
    def output_buffers(self) -> list[np.ndarray]:
        """The live output buffers (flat, column-major), overwritten by each evaluation:
        copy what must outlive the next one."""
        return self._out

    def evaluate(self) -> None:
        """Evaluate on the current contents of :attr:`input_buffers`."""
        self._trigger()


def shared_fast_function(fn: ca.Function) -> FastFunction:
    """This thread's :class:`FastFunction` of ``fn``, made once (``Function.buffer`` and
    the buffers cost about 100 us, more than a hundred evaluations).

    Every caller in the thread shares it, so a caller must write *all* inputs right
    before each :meth:`~FastFunction.evaluate` (or use ``__call__``, which does) and copy
    the outputs it keeps. The cache holds ``fn``, so its id is not reused meanwhile.
    """
    cache = getattr(_LOCAL, "shared", None)
    if cache is None:
        cache = _LOCAL.shared = {}
    hit = cache.get(id(fn))
    if hit is None or hit.fn is not fn:
        if len(cache) > 512:
            cache.clear()
        hit = cache[id(fn)] = FastFunction(fn)
    return hit
