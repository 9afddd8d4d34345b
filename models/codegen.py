"""Compiled CasADi Functions: generated C, built once with the system C compiler, cached.

A call of a CasADi Function from Python costs microseconds of overhead; for batched work
(grids of equilibria, long simulations) the generated C of the same Function, loaded with
``casadi.external``, is faster. The result is the *same* Function (same inputs, outputs
and sparsity), so everything else is unchanged. Without a C compiler this falls back to
the interpreted Function and says so through a warning.
"""

from __future__ import annotations

import functools
import hashlib
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import casadi as ca

from vehstab.core.cache import cache_dir as _cache_dir
from vehstab.core.proc import run_child

__all__ = ["compile_function", "cache_dir", "have_compiler"]


@functools.lru_cache(maxsize=1)
def _compiler() -> str | None:
    return shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")


def have_compiler() -> bool:
    """Whether a C compiler is on the path (``$CC``, ``cc`` or ``gcc``) and
    ``$VEHSTAB_NO_COMPILE`` is unset: the test of every ``auto`` compile setting."""
    return _compiler() is not None and not os.environ.get("VEHSTAB_NO_COMPILE")


def cache_dir() -> Path:
    """Folder of compiled libraries: ``compiled/`` under the one cache root
    (:func:`vehstab.core.cache.cache_root`)."""
    return _cache_dir("compiled")


_LOADED: dict[str, ca.Function] = {}


def compile_function(fn: ca.Function, opt: str = "-O2", *,
                     with_jacobian: bool = False) -> ca.Function:
    """Generate C for ``fn``, compile it into a shared library (cached by content), load it.

    Parameters
    ----------
    fn : casadi.Function
    opt : str
        Optimisation flag for the compiler.
    with_jacobian : bool
        Also generate ``fn.jacobian()`` into the library, so the loaded Function has
        first derivatives (CasADi finds ``jac_<name>`` there; second derivatives are not
        available from it).

    Returns
    -------
    casadi.Function
        The compiled Function, or ``fn`` itself (with a ``RuntimeWarning``) where no C
        compiler is available or the build fails.
    """
    cc = _compiler()
    if cc is None:
        warnings.warn("no C compiler found; using the interpreted CasADi Function",
                      RuntimeWarning, stacklevel=2)
        return fn
    name = fn.name()
    with tempfile.TemporaryDirectory() as tmp:
        # the cache key: the Function's serialisation (deterministic, and a few times
        # cheaper than generating its C, which every process start would pay), else the C
        src_path: Path | None = None
        try:
            content = "serialized:" + fn.serialize()
        except RuntimeError:
            src_path = _generate(fn, tmp, with_jacobian)
            content = src_path.read_text()
        key = hashlib.sha256(f"{content}|{opt}|{with_jacobian}|{ca.__version__}".encode()
                             ).hexdigest()[:16]
        if key in _LOADED:
            return _LOADED[key]
        lib = cache_dir() / f"{name}_{key}.so"
        if not lib.exists():
            src_path = src_path or _generate(fn, tmp, with_jacobian)
            tmp_lib = lib.with_suffix(f".{os.getpid()}.tmp")
            # a child that dies with this process (a killed run leaves no compiler behind)
            res = run_child([cc, opt, "-fPIC", "-shared", str(src_path), "-o", str(tmp_lib),
                             "-lm"])
            if res.returncode != 0:
                warnings.warn(f"compiling {name} failed ({res.stderr.strip()[:200]}); "
                              "using the interpreted CasADi Function", RuntimeWarning, stacklevel=2)
                return fn
            os.replace(tmp_lib, lib)
    out = ca.external(name, str(lib))
    _LOADED[key] = out
    return out


def _generate(fn: ca.Function, folder: str, with_jacobian: bool) -> Path:
    """The C source of ``fn`` (and its Jacobian) in ``folder``."""
    cg = ca.CodeGenerator(f"{fn.name()}.c", {"with_header": False})
    cg.add(fn)
    if with_jacobian:
        cg.add(fn.jacobian())
    return Path(cg.generate(folder + os.sep))
