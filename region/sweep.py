"""Sweeps of the stability region over grids of parameters, in parallel on Dask.

``sweep({"mu": [0.8, 1.0], "beta": [0.6, 0.7]}, speeds=[30, 40])`` computes the region for
every combination of vehicle parameters and every speed. By default it starts a local Dask
distributed cluster on loopback (``n_workers`` processes, one thread each); pass
``client=`` an existing ``dask.distributed.Client`` or ``address=`` a scheduler address to
use another cluster. Results are gathered into one :class:`SweepResult` whose arrays are
indexed ``[*grid, speed, Tb]``. Dask is an optional dependency (``pip install
"vehstab[dask]"``); ``executor="serial"`` runs the same jobs here, without it.
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vehstab.core.executor import parallel_map
from vehstab.core.settings import typed
from vehstab.models import Vehicle
from vehstab.models.family import vehicle_arg

from .speed import region_task
from .stability import RegionSettings, StabilityRegion

__all__ = ["SweepResult", "sweep"]


@dataclass(frozen=True)
class SweepResult:
    """Regions over a parameter grid and speeds, gathered.

    Attributes
    ----------
    names : tuple of str
        Swept vehicle parameters.
    values : tuple of ndarray
        Their grid values.
    speeds : ndarray
    tb : ndarray
        Braking torques [N m] at which ``delta_max`` is tabulated.
    delta_max : ndarray ``(*grid, n_speeds, n_tb)``
        Largest steering angle of the connected region [rad] (NaN: unbounded to the limit).
    area : ndarray ``(*grid, n_speeds)``
        Region areas [rad N m].
    regions : tuple of StabilityRegion
        In the order of ``itertools.product(*values, speeds)``.
    """

    names: tuple[str, ...]
    values: tuple[np.ndarray, ...]
    speeds: np.ndarray
    tb: np.ndarray
    delta_max: np.ndarray
    area: np.ndarray
    regions: tuple[StabilityRegion, ...] = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {"names": list(self.names), "values": [v.tolist() for v in self.values],
                "speeds": self.speeds.tolist(), "tb": self.tb.tolist(),
                "delta_max": np.where(np.isnan(self.delta_max), None,
                                      self.delta_max).tolist(),
                "area": self.area.tolist(), "regions": [r.to_dict() for r in self.regions]}

    def save(self, path: str | Path, vehicle: Vehicle | None = None) -> Path:
        from vehstab.core.io import result_metadata, write_json

        return write_json(path, {"metadata": result_metadata(vehicle, command="sweep"),
                                 "sweep": self.to_dict()})


def sweep(
    grid: Mapping[str, Sequence[float]],
    speeds: Sequence[float] = (30.0, 40.0, 50.0),
    vehicle: Vehicle | None = None,
    settings: RegionSettings | None = None,
    *,
    client: Any = None,
    address: str | None = None,
    executor: str | None = None,
    n_workers: int = 2,
    progress: bool = True,
    n_tb_out: int = 91,
) -> SweepResult:
    """Stability regions for every combination of ``grid`` (vehicle parameter names of
    :func:`~vehstab.models.param_names`) and every speed [m/s].

    Parameters
    ----------
    grid : mapping name -> values
    client : dask.distributed.Client, optional
        Use this client.
    address : str, optional
        Connect to this scheduler (``tcp://host:port``).
    executor : {"serial"}, optional
        Run here without Dask.
    n_workers : int
        Worker processes of the local cluster started when neither ``client`` nor
        ``address`` is given.
    """
    vehicle = vehicle_arg(vehicle)
    st = typed(settings, RegionSettings, "settings").for_vehicle(vehicle)
    names = tuple(grid)
    values = tuple(np.asarray(grid[n], float) for n in names)
    for n, v in zip(names, values, strict=True):
        vehicle.with_values({n: float(v[0])})  # validates the name (and a value)
        if v.ndim != 1 or v.size == 0:
            raise ValueError(f"grid[{n!r}] must be a non-empty list of numbers")
    sp = np.asarray(sorted(float(s) for s in speeds))
    combos = list(itertools.product(*[v.tolist() for v in values]))
    jobs = []
    for combo in combos:
        veh = vehicle.with_values(dict(zip(names, combo, strict=True)))
        for v in sp:
            jobs.append((float(v), veh.to_dict(), st.to_dict()))
    if executor == "serial":
        res = parallel_map(region_task, jobs, None, progress, desc="sweep")
    elif executor is not None:
        raise ValueError(f"executor must be 'serial' or None, got {executor!r}")
    else:
        res = _on_dask(jobs, client, address, n_workers, progress)
    regions = tuple(StabilityRegion.from_dict(d) for d in res)
    tb = np.linspace(*st.tb_range, n_tb_out)
    shape = tuple(v.size for v in values) + (sp.size,)
    dm = np.array([r.delta_max(tb) for r in regions]).reshape(*shape, tb.size)
    area = np.array([r.area for r in regions]).reshape(shape)
    return SweepResult(names, values, sp, tb, dm, area, regions)


def _on_dask(jobs: list[Any], client: Any, address: str | None, n_workers: int,
             progress: bool) -> list[Any]:
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ValueError("sweep on Dask needs the dask extra: pip install 'vehstab[dask]' "
                         "(or pass executor='serial')") from exc
    if client is not None:
        return parallel_map(region_task, jobs, client, progress, desc="sweep")
    if address is not None:
        with Client(address) as c:
            return parallel_map(region_task, jobs, c, progress, desc="sweep")
    import logging

    # our own local cluster: its workers' and nannies' log lines (task cancellations when a
    # run is interrupted, a nanny's restart attempts) are not the user's concern; errors
    # reach the user through the tasks' results
    from vehstab.core.proc import signals_deferred

    with contextlib.ExitStack() as stack:
        # the workers start with Ctrl-C ignored (they leave it to this process, which closes
        # the cluster, instead of each printing a traceback), and a SIGTERM meanwhile waits
        # until the cluster is registered for closing
        with signals_deferred():
            cluster = stack.enter_context(LocalCluster(
                n_workers=n_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, silence_logs=logging.CRITICAL))
        c = stack.enter_context(Client(cluster))
        return parallel_map(region_task, jobs, c, progress, desc="sweep")
