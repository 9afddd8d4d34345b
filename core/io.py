"""Atomic result files and the metadata stored with every one of them."""

from __future__ import annotations

import json
import os
import platform
import tempfile
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

__all__ = ["atomic_write_text", "atomic_write_bytes", "result_metadata", "write_json",
           "save_figure", "fresh_output_dir", "dumps", "strict", "OUTPUT_MARKER"]


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    A reader never sees a half-written file; on failure the old file is left intact.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # what open() would give, not mkstemp's 0600
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Text version of :func:`atomic_write_bytes` (UTF-8)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def result_metadata(vehicle: Any = None, **settings: Any) -> dict[str, Any]:
    """What every result file carries: package versions, date, vehicle and settings."""
    import casadi
    import numpy
    import scipy

    from vehstab import __version__

    meta: dict[str, Any] = {
        "vehstab_version": __version__,
        "casadi_version": casadi.__version__,
        "numpy_version": numpy.__version__,
        "scipy_version": scipy.__version__,
        "python_version": platform.python_version(),
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    if vehicle is not None:
        d = vehicle.to_dict()
        meta["model_family"] = d.get("family", "paper")  # (core imports no floor above it)
        meta["vehicle"] = d
    if settings:
        meta["settings"] = settings
    return meta


def _default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if hasattr(o, "to_dict"):
        return o.to_dict()
    if hasattr(o, "value"):  # Enum
        return o.value
    raise TypeError(f"cannot serialise {type(o).__name__}")


def strict(obj: Any) -> Any:
    """``obj`` with numpy values, enums and result objects converted and every NaN or
    infinity replaced by ``None`` (JSON ``null``): strict JSON that any parser reads. What a
    ``null`` means is said where the field is documented (e.g. a region's ``delta_max``:
    stable up to the scan's limit)."""
    import math

    if isinstance(obj, dict):
        return {str(k): strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (str, int, bool)) or obj is None:
        return obj
    return strict(_default(obj))


def dumps(obj: Any) -> str:
    """Strict JSON text (:func:`strict`): no bare ``NaN`` or ``Infinity``."""
    return json.dumps(strict(obj), indent=2, allow_nan=False)


def write_json(path: str | Path, obj: Any) -> Path:
    """Atomically write ``obj`` as JSON."""
    return atomic_write_text(path, dumps(obj) + "\n")


def save_figure(fig: Any, path: str | Path, dpi: int = 110, close: bool = True) -> Path:
    """Save a matplotlib figure atomically (rendered to memory, then written and renamed);
    by default the figure is closed afterwards."""
    import io

    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip(".") or "png", dpi=dpi)
    if close:
        import matplotlib.pyplot as plt

        plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


#: The marker file in every output folder vehstab writes: a folder without it that holds
#: files is not replaced.
OUTPUT_MARKER = ".vehstab-output"


class fresh_output_dir:
    """Write a run's files into a new temporary folder beside ``out`` and move it into
    place at the end, so that ``out`` holds exactly one run's files (an older ``out`` is
    replaced whole; on an error or interrupt nothing half-written is left as ``out``).

    Checks first, before any computation (``ValueError`` naming ``--out``):

    * ``out`` names a folder: not empty, not a file, not the current folder or one that
      holds it;
    * its parent is writable (a folder is created there and removed again) and an existing
      ``out`` is writable;
    * an existing, non-empty ``out`` was written by vehstab (it holds :data:`OUTPUT_MARKER`)
      and holds none of the run's ``inputs`` (a ``--params`` file, a cache folder): its
      other files would be deleted with it.

    Temporary folders left by a run that was killed (``SIGKILL``: nothing could clean up)
    are removed by the next run into the same place, once their process is gone.
    """

    def __init__(self, out: str | Path, inputs: Any = (), command: str = "") -> None:
        if str(out).strip() == "":
            raise ValueError("--out: an empty name; give the folder to write")
        self.out = Path(out)
        self.command = command
        res = self.out.resolve()
        cwd = Path.cwd().resolve()
        if res == cwd or res in cwd.parents:
            raise ValueError(f"--out {out}: is the current folder or holds it; its files "
                             "would be replaced, give a folder of its own")
        if self.out.exists() and not self.out.is_dir():
            raise ValueError(f"--out {self.out}: exists and is not a folder")
        parent = res.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            probe = tempfile.mkdtemp(prefix=".vehstab-probe.", dir=parent)
            os.rmdir(probe)
        except OSError as e:
            raise ValueError(f"--out {self.out}: its folder {parent} is not writable "
                             f"({e.strerror or e})") from None
        if self.out.is_dir():
            try:
                fd, probe = tempfile.mkstemp(prefix=".vehstab-probe.", dir=res)
                os.close(fd)
                os.unlink(probe)
            except OSError as e:
                raise ValueError(f"--out {self.out}: the folder is not writable "
                                 f"({e.strerror or e})") from None
            entries = [e.name for e in os.scandir(res)]
            if entries and OUTPUT_MARKER not in entries:
                raise ValueError(f"--out {self.out}: the folder holds files vehstab did not "
                                 f"write (no {OUTPUT_MARKER} marker), which replacing it "
                                 "would delete; give a new or an empty folder")
        for f in inputs or ():
            if f is None or str(f) == "":
                continue
            fr = Path(f).resolve()
            if fr == res or res in fr.parents:
                raise ValueError(f"--out {self.out}: holds {f}, an input of this run, which "
                                 "replacing the folder would delete; write elsewhere")
        _remove_stale_temporaries(parent, self.out.name)
        self.tmp: Path | None = None

    def __enter__(self) -> Path:
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.{os.getpid()}.",
                                         suffix=".tmp", dir=self.out.resolve().parent))
        os.chmod(self.tmp, 0o755)
        write_json(self.tmp / OUTPUT_MARKER, {"written_by": "vehstab", "command": self.command,
                                              "pid": os.getpid()})
        return self.tmp

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        import shutil

        if self.tmp is None:
            raise RuntimeError("fresh_output_dir left without being entered")
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)
            return
        old = None
        if self.out.exists():
            old = self.out.resolve().parent / f".{self.out.name}.{os.getpid()}.old.tmp"
            os.replace(self.out, old)
        os.replace(self.tmp, self.out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def _remove_stale_temporaries(parent: Path, name: str) -> None:
    """Remove ``.NAME.PID.*.tmp`` folders of processes that no longer run (a run that was
    killed before it could clean up)."""
    import re
    import shutil

    pat = re.compile(rf"^\.{re.escape(name)}\.(\d+)\..*\.tmp$")
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return
    for e in entries:
        m = pat.match(e.name)
        if not (m and e.is_dir(follow_symlinks=False)):
            continue
        pid = int(m.group(1))
        if pid == os.getpid() or _pid_alive(pid):
            continue
        shutil.rmtree(e.path, ignore_errors=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
