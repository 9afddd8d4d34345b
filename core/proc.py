"""Processes that end with the run that started them.

A worker process (of a process pool) and a child program (the C compiler) must not outlive
the process that started them, however it ends, ``SIGKILL`` included:

* on Linux the kernel sends them a signal when their parent dies
  (``prctl(PR_SET_PDEATHSIG)``, set by :func:`worker_init` in every pool worker and before
  ``exec`` of every child program started by :func:`run_child`);
* everywhere, a worker records its parent's pid and :func:`check_parent` (called between
  work items and inside long ones: a closed-loop run, a compiler's build) ends it once the
  parent is gone (it was re-parented).

Dask workers belong to their cluster and are never touched here (Dask's own workers end
with their nanny); outside a pool worker :func:`check_parent` does nothing.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["set_parent_death_signal", "worker_init", "check_parent", "parent_alive",
           "guarded", "run_child", "ParentGone", "signals_deferred"]

_PR_SET_PDEATHSIG = 1
#: The pid of the process that started this pool worker (None outside a pool worker).
_PARENT: int | None = None


class ParentGone(SystemExit):
    """Raised in a pool worker whose parent has died: nobody will collect its work."""


def set_parent_death_signal(sig: int = signal.SIGKILL) -> bool:
    """Ask the kernel to send ``sig`` to this process when its parent dies (Linux); False
    where the platform has no such call."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def worker_init(parent_pid: int) -> None:
    """Initializer of every vehstab pool worker: die with the parent (``SIGKILL`` from the
    kernel where it can, else at the next :func:`check_parent`), leave Ctrl-C to the parent
    (it ends the pool; a worker's own KeyboardInterrupt would only print tracebacks), and
    print warnings on one line."""
    global _PARENT
    _PARENT = int(parent_pid)
    set_parent_death_signal(signal.SIGKILL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if os.getppid() != _PARENT:  # the parent died before the death signal was armed
        os._exit(1)
    import warnings

    def show(message: Any, category: Any, filename: str, lineno: int, file: Any = None,
             line: Any = None) -> None:
        print(f"vehstab worker: warning: {' '.join(str(message).split())}", file=sys.stderr)

    warnings.showwarning = show


def parent_alive() -> bool:
    """False in a pool worker whose parent has died (it was re-parented); True elsewhere."""
    return _PARENT is None or os.getppid() == _PARENT


def check_parent() -> None:
    """End this pool worker (:class:`ParentGone`) if its parent has died: for long work
    items, between their steps. Costs one ``getppid`` call."""
    if _PARENT is not None and os.getppid() != _PARENT:
        raise ParentGone(1)


def guarded(fn: Callable[[Any], Any], item: Any) -> Any:
    """``fn(item)`` after a parent check: what a pool worker runs for each work item."""
    check_parent()
    return fn(item)


def _child_setup() -> None:  # runs in the child between fork and exec
    set_parent_death_signal(signal.SIGKILL)


def run_child(cmd: Sequence[str], poll: float = 0.2, **kw: Any) -> subprocess.CompletedProcess:
    """:func:`subprocess.run` for a child program (a compiler) that dies with its parent:
    the kernel's parent-death signal on Linux, and, while waiting, the parent check of a
    pool worker (the child is killed if this worker's parent has died)."""
    kw.setdefault("capture_output", True)
    kw.setdefault("text", True)
    capture = kw.pop("capture_output")
    if capture:
        kw["stdout"] = kw["stderr"] = subprocess.PIPE
    preexec = _child_setup if sys.platform.startswith("linux") else None
    with subprocess.Popen(list(cmd), preexec_fn=preexec, **kw) as p:
        while True:
            try:
                out, err = p.communicate(timeout=poll)
                break
            except subprocess.TimeoutExpired:
                if not parent_alive():
                    p.kill()
                    p.wait()
                    raise ParentGone(1) from None
            except BaseException:
                p.kill()
                p.wait()
                raise
        return subprocess.CompletedProcess(p.args, p.returncode, out, err)


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """While processes start (a local Dask cluster): Ctrl-C is ignored, with ``SIG_IGN``,
    the disposition children inherit through ``exec``, so that the new processes leave it
    to this one; ``SIGTERM`` and ``SIGHUP`` are held and delivered when the block ends,
    once what it started can be closed. A Ctrl-C meanwhile (a second or two) is lost."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    names = ("SIGTERM", "SIGHUP")
    old = {signal.SIGINT: signal.signal(signal.SIGINT, signal.SIG_IGN)}
    for n in names:
        sig = getattr(signal, n, None)
        if sig is not None:
            old[sig] = signal.signal(sig, lambda s, f: held.append(s))
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        for sig in held[:1]:
            signal.raise_signal(sig)
