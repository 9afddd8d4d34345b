"""Verification of the stability region by the energy method, with and without the
inertia force.

Each cell of a (delta, Tb) grid is simulated from the paper's initial state
``(vx, 0.1, 0.1, vx/Re, vx/Re)`` with the energy budget (:mod:`vehstab.models.energy`)
and a spin stop at 0.5 rad, in the original system (speed falling) and in the paper's
inertia-force system (``FI = Tb/Re + Fwx(vx0)``, speed nearly held). Two criteria classify
the trajectory from its energies alone:

``paper``
    The paper's test: stable when the lateral-plus-yaw kinetic energy at the end is at most
    that at the start. It misclassifies stable turns: a steady turn *needs* lateral and yaw
    energy (cases 1 and 2 settle while it rises from 22.5 J to 63 J and 164 J), so it calls
    most of the region unstable.
``energy_share`` (the criterion used)
    The share of the translational kinetic energy that is lateral,
    ``xi = E_lat / (E_long + E_lat) = sin^2(sideslip)``. A steady turn holds it small and
    nearly constant; in a spin the body-frame exchange term ``m vx vy r`` pumps
    longitudinal energy into lateral motion and ``xi`` grows towards 1. Stable when the run
    is not stopped as a spin and ``xi`` stays below ``sin^2(0.15 rad)`` over the last fifth
    of the run (0.15 rad is the closed-loop stability criterion's sideslip limit: one
    threshold for the project, not tuned to the region).

The maps are compared with the bifurcation region: the region connected to straight
driving (:meth:`StabilityRegion.contains`) and all stable components found (the energy
method cannot tell components apart). Every disagreeing cell gets a reason:

* ``outside_basin``: a stable equilibrium exists (region) but the run from the fixed start
  spins: the start lies outside its basin (near the fold a saddle sits close to the stable
  focus);
* ``slow_divergence``: the region says unstable but the run has not left the threshold by
  its end (a weakly unstable equilibrium, or the speed falling during the run);
* ``transient``: the region says stable, the run does not spin, but its energy share is
  still above the threshold at the end.

The **frozen-speed** map (speed held: the system of the region and the basin) is also
compared with "a stable equilibrium exists and the start lies in its basin", the start
classified by :mod:`vehstab.region.basin` (``agreement_basin``, ``iou_basin``); its
disagreements are re-classified (``reasons["basin"]``):

* ``still_moving``: the energy run ends (``t_final``) before the start's fate shows: it
  spins later, lingers near a saddle past the basin's horizon, or returns later than the
  last fifth of the energy run;
* ``other_attractor``: the start ends at another attractor (another stable equilibrium, a
  locked-wheel slide) that the energy criterion also calls stable;
* ``slow_divergence``: no stable connected equilibrium exists and the run has not left the
  threshold by its end;
* ``steady_sideslip_above_limit``: the start returns to a turn whose own sideslip exceeds
  the criterion's 0.15 rad;
* ``integrators_disagree``: neither of these (the two integrators differ): none is
  expected.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vehstab.core.settings import check_fields
from vehstab.core.status import Status
from vehstab.models import SimulationSettings, Vehicle, simulate
from vehstab.models.family import family_of, vehicle_arg, vehicle_from_dict

from .stability import RegionSettings, StabilityRegion, stability_region

__all__ = ["energy_share_stable", "paper_stable", "EnergyMap", "energy_map",
           "Verification", "verify_region", "SHARE_LIMIT", "DELTA_VALID", "plot_verification",
           "agreement_and_iou"]

#: The systems an energy map simulates: the original one (speed falling), the paper's
#: inertia-force one (speed nearly held) and the frozen-speed one (speed held: the system the
#: region and the basin are defined on).
FORMS = ("original", "paper", "frozen")

#: Largest lateral share of translational kinetic energy of a stable run: sin^2(0.15 rad).
SHARE_LIMIT = float(np.sin(0.15) ** 2)

#: Largest ``|delta|`` [rad] a verification grid may hold: far beyond the front tyre's
#: saturation (its lateral force peaks near 0.1 rad) the model is no longer a car, and an
#: energy map there would mark the sliding front axle as "stable".
DELTA_VALID = 0.35


def _check_grid(d: np.ndarray, t: np.ndarray) -> None:
    if d.size == 0 or t.size == 0 or not (np.all(np.isfinite(d)) and np.all(np.isfinite(t))):
        raise ValueError("delta and Tb must be non-empty grids of finite numbers")
    if np.any(np.abs(d) > DELTA_VALID):
        raise ValueError(f"delta: {float(np.max(np.abs(d))):g} rad is outside the allowed range "
                         f"[-{DELTA_VALID:g}, {DELTA_VALID:g}] rad (beyond it the front tyre is "
                         "far past saturation: the model no longer describes a car)")
    if np.any(t < 0):
        raise ValueError("Tb: braking torques must be >= 0 N m")


def _forms(vehicle: Any) -> tuple[str, ...]:
    """The systems an energy map runs for ``vehicle``: :data:`FORMS` less the paper's
    inertia-force system where its family has none (CommonRoad's car)."""
    from vehstab.models import ModelForm
    from vehstab.models.family import family

    return tuple(f for f in FORMS if f != "paper" or ModelForm.PAPER in family(vehicle).forms)



def paper_stable(budget: Any) -> bool:
    """The paper's test: lateral-plus-yaw kinetic energy at the end <= at the start."""
    ly = budget.lateral_yaw
    return bool(ly[-1] <= ly[0])


def energy_share_stable(budget: Any, spun: bool) -> bool:
    """The energy-share criterion (module docstring)."""
    if spun:
        return False
    k = budget.kinetic
    xi = k[:, 1] / np.maximum(k[:, 0] + k[:, 1], 1e-300)
    tail = budget.t >= budget.t[0] + 0.8 * (budget.t[-1] - budget.t[0])
    return bool(np.max(xi[tail]) < SHARE_LIMIT)


def _row(job: tuple[dict[str, Any], float, float, tuple[float, ...], str, float, float]
         ) -> list[tuple[bool, bool, bool, float, float, bool]]:
    """One row of a map (fixed delta): per Tb (energy_share, paper, spun, share at the
    end, budget closure error, failed)."""
    vdict, vx, delta, tbs, form, t_final, rtol = job
    v = vehicle_from_dict(vdict)
    w = vx / v.Re
    if form == "frozen":
        return [_frozen_cell(v, vx, delta, tb, t_final, rtol) for tb in tbs]
    st = SimulationSettings(energy=True, rtol=rtol, atol=rtol * 1e-1, max_sideslip=0.5)
    out = []
    for tb in tbs:
        kw: dict[str, Any] = {"form": "paper", "vx0": vx} if form == "paper" else {}
        tr = simulate([vx, 0.1, 0.1, w, w], [delta, tb], t_final, v, dt=0.05, settings=st,
                      **kw)
        E = tr.energy()
        spun = bool(tr.events) and tr.events[-1].kind == "spin"
        failed = not tr.status.ok
        k = E.kinetic
        xi_end = float(k[-1, 1] / max(k[-1, 0] + k[-1, 1], 1e-300))
        out.append((energy_share_stable(E, spun) and not failed,
                    paper_stable(E) and not failed, spun,
                    xi_end, E.max_relative_error, failed))
    return out


def _frozen_cell(v: Vehicle, vx: float, delta: float, tb: float, t_final: float,
                 rtol: float) -> tuple[bool, bool, bool, float, float, bool]:
    """One cell of the frozen-speed system (speed held at ``vx``): its kinetic energies
    from the states (``E_long = m vx^2 / 2`` is constant, ``E_lat = m vy^2 / 2``, yaw
    ``Iz r^2 / 2``), the same two criteria; no work terms to close (budget error 0)."""
    st = SimulationSettings(rtol=rtol, atol=rtol * 1e-1, max_sideslip=0.5)
    w = vx / v.Re
    tr = simulate([0.1, 0.1, w, w], [delta, tb], t_final, v, form="equivalent", vx=vx,
                  dt=0.05, settings=st)
    spun = bool(tr.events) and tr.events[-1].kind == "spin"
    failed = not tr.status.ok
    vy, r = tr.x[:, 0], tr.x[:, 1]
    xi = vy ** 2 / (vx ** 2 + vy ** 2)
    tail = tr.t >= tr.t[0] + 0.8 * (tr.t[-1] - tr.t[0])
    share_ok = not spun and bool(np.max(xi[tail]) < SHARE_LIMIT)
    from vehstab.models import kinetic_energies

    X = np.column_stack([np.full_like(vy, vx), vy, r, tr.x[:, 2], tr.x[:, 3]])
    E = kinetic_energies(X, v.to_vector())  # the family's own mass and inertias
    lat_yaw = E[:, 1] + E[:, 2]
    return (share_ok and not failed, bool(lat_yaw[-1] <= lat_yaw[0]) and not failed, spun,
            float(xi[-1]), 0.0, failed)


@dataclass(frozen=True)
class EnergyMap:
    """Energy-method classification over a (delta, Tb) grid at one initial speed.

    Attributes
    ----------
    vx : float [m/s]
    form : {"original", "paper", "frozen"}
    delta : ndarray (nd,) [rad]
    Tb : ndarray (nt,) [N m]
    stable : ndarray (nd, nt) bool
        The energy-share criterion.
    paper : ndarray (nd, nt) bool
        The paper's criterion.
    spun : ndarray (nd, nt) bool
        The run ended by the spin stop.
    share_end : ndarray (nd, nt)
        Lateral share of translational kinetic energy at the end.
    budget_error : ndarray (nd, nt)
        Energy budget closure, relative to the initial kinetic energy.
    failed : ndarray (nd, nt) bool
        The simulation failed (integrator or chattering): never counted as stable, and
        reported in the summary's ``failed_runs``.
    """

    vx: float
    form: str
    delta: np.ndarray
    Tb: np.ndarray
    stable: np.ndarray
    paper: np.ndarray
    spun: np.ndarray
    share_end: np.ndarray
    budget_error: np.ndarray
    failed: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EnergyMap:
        """Inverse of :meth:`to_dict` (checks that the arrays fit the grid)."""
        d = check_fields(cls, d, "energy map")
        delta, tb = np.asarray(d["delta"], float), np.asarray(d["Tb"], float)
        arrays = {}
        for k, dtype in (("stable", bool), ("paper", bool), ("spun", bool),
                         ("share_end", float), ("budget_error", float), ("failed", bool)):
            a = np.asarray(d[k], dtype)
            if a.shape != (delta.size, tb.size):
                raise ValueError(f"energy map: {k} has shape {a.shape}, the grid is "
                                 f"({delta.size}, {tb.size})")
            arrays[k] = a
        return cls(float(d["vx"]), str(d["form"]), delta, tb, **arrays)


def energy_map(vx: float, delta: Sequence[float], Tb: Sequence[float],
               vehicle: Vehicle | None = None, *, form: str = "original",
               t_final: float = 5.0, rtol: float = 1e-7, executor: Any = None,
               progress: bool = False) -> EnergyMap:
    """Simulate every (delta [rad], Tb [N m]) cell from the paper's initial state at ``vx``
    [m/s] and classify it (module docstring). ``executor``: processes or a Dask client
    (one job per delta row)."""
    from vehstab.core.executor import parallel_map

    if form not in FORMS:
        raise ValueError(f"form = {form!r} must be 'original', 'paper' (inertia force) or "
                         "'frozen' (the frozen-speed system)")
    if not (np.isfinite(vx) and vx > 1.0):
        raise ValueError(f"vx = {vx!r} m/s is outside the allowed range (1, inf)")
    vehicle = vehicle_arg(vehicle)
    if form not in _forms(vehicle):
        raise ValueError(f"form = {form!r}: the {family_of(vehicle)} family has no "
                         "inertia-force (paper) system; its maps are 'original' and 'frozen'")
    d = np.asarray(delta, float).ravel()
    t = np.asarray(Tb, float).ravel()
    _check_grid(d, t)
    jobs = [(vehicle.to_dict(), float(vx), float(di), tuple(map(float, t)), form,
             float(t_final), float(rtol)) for di in d]
    rows = parallel_map(_row, jobs, executor, progress, desc=f"energy map ({form})")
    a = np.array(rows, dtype=object)
    return EnergyMap(float(vx), form, d, t, a[:, :, 0].astype(bool), a[:, :, 1].astype(bool),
                     a[:, :, 2].astype(bool), a[:, :, 3].astype(float),
                     a[:, :, 4].astype(float), a[:, :, 5].astype(bool))


def _components_contain(region: StabilityRegion, delta: float, Tb: float) -> bool:
    """Inside a stable component found beside the connected region (at the nearest
    sampled Tb, within half a sample spacing)."""
    comps = region.components
    if not comps:
        return False
    tbs = np.array(sorted({c["Tb"] for c in comps}))
    k = float(tbs[np.argmin(np.abs(tbs - Tb))])
    lo, hi = region.settings.tb_range
    if abs(k - Tb) > 0.5 * (hi - lo) / max(region.settings.n_tb - 1, 1):
        return False
    return any(c["delta_lo"] <= abs(delta) <= c["delta_hi"] for c in comps if c["Tb"] == k)


@dataclass(frozen=True)
class Verification:
    """Energy maps against the bifurcation region at one speed.

    Attributes
    ----------
    maps : dict of EnergyMap
        ``"original"`` and ``"paper"`` (inertia force).
    region_connected, region_all : ndarray (nd, nt) bool
        The region connected to straight driving, and with all stable components.
    summary : dict
        ``agreement``, ``iou`` (energy-share criterion, original system, against the
        connected region), ``agreement_equivalent``, ``iou_equivalent`` (inertia-force
        system), the same against all components (``*_all``), the paper criterion's
        agreement, the largest budget closure error, and the disagreement reasons.
    reasons : dict of ndarray (nd, nt) str
        Per system, why a cell disagrees ("" where it agrees).
    """

    maps: dict[str, EnergyMap]
    region_connected: np.ndarray
    region_all: np.ndarray
    summary: dict[str, Any]
    reasons: dict[str, np.ndarray]

    @property
    def status(self) -> Status:
        """``success``, or ``partial`` when some simulations failed (never counted as
        stable; their number is ``summary["failed_runs"]``) or some cells' equilibrium
        solves for the basin comparison did (``summary["basin_failed_cells"]``)."""
        bad = self.summary.get("failed_runs", 0) or self.summary.get("basin_failed_cells", 0)
        return Status.PARTIAL if bad else Status.SUCCESS

    def to_dict(self) -> dict[str, Any]:
        return {"maps": {k: m.to_dict() for k, m in self.maps.items()},
                "region_connected": self.region_connected.tolist(),
                "region_all": self.region_all.tolist(), "summary": self.summary,
                "reasons": {k: r.tolist() for k, r in self.reasons.items()},
                "status": self.status.value}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Verification:
        """Inverse of :meth:`to_dict`."""
        d = {k: v for k, v in d.items() if k != "status"}  # derived
        d = check_fields(cls, d, "verification")
        maps = {k: EnergyMap.from_dict(m) for k, m in d["maps"].items()}
        return cls(maps, np.asarray(d["region_connected"], bool),
                   np.asarray(d["region_all"], bool), dict(d["summary"]),
                   {k: np.asarray(r, dtype=object) for k, r in d["reasons"].items()})


def agreement_and_iou(a: Any, b: Any) -> tuple[float, float]:
    """Two boolean maps of the same grid compared: the share of cells where they agree, and
    their intersection over union (``|a & b| / |a | b|``; 1 when both are empty)."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    if a.shape != b.shape:
        raise ValueError(f"maps of different shapes {a.shape} and {b.shape}")
    inter = np.sum(a & b)
    union = np.sum(a | b)
    return float(np.mean(a == b)), float(inter / union) if union else 1.0


def verify_region(vx: float, delta: Sequence[float] | None = None,
                  Tb: Sequence[float] | None = None, vehicle: Vehicle | None = None, *,
                  region: StabilityRegion | None = None, t_final: float = 5.0,
                  executor: Any = None, progress: bool = False) -> Verification:
    """Energy maps (original and inertia-force systems) against the bifurcation region at
    ``vx`` [m/s]; default grid 30 x 30 over delta 0..0.05 rad, Tb 0..800 N m (times the
    family's :attr:`~vehstab.models.family.ModelFamily.torque_scale`: 0..3040 N m on
    CommonRoad's BMW). A family without the inertia-force system (CommonRoad's) has no
    ``paper`` map: its ``*_equivalent`` summary entries are None."""
    from vehstab.models.family import family

    vehicle = vehicle_arg(vehicle)
    fam = family(vehicle)
    forms = _forms(vehicle)
    d = np.linspace(0.0, 0.05, 30) if delta is None else np.asarray(delta, float).ravel()
    t = np.linspace(0.0, 800.0 * fam.torque_scale(vehicle), 30) if Tb is None else \
        np.asarray(Tb, float).ravel()
    _check_grid(d, t)
    dlim = max(0.2, 1.01 * float(np.max(np.abs(d))))
    if region is None:
        top = max(fam.default_tb_range(vehicle)[1], float(t.max()))
        region = stability_region(vx, vehicle, RegionSettings(
            tb_range=(0.0, top), components=True, delta_limit=dlim))
    elif not isinstance(region, StabilityRegion):
        raise TypeError(f"region must be a StabilityRegion, got {type(region).__name__}")
    elif region.settings.delta_limit < float(np.max(np.abs(d))) or \
            region.settings.tb_range[1] < float(t.max()):
        raise ValueError(f"region: it covers |delta| <= {region.settings.delta_limit:g} rad and "
                         f"Tb <= {region.settings.tb_range[1]:g} N m, the grid reaches "
                         f"{float(np.max(np.abs(d))):g} rad and {float(t.max()):g} N m")
    conn = np.array([[bool(region.contains(di, ti)) for ti in t] for di in d])
    allc = conn | np.array([[_components_contain(region, di, ti) for ti in t] for di in d])
    maps = {f: energy_map(vx, d, t, vehicle, form=f, t_final=t_final, executor=executor,
                          progress=progress) for f in forms}
    summary: dict[str, Any] = {"vx": float(vx), "grid": [int(d.size), int(t.size)],
                               "t_final": t_final, "criterion": "energy_share",
                               "share_limit": SHARE_LIMIT, "model_family": fam.name,
                               "forms": list(forms)}
    reasons = {}
    for f, tag in (("original", ""), ("paper", "_equivalent"), ("frozen", "_frozen")):
        if f not in maps:
            for k in ("agreement", "iou", "agreement_all", "iou_all",
                      "paper_criterion_agreement", "disagreement"):
                summary[k + tag] = None
            continue
        m = maps[f]
        summary["agreement" + tag], summary["iou" + tag] = agreement_and_iou(m.stable, conn)
        summary["agreement_all" + tag], summary["iou_all" + tag] = agreement_and_iou(m.stable,
                                                                                     allc)
        summary["paper_criterion_agreement" + tag] = agreement_and_iou(m.paper, conn)[0]
        r = np.full(m.stable.shape, "", dtype=object)
        r[conn & ~m.stable & m.spun] = "outside_basin"
        r[conn & ~m.stable & ~m.spun] = "transient"
        r[~conn & m.stable] = "slow_divergence"
        r[m.failed] = "failed_run"  # never counted stable, whatever the region says
        reasons[f] = r
        summary["disagreement" + tag] = {k: int(np.sum(r == k)) for k in
                                         ("outside_basin", "transient", "slow_divergence",
                                          "failed_run")}
    summary["budget_max_rel_error"] = float(max(np.max(maps[f].budget_error)
                                                for f in ("original", "paper") if f in maps))
    summary["n_runs"] = int(len(forms) * d.size * t.size)
    summary["failed_runs"] = int(sum(int(np.sum(m.failed)) for m in maps.values()))
    # the frozen-speed map against "a stable equilibrium exists and the start lies in its
    # basin", the start classified by the basin's own integrator (region/basin.py)
    from .basin import BasinSettings, Outcome, start_outcomes

    # its horizon follows the slowest modes; the Lyapunov samples set only its return test
    bst = BasinSettings(lyapunov_samples=4800)
    so = start_outcomes([0.1, 0.1, vx / vehicle.Re, vx / vehicle.Re], vx, d, t, vehicle, bst,
                        executor=executor, progress=progress)
    fz = maps["frozen"]
    summary["agreement_basin"], summary["iou_basin"] = agreement_and_iou(fz.stable,
                                                                         so.in_basin)
    r = np.full(fz.stable.shape, "", dtype=object)
    ins = so.in_basin
    # the energy criterion says stable, the basin says the start does not return
    r[fz.stable & ~ins & so.other] = "other_attractor"
    r[fz.stable & ~ins & ~so.other & (so.outcome == Outcome.UNDECIDED)] = "still_moving"
    r[fz.stable & ~ins & ~so.other & (so.outcome == Outcome.OTHER)] = "other_attractor"
    r[fz.stable & ~ins & ~so.other & (so.outcome == -1)] = "slow_divergence"
    # a spin after the energy run's end: that run was still on its way out
    spun = fz.stable & ~ins & ~so.other & (so.outcome == Outcome.SPUN)
    r[spun & (so.time > float(t_final))] = "still_moving"
    r[spun & ~(so.time > float(t_final))] = "integrators_disagree"
    # the basin says it returns, the energy criterion says unstable
    big_slip = np.sin(np.nan_to_num(so.sideslip)) ** 2 >= SHARE_LIMIT
    late = so.time > 0.8 * float(t_final)
    r[~fz.stable & ins & big_slip] = "steady_sideslip_above_limit"
    r[~fz.stable & ins & ~big_slip & late] = "still_moving"
    r[~fz.stable & ins & ~big_slip & ~late] = "integrators_disagree"
    r[fz.failed] = "failed_run"
    # a cell whose equilibrium solve failed is not "outside the basin": it says so
    r[so.failed & (fz.stable != ins)] = "basin_failed"
    reasons["basin"] = r
    summary["disagreement_basin"] = {k: int(np.sum(r == k)) for k in (
        "other_attractor", "still_moving", "slow_divergence", "steady_sideslip_above_limit",
        "integrators_disagree", "failed_run", "basin_failed")}
    summary["basin_failed_cells"] = int(np.sum(so.failed))
    summary["basin_cells"] = int(ins.sum())
    summary["basin_map"] = ins.tolist()
    summary["region_cells_start_outside_basin"] = int(np.sum(conn & ~ins))
    return Verification(maps, conn, allc, summary, reasons)


def plot_verification(v: Verification, fig: Any = None) -> Any:
    """The energy maps of the three systems with the region's boundary drawn over them;
    cells coloured by the criterion, disagreements marked by reason. The frozen-speed
    panel is compared with "a stable equilibrium exists and the start is in its basin"
    (dashed) as well as with the region."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    panels = [("original", "original system (speed falling)", "", "original"),
              ("paper", "with the inertia force (paper form)", "_equivalent", "paper")]
    panels = [pn for pn in panels if pn[0] in v.maps]
    if "frozen" in v.maps and "basin" in v.reasons:
        panels.append(("frozen", "frozen speed, against the basin", "_basin", "basin"))
    fig = fig or plt.figure(figsize=(5.2 * len(panels) + 1.5, 5.4), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(panels), sharey=True))
    cmap = ListedColormap(["#e9a3a3", "#a3d9a5"])
    marks = {"outside_basin": ("x", "k"), "transient": ("+", "tab:blue"),
             "slow_divergence": ("o", "tab:purple"), "still_moving": ("+", "tab:blue"),
             "other_attractor": ("s", "tab:orange"),
             "steady_sideslip_above_limit": ("D", "tab:brown"),
             "integrators_disagree": ("*", "r"), "failed_run": ("v", "r"),
             "basin_failed": ("v", "m")}
    for ax, (f, title, tag, rkey) in zip(axes, panels, strict=True):
        m = v.maps[f]
        im = ax.pcolormesh(m.delta, m.Tb, m.stable.T.astype(float), cmap=cmap, vmin=0, vmax=1,
                           shading="nearest")
        ax.contour(m.delta, m.Tb, v.region_connected.T.astype(float), levels=[0.5],
                   colors="k", linewidths=1.5)
        ax.plot([], [], "k-", label="bifurcation region boundary (connected)")
        if rkey == "basin" and "basin_map" in v.summary:
            bm = np.asarray(v.summary["basin_map"], float)
            if 0 < bm.sum() < bm.size:
                ax.contour(m.delta, m.Tb, bm.T, levels=[0.5], colors="k", linewidths=1.2,
                           linestyles="--")
            ax.plot([], [], "k--", label="start inside the basin")
        for reason, (mk, col) in marks.items():
            ij = np.argwhere(v.reasons[rkey] == reason)
            if len(ij):
                ax.plot(m.delta[ij[:, 0]], m.Tb[ij[:, 1]], mk, color=col, ms=4, ls="",
                        label=f"disagrees: {reason.replace('_', ' ')} ({len(ij)})")
        ax.set_title(f"{title}\nagreement {v.summary['agreement' + tag]:.3f}, "
                     f"IoU {v.summary['iou' + tag]:.3f}", fontsize=9)
        ax.set_xlabel("steering angle delta [rad]")
        ax.legend(fontsize=7, loc="upper left")
    axes[0].set_ylabel("braking torque Tb [N m]")
    cb = fig.colorbar(im, ax=list(axes), ticks=[0.25, 0.75])
    cb.ax.set_yticklabels(["unstable (energy share)", "stable (energy share)"])
    fig.suptitle(f"Energy-method verification at vx = {v.summary['vx']:g} m/s, start "
                 f"(vx, 0.1 m/s, 0.1 rad/s, vx/Re, vx/Re), {v.summary['t_final']:g} s",
                 fontsize=10)
    return fig
