"""The paper, end to end: one report from the built-in vehicle (``vehstab paper``).

:func:`paper_report` runs every part of Wang et al. (2023) with vehstab and writes
``report.md`` and ``report.html`` (figures embedded), every figure as a PNG under
``figures/`` and every table as a CSV under ``tables/``, plus ``report.json`` (the
numbers, the parameters, the package versions). A section per part:

1. the model and its validation (the printed table's derivatives, the three simulation
   cases);
2. the equilibria of the paper's configuration beside the paper's printed saddle table;
3. the bifurcation diagram in the braking torque and phase portraits;
4. the 2-D regions at 30, 40 and 50 m/s with every boundary kind;
5. the fitted 3-D region, and what the model says about the paper's 500 N m sentence;
6. the energy-dissipation verification, with and without the inertia force;
7. the region-constrained MPC in closed loop (the scenario suite).

The regions, the 3-D region, the energy maps and the closed-loop runs are cached
(``$VEHSTAB_CACHE/paper``, keyed by the part's settings, the vehicle, the package version
and a hash of its source), so a second run reuses them. ``fast=True`` runs
coarser grids and fewer closed-loop runs (for CI); the report says which.
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

__all__ = ["PaperSettings", "Report", "paper_report", "PARTS"]

PARTS = ("model", "equilibria", "bifurcation", "regions", "region3d", "energy", "mpc")


@dataclass(frozen=True)
class PaperSettings:
    """How much of the study :func:`paper_report` runs.

    Attributes
    ----------
    fast : bool
        Coarse grids and few closed-loop runs (about a minute on 2 cores) instead of the
        full study (about 10 minutes).
    speeds_3d : tuple of float
        Speeds [m/s] of the 3-D region (default: 30..50 every 1 m/s; fast: every 5).
    verify_grid : (int, int)
        Cells in (delta, Tb) of the energy verification (default 30 x 30; fast 8 x 8).
    mpc_speeds : tuple of float
        Initial speeds [m/s] of the closed-loop suite (default 30, 40, 50; fast 40).
    workers : int
        Processes for the region over speed, the energy maps and the closed-loop suite.
    """

    fast: bool = False
    speeds_3d: tuple[float, ...] = ()
    verify_grid: tuple[int, int] = (0, 0)
    mpc_speeds: tuple[float, ...] = ()
    workers: int = 2

    def __post_init__(self) -> None:
        if not self.speeds_3d:
            step = 5.0 if self.fast else 1.0
            object.__setattr__(self, "speeds_3d",
                               tuple(float(v) for v in np.arange(30.0, 50.0 + 1e-9, step)))
        if self.verify_grid == (0, 0):
            object.__setattr__(self, "verify_grid", (8, 8) if self.fast else (30, 30))
        if not self.mpc_speeds:
            object.__setattr__(self, "mpc_speeds", (40.0,) if self.fast else (30.0, 40.0, 50.0))
        if len(self.speeds_3d) < 2:
            raise ValueError("speeds_3d must hold at least two speeds (the fit needs them)")
        if not all(2 <= n <= 400 for n in self.verify_grid):
            raise ValueError(f"verify_grid = {self.verify_grid!r}: each must lie in [2, 400]")
        if not 1 <= self.workers <= 64:
            raise ValueError(f"workers = {self.workers!r} is outside the allowed range [1, 64]")

    def to_dict(self) -> dict[str, Any]:
        return {"fast": self.fast, "speeds_3d": list(self.speeds_3d),
                "verify_grid": list(self.verify_grid), "mpc_speeds": list(self.mpc_speeds),
                "workers": self.workers}


@dataclass(frozen=True)
class Report:
    """What :func:`paper_report` wrote: the folder, the sections' Markdown, the figures'
    and tables' paths (relative to ``out``), and the numbers of ``report.json``
    (read-only)."""

    out: Path
    sections: tuple[tuple[str, str], ...]
    figures: tuple[Path, ...]
    tables: tuple[Path, ...]
    numbers: Mapping[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return {"out": str(self.out), "sections": [list(t) for t in self.sections],
                "figures": [str(p) for p in self.figures],
                "tables": [str(p) for p in self.tables], "numbers": dict(self.numbers)}


class _Writer:
    """Collects the sections' figures, tables and numbers into the output folder (the
    :class:`Report` is made from them at the end)."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.figures: list[Path] = []
        self.tables: list[Path] = []
        self.numbers: dict[str, Any] = {}
        (tmp / "figures").mkdir(exist_ok=True)
        (tmp / "tables").mkdir(exist_ok=True)

    def figure(self, fig: Any, name: str, caption: str) -> str:
        from vehstab.core.io import save_figure

        path = save_figure(fig, self.tmp / "figures" / f"{name}.png")
        self.figures.append(Path("figures") / path.name)
        return f"![{caption}](figures/{path.name})\n\n*{caption}*\n"

    def table(self, name: str, header: list[str], rows: list[list[Any]], fmt: str = "{:.6g}"
              ) -> str:
        from vehstab.core.io import atomic_write_text

        def cell(v: Any) -> str:
            if isinstance(v, (float, np.floating)):
                return fmt.format(float(v))
            return str(v)

        csv = [",".join(header)] + [",".join(cell(v) for v in r) for r in rows]
        atomic_write_text(self.tmp / "tables" / f"{name}.csv", "\n".join(csv) + "\n")
        self.tables.append(Path("tables") / f"{name}.csv")
        md = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        md += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
        return "\n".join(md) + f"\n\n(`tables/{name}.csv`)\n"


_CODE_HASH: list[str] = []


def _code_hash() -> str:
    """Hash of the installed package's source: a cache entry is reused only by the code
    that wrote it (the version string alone stays the same across changes)."""
    if not _CODE_HASH:
        import vehstab
        import vehstab.models
        import vehstab.ocp
        import vehstab.region

        h = hashlib.sha256()
        for mod in (vehstab, vehstab.models, vehstab.region, vehstab.ocp):
            for f in sorted(Path(mod.__file__).parent.glob("*.py")):
                h.update(f.name.encode())
                h.update(f.read_bytes())
        _CODE_HASH.append(h.hexdigest()[:16])
    return _CODE_HASH[0]


def _cache_key(part: str, settings: dict[str, Any], vehicle: Any) -> str:
    import vehstab

    blob = json.dumps({"part": part, "settings": settings, "vehicle": vehicle.to_dict(),
                       "version": vehstab.__version__, "code": _code_hash()}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _cached(part: str, settings: dict[str, Any], vehicle: Any,
            compute: Callable[[], dict[str, Any]], decode: Callable[[Any], Any]) -> Any:
    """A part's results, ``decode``d from its JSON: loaded when this part, settings, vehicle
    and version were computed before, else computed and stored (atomically). An entry that
    does not read, parse or decode (truncated, edited, another schema) is recomputed and
    replaced, with one warning that names it."""
    import warnings

    from vehstab.core.cache import cache_dir
    from vehstab.core.io import atomic_write_text, dumps

    path = cache_dir("paper") / f"{part}_{_cache_key(part, settings, vehicle)}.json"
    if path.exists():
        try:
            return decode(json.loads(path.read_text(encoding="utf-8")))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, ValueError, KeyError,
                TypeError, AttributeError, IndexError) as e:
            warnings.warn(f"ignoring the damaged paper cache entry {path} "
                          f"({type(e).__name__}: {str(e)[:120]}); recomputing",
                          RuntimeWarning, stacklevel=2)
    res = json.loads(dumps(compute()))
    out = decode(res)  # what is stored must decode
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, dumps(res))
    return out


# --------------------------------------------------------------------------- the parts
def _part_model(w: _Writer, car: Any, st: PaperSettings, executor: Any) -> str:
    if not _is_paper(car):
        return _part_model_family(w, car, st, executor)
    import matplotlib.pyplot as plt

    from vehstab.models import build_model, paper_case, simulate
    from vehstab.reference import paper_table_saddle

    t = paper_table_saddle()
    model = build_model("paper")
    p = model.p(car, vx0=30.0)
    rows = []
    for i in range(len(t["Tb"])):
        x = [t["vx"][i], t["vy"][i], t["r"][i], t["wf"][i], t["wr"][i]]
        f = np.asarray(model.rhs(x, [0.015, t["Tb"][i]], p), float).ravel()
        rows.append([t["Tb"][i], f[1], f[2], f[0], t["dvx"][i], f[3], f[4]])
    tab = w.table("model_check", ["Tb_Nm", "dvy_m_s2", "dr_rad_s2", "dvx_m_s2",
                                  "paper_dvx_m_s2", "dwf_rad_s2", "dwr_rad_s2"], rows)
    dvx_err = max(abs(r[3] - r[4]) for r in rows)
    w.numbers["model_dvx_max_difference"] = dvx_err

    fig, axs = plt.subplots(1, 3, figsize=(14, 4), layout="constrained")
    case_rows = []
    for case in (1, 2, 3):
        x0, u = paper_case(case, car)
        run = simulate(x0, u, 5.0, car)
        case_rows.append([case, float(u[0]), float(u[1]), *_plot_case(axs, run, case, u[1])])
    _label_case_axes(axs)
    fig.suptitle("The paper's three simulation cases (30 m/s, delta = 0.015 rad, wheels "
                 "rolling freely at the start)")
    figmd = w.figure(fig, "cases", "The three simulation cases of the paper")
    tab2 = w.table("cases", ["case", "delta_rad", "Tb_Nm", "vy_end_m_s", "r_end_rad_s",
                             "vx_end_m_s", "wheel_events"], case_rows)
    return (
        "The model is the 5-state single-track model of MODEL.md (Magic Formula tyres with "
        "combined slip, wheel lock, road adhesion). At the states printed in the paper's "
        "equilibrium table (vx = 30 m/s, delta = 0.015 rad), the paper-form system's "
        "lateral, yaw and wheel derivatives vanish up to the table's rounding, and its "
        f"inertia-force derivative reproduces the printed `dvx` column to {dvx_err:.1e} "
        "m/s^2:\n\n" + tab + "\n" + figmd + "\n" + tab2)


def _plot_case(axs: Any, run: Any, case: int, tb: float) -> list[Any]:
    """Draw one simulation case on the three panels; its end state (vy, r, vx) and its
    wheel events, for the table."""
    axs[0].plot(run.t, run["vy"], label=f"case {case}: Tb = {tb:g} N m")
    axs[1].plot(run.t, run["r"], label=f"case {case}")
    axs[2].plot(run.t, run["vx"], label=f"case {case}")
    locks = "; ".join(f"{e.wheel} {e.kind} at {e.t:.3f} s" for e in run.events) or "none"
    return [float(run["vy"][-1]), float(run["r"][-1]), float(run["vx"][-1]), locks]


def _label_case_axes(axs: Any) -> None:
    for a, lab in zip(axs, ("lateral speed vy [m/s]", "yaw rate r [rad/s]",
                            "forward speed vx [m/s]"), strict=True):
        a.set_xlabel("time t [s]")
        a.set_ylabel(lab)
        a.grid(alpha=0.3)
        a.legend()


def _is_paper(car: Any) -> bool:
    from vehstab.models.family import family_of

    return family_of(car) == "paper"


def _k(car: Any) -> float:
    """The car's torque scale (1 for the paper's): the paper's torques, scaled to it."""
    from vehstab.models.family import family

    return float(family(car).torque_scale(car))


def _part_model_family(w: _Writer, car: Any, st: PaperSettings, executor: Any) -> str:
    """Another family's car: the paper's three cases with the torques scaled to its brakes,
    on the hybrid plant with the energy budget (the paper's table is the paper car's)."""
    import matplotlib.pyplot as plt

    from vehstab.models import PAPER_CASES, SimulationSettings, simulate
    from vehstab.models.family import family

    fam, k = family(car), _k(car)
    fig, axs = plt.subplots(1, 3, figsize=(14, 4), layout="constrained")
    rows, worst = [], 0.0
    for case, (vx, vy, r, delta, tb) in PAPER_CASES.items():
        u = [delta, tb * k]
        w0 = vx / car.Re
        run = simulate([vx, vy, r, w0, w0], u, 5.0, car,
                       settings=SimulationSettings(energy=True))
        err = run.energy().max_relative_error
        worst = max(worst, err)
        *ends, locks = _plot_case(axs, run, case, u[1])
        rows.append([case, delta, u[1], *ends, err, locks])
    _label_case_axes(axs)
    fig.suptitle(f"The paper's three cases on {car.name} (torques scaled by {k:.3f})")
    w.numbers["model_family"] = fam.name
    w.numbers["energy_budget_max_rel_error"] = worst
    figmd = w.figure(fig, "cases", "The paper's three cases, torques scaled to the car")
    tab = w.table("cases", ["case", "delta_rad", "Tb_Nm", "vy_end_m_s", "r_end_rad_s",
                            "vx_end_m_s", "budget_rel_error", "wheel_events"], rows)
    return (f"The car is {car.name} of the `{fam.name}` family (docs/VEHICLES.md): "
            "CommonRoad's single-track drift model with static load transfer, written in "
            "CasADi and checked against CommonRoad's own implementation in the tests "
            "(right-hand sides to 1e-9, trajectories to 1e-6). The paper's table and its "
            "inertia-force system belong to the paper's car; here are the paper's three "
            f"cases with the torques scaled to this car's brakes (x {k:.3f}: its "
            "rolling-torque limit over the paper car's), on the hybrid plant with wheel lock "
            f"and the energy budget (closed to {worst:.1e}):\n\n" + figmd + "\n" + tab)


def _part_equilibria_family(w: _Writer, car: Any, st: PaperSettings, executor: Any) -> str:
    from vehstab.region import find_equilibria

    k = _k(car)
    rows, counts = [], []
    for tb in np.linspace(0.0, 800.0 * k, 9):
        eqs = find_equilibria(30.0, 0.015, float(tb), car)
        counts.append(len(eqs))
        for e in eqs:
            rows.append([float(tb), e.vy, e.r, e.wf, e.wr, e.residual, e.type.value])
    worst = max(r[5] for r in rows)
    w.numbers["equilibria_max_residual"] = worst
    w.numbers["equilibria_counts"] = counts
    tab = w.table("equilibria", ["Tb_Nm", "vy_m_s", "r_rad_s", "wf_rad_s", "wr_rad_s",
                                 "residual", "type"], rows, fmt="{:.6g}")
    return ("Every equilibrium in the search box at 30 m/s, delta = 0.015 rad, over the "
            "braking torque (Newton from a designed start set on the exact Jacobian; largest "
            f"residual {worst:.1e}); counts {counts}:\n\n" + tab)


def _part_equilibria(w: _Writer, car: Any, st: PaperSettings, executor: Any) -> str:
    if not _is_paper(car):
        return _part_equilibria_family(w, car, st, executor)
    from vehstab.reference import paper_table_saddle
    from vehstab.region import solve_equilibrium

    t = paper_table_saddle()
    rows = []
    for i in range(len(t["Tb"])):
        g = [t["vy"][i], t["r"][i], t["wf"][i], t["wr"][i]]
        e = solve_equilibrium(t["vx"][i], 0.015, t["Tb"][i], car, guess=g)
        rows.append([t["Tb"][i], t["vy"][i], e.vy, t["r"][i], e.r, t["wf"][i], e.wf,
                     t["wr"][i], e.wr, t["fitness"][i], e.residual, e.type.value])
    worst = max(r[10] for r in rows)
    w.numbers["equilibria_max_residual"] = worst
    short = [r[0] for r in rows if abs(r[1] - r[2]) > 1e-3 or abs(r[3] - r[4]) > 1e-3]
    tab = w.table("equilibria", ["Tb_Nm", "paper_vy", "vy_m_s", "paper_r", "r_rad_s",
                                 "paper_wf", "wf_rad_s", "paper_wr", "wr_rad_s",
                                 "paper_fitness", "residual", "type"], rows, fmt="{:.6g}")
    return (
        "The paper found its equilibria with a genetic algorithm and SQP, leaving residuals "
        "(its \"fitness\") of 0.02 to 0.15. vehstab solves them by Newton's method on the exact "
        "Jacobian, from the printed states, down to the floating-point floor (largest "
        f"residual here {worst:.1e}), and classifies each by the eigenvalues of that "
        "Jacobian. The printed states agree with the exact ones to the table's four "
        "decimals" + (f", except at Tb = {', '.join(f'{v:g}' for v in short)} N m, where "
                      "the paper's solver stopped short" if short else "") + ":\n\n" + tab)


def _part_bifurcation(w: _Writer, car: Any, st: PaperSettings, executor: Any) -> str:
    import matplotlib.pyplot as plt

    from vehstab.region import bifurcation_diagram, phase_portrait

    k = _k(car)
    d = bifurcation_diagram(30.0, 0.015, 0.0, "Tb", (0.0, 800.0 * k), car)
    rows = [[s.kind, s.value, s.z[0], s.z[1], s.z[2], s.z[3]] for s in d.special_points]
    tab = w.table("special_points", ["kind", "Tb_Nm", "vy_m_s", "r_rad_s", "wf_rad_s",
                                     "wr_rad_s"], rows, fmt="{:.8g}")
    folds = [s.value for s in d.special_points if s.kind == "fold"]
    w.numbers["folds_Nm"] = folds
    ax = d.plot()
    figmd = w.figure(ax.figure, "bifurcation", "Equilibria against the braking torque at "
                     "30 m/s, delta = 0.015 rad")
    fig, axs = plt.subplots(1, 2, figsize=(13, 5.5), layout="constrained")
    tbs = (150.0, 400.0) if _is_paper(car) else (
        0.5 * folds[0], min(1.5 * folds[0], 800.0 * k)) if folds else (150.0 * k, 400.0 * k)
    for ax, tb in zip(axs, tbs, strict=True):
        phase_portrait(30.0, 0.015, tb, car).plot(ax=ax)
    figmd2 = w.figure(fig, "phase", f"Phase portraits in (vy, r) before ({tbs[0]:.0f} N m) "
                      f"and after ({tbs[1]:.0f} N m) the first fold")
    return (f"Continued in the braking torque, the equilibria of the paper's configuration "
            f"meet folds at {', '.join(f'{v:.4f}' for v in folds)} N m; every special point "
            "is located to 1e-9 N m:\n\n" + tab + "\n" + figmd + "\n" + figmd2)


def _part_regions(w: _Writer, car: Any, st: PaperSettings, executor: Any) -> str:
    from vehstab.region import StabilityRegion, stability_region

    text = []
    rows = []
    for vx in (30.0, 40.0, 50.0):
        r = _cached("region", {"vx": vx}, car, lambda v=vx: stability_region(v, car).to_dict(),
                    StabilityRegion.from_dict)
        for sg in r.segments:
            rows.append([vx, sg.kind, sg.tb_lo, sg.tb_hi, float(np.min(sg.delta)),
                         float(np.max(sg.delta))])
        text.append(w.figure(r.plot().figure, f"region_vx{vx:g}",
                             f"Stability region at {vx:g} m/s"))
    kinds = sorted({r[1] for r in rows})
    w.numbers["boundary_kinds"] = kinds
    tab = w.table("boundary_segments", ["vx_m_s", "kind", "Tb_lo_Nm", "Tb_hi_Nm",
                                        "delta_min_rad", "delta_max_rad"], rows)
    return ("The region at one speed is the set of (delta, Tb) whose equilibrium connected "
            "to straight driving is stable. Its boundary is traced exactly, piece by piece, "
            f"each piece labelled by what ends stability there ({', '.join(kinds)}):\n\n"
            + tab + "\n" + "\n".join(text))


def _part_region3d(w: _Writer, car: Any, st: PaperSettings, executor: Any) -> str:
    from vehstab.region import Region3D, region_over_speed

    R = _cached("region3d", {"speeds": list(st.speeds_3d)}, car,
                lambda: region_over_speed(st.speeds_3d, car, executor=executor,
                                          progress=False).to_dict(), Region3D.from_dict)
    f = R.fit
    rows = []
    k = _k(car)
    tbs = np.linspace(0.0, 500.0 * k, 2001)
    for v in (30.0, 40.0, 50.0):
        r = R.region(v)
        area = float(np.trapezoid(2 * r.delta_max(tbs), tbs))
        rows.append([v, area, float(r.delta_max(500.0)), r.min_tb(0.02)])
    w.numbers["fit"] = {"rms_rad": f.rms, "max_error_rad": f.max_error,
                               "inner_margin_rad": f.margin}
    w.numbers["at_500Nm"] = rows
    tab = w.table("at_500Nm", ["vx_m_s", "area_Tb_le_500_rad_Nm", "delta_max_at_500Nm_rad",
                               "min_Tb_for_0.02rad_Nm"], rows)
    fig2 = w.figure(R.plot("2d").figure, "regions_2d", "Regions over speed")
    fig3 = w.figure(R.plot("3d").figure, "region_3d", "The fitted 3-D region")
    if not _is_paper(car):
        return (f"Regions at {len(st.speeds_3d)} speeds from {st.speeds_3d[0]:g} to "
                f"{st.speeds_3d[-1]:g} m/s, fitted in closed form on Tb in "
                f"[{f.tb_domain[0]:.4g}, {f.tb_domain[1]:.4g}] N m (rms {f.rms:.1e} rad, "
                f"largest error {f.max_error:.1e} rad) with a validated inner approximation "
                f"(margin {f.margin:.1e} rad). The paper's 500 N m sentence is about the "
                f"paper's car; at the same share of this car's brakes ({500.0 * k:.0f} N m):"
                "\n\n" + fig2 + "\n" + fig3 + "\n" + tab)
    a30, a50 = rows[0][1], rows[-1][1]
    d30, d50 = rows[0][2], rows[-1][2]
    t30, t50 = rows[0][3], rows[-1][3]
    moved = "down" if d50 < d30 else "up"
    return (
        f"Regions at {len(st.speeds_3d)} speeds from {st.speeds_3d[0]:g} to "
        f"{st.speeds_3d[-1]:g} m/s, fitted in closed form (rms {f.rms:.1e} rad, largest "
        f"error {f.max_error:.1e} rad) with a validated inner approximation (margin "
        f"{f.margin:.1e} rad).\n\n" + fig2 + "\n" + fig3 + "\n"
        "**The paper's 500 N m sentence** (\"with the braking torque limited to 500 N m, "
        "raising the initial speed from 30 to 50 m/s shrinks the region markedly and moves "
        "the |delta| of its boundary point from below 0.02 rad to above 0.02 rad\"). What the "
        f"model gives: restricted to Tb <= 500 N m the region shrinks by "
        f"{100 * (1 - a50 / a30):.0f} % (area {a30:.3f} -> {a50:.3f} rad N m), as the paper "
        f"says. Its boundary point at 500 N m moves **{moved}**, from {d30:.4f} to "
        f"{d50:.4f} rad, not across 0.02 rad. What does cross 0.02 is the braking torque "
        f"needed before 0.02 rad of steering is allowed, which rises from {t30:.0f} N m "
        f"(30 m/s) to {t50:.0f} N m (50 m/s). Why: at higher speed the same steering angle "
        "asks more lateral force of tyres whose peaks do not grow, so the fold that bounds "
        "the region comes at a smaller angle for every torque. The sentence is ambiguous (a "
        "shrinking region and a growing boundary angle); the report states what the model "
        "gives and tunes nothing to it (docs/REGION.md).\n\n" + tab)


def _part_energy(w: _Writer, car: Any, st: PaperSettings, executor: Any) -> str:
    from vehstab.region import verify_region
    from vehstab.region.verify import Verification, _forms, plot_verification

    nd, nt = st.verify_grid
    delta = np.linspace(0.0, 0.05, nd)
    tb = np.linspace(0.0, 800.0 * _k(car), nt)
    v = _cached("energy", {"vx": 30.0, "grid": [nd, nt], "t_final": 5.0,
                           "systems": list(_forms(car)), "basin": 1}, car,
                lambda: verify_region(30.0, delta, tb, car, t_final=5.0,
                                      executor=executor).to_dict(), Verification.from_dict)
    s = v.summary
    w.numbers["energy"] = {k: s[k] for k in ("agreement", "iou",
                                                    "agreement_equivalent", "iou_equivalent",
                                                    "agreement_frozen", "iou_frozen",
                                                    "agreement_basin", "iou_basin",
                                                    "budget_max_rel_error")}
    def na(x: Any) -> Any:
        return "n/a (no inertia-force system)" if x is None else x

    rows = [["original (no inertia force)", s["agreement"], s["iou"],
             s["paper_criterion_agreement"]],
            ["with the inertia force", na(s["agreement_equivalent"]),
             na(s["iou_equivalent"]), na(s["paper_criterion_agreement_equivalent"])],
            ["frozen speed", s["agreement_frozen"], s["iou_frozen"],
             s["paper_criterion_agreement_frozen"]],
            ["frozen speed against 'the start lies in the basin'", s["agreement_basin"],
             s["iou_basin"], "n/a"]]
    tab = w.table("energy", ["system", "agreement", "IoU", "paper_criterion_agreement"], rows,
                  fmt="{:.3f}")
    figmd = w.figure(plot_verification(v), "energy", f"Energy maps at 30 m/s ({nd} x {nt} "
                     "cells) against the bifurcation region")
    return (f"Every cell of a {nd} x {nt} grid in (delta, Tb) at 30 m/s is simulated from "
            "(vx, 0.1, 0.1, vx/Re, vx/Re) with its energy budget (closed to "
            f"{s['budget_max_rel_error']:.1e}), classified by where the energy goes, and "
            "compared with the region; at frozen speed also with 'a stable equilibrium "
            "exists and the start lies in its basin' (see docs/VERIFY.md, docs/BASIN.md):"
            "\n\n" + tab + "\n" + figmd)


def _part_mpc(w: _Writer, car: Any, st: PaperSettings, executor: Any) -> str:
    from vehstab.ocp.closed_loop import ClosedLoopResult
    from vehstab.ocp.plots import plot_run
    from vehstab.ocp.scenarios import SCENARIOS
    from vehstab.ocp.suite import run_suite, summary_rows
    from vehstab.ocp.task import CONTROLLERS

    scen = ("brake-in-turn",) if st.fast else tuple(SCENARIOS)
    ctrl = ("ltv", "driver") if st.fast else tuple(CONTROLLERS)
    res = _cached("mpc", {"scenarios": list(scen), "controllers": list(ctrl),
                          "speeds": list(st.mpc_speeds)}, car,
                  lambda: {"runs": [r.to_dict() for r in run_suite(
                      scen, ctrl, st.mpc_speeds, car, executor=executor)]},
                  lambda d: [ClosedLoopResult.from_dict(x) for x in d["runs"]])
    rows = summary_rows(res)
    keys = list(rows[0])
    tab = w.table("mpc_summary", keys, [[r[k] for k in keys] for r in rows], fmt="{:.4g}")
    w.numbers["mpc_stable"] = {f"{r['scenario']}/{r['controller']}/{r['vx']:g}":
                                      bool(r["stable"]) for r in rows}
    figs = []
    for r in res:
        if r.scenario == "brake-in-turn" and r.vx0 == st.mpc_speeds[0]:
            figs.append(w.figure(plot_run(r), f"mpc_{r.controller}",
                                 f"brake-in-turn at {r.vx0:g} m/s, {r.controller}"))
    return (f"The region is the MPC's constraint set. Scenarios {', '.join(scen)}; controllers "
            f"{', '.join(ctrl)}; initial speeds {', '.join(f'{v:g}' for v in st.mpc_speeds)} "
            "m/s; every run on the nonlinear plant with wheel lock (docs/MPC.md):\n\n" + tab
            + "\n" + "\n".join(figs))


TITLES = {
    "model": "1. The model and its validation",
    "equilibria": "2. Equilibria beside the paper's table",
    "bifurcation": "3. Bifurcation diagram and phase portraits",
    "regions": "4. The stability region at 30, 40 and 50 m/s",
    "region3d": "5. The region over speed",
    "energy": "6. Verification by energy dissipation",
    "mpc": "7. Region-constrained MPC in closed loop",
}


#: Titles of the parts that differ on another family's car (the paper's data is its car's).
FAMILY_TITLES = {
    "model": "1. The model and the paper's three cases",
    "equilibria": "2. Equilibria over the braking torque",
}


_PART_FUNCTIONS: dict[str, Callable[[_Writer, Any, PaperSettings, Any], str]] = {
    "model": _part_model, "equilibria": _part_equilibria, "bifurcation": _part_bifurcation,
    "regions": _part_regions, "region3d": _part_region3d, "energy": _part_energy,
    "mpc": _part_mpc,
}


def _html(md: str, out: Path) -> str:
    import markdown

    body = markdown.markdown(md, extensions=["tables"])

    def embed(m: re.Match[str]) -> str:
        data = base64.b64encode((out / m.group(1)).read_bytes()).decode()
        return f'src="data:image/png;base64,{data}"'

    body = re.sub(r'src="(figures/[^"]+\.png)"', embed, body)
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.45}"
             "table{border-collapse:collapse;font-size:0.85em}td,th{border:1px solid #bbb;"
             "padding:2px 6px}img{max-width:100%}")
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>vehstab: the paper, "
            f"reproduced</title><style>{style}</style></head><body>{body}</body></html>\n")


def paper_report(out: str | Path, settings: PaperSettings | None = None, vehicle: Any = None,
                 *, progress: bool = True, executor: Any = None,
                 inputs: Sequence[str | Path] = ()) -> Report:
    """Run the whole study and write the report into the folder ``out`` (replaced whole).

    Parameters
    ----------
    out : str or Path
        Output folder: ``report.md``, ``report.html``, ``report.json``, ``figures/``,
        ``tables/``.
    settings : PaperSettings, optional
    vehicle : Vehicle, optional
        Default :func:`~vehstab.models.paper_vehicle`.
    progress : bool
        A progress bar over the seven parts (on stderr).
    executor : concurrent.futures executor, optional
        For the region over speed, the energy maps and the closed-loop suite.
    inputs : sequence of paths
        The run's input files (a parameter file): ``out`` may not hold them (it is
        replaced whole).

    Returns
    -------
    Report
    """
    import vehstab
    from vehstab.core.io import atomic_write_text, fresh_output_dir, result_metadata, write_json
    from vehstab.core.settings import typed

    st = typed(settings, PaperSettings, "settings")
    from vehstab.models.family import vehicle_arg

    car = vehicle_arg(vehicle)
    sections: list[tuple[str, str]] = []
    dest = fresh_output_dir(out, inputs=inputs, command="paper")
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(PARTS), desc="paper report", unit="part", leave=False)
    try:
        with dest as tmp:
            w = _Writer(tmp)
            for part in PARTS:
                if bar is not None:
                    bar.set_postfix_str(part)
                body = _PART_FUNCTIONS[part](w, car, st, executor)
                title = TITLES[part] if _is_paper(car) else FAMILY_TITLES.get(part,
                                                                             TITLES[part])
                sections.append((title, body))
                if bar is not None:
                    bar.update(1)
            meta = result_metadata(car, command="paper", **st.to_dict())
            mode = "fast settings (coarse grids, few runs)" if st.fast else "full settings"
            which = ("the built-in paper vehicle" if _is_paper(car) else
                     f"{car.name} (the paper's study on another vehicle family; "
                     "docs/VEHICLES.md)")
            head = (f"# Wang et al. (2023), *Research on the Vehicle Steering and Braking "
                    f"Stability Region*, reproduced\n\nvehstab {vehstab.__version__}, "
                    f"{which}; {mode}. Numbers: `report.json`; figures: "
                    "`figures/`; tables: `tables/`.\n")
            md = head + "".join(f"\n## {t}\n\n{b}\n" for t, b in sections)
            atomic_write_text(tmp / "report.md", md)
            atomic_write_text(tmp / "report.html", _html(md, tmp))
            write_json(tmp / "report.json", {"metadata": meta, "numbers": w.numbers,
                                             "figures": [str(p) for p in w.figures],
                                             "tables": [str(p) for p in w.tables]})
    finally:
        if bar is not None:
            bar.close()
    return Report(Path(out), tuple(sections), tuple(w.figures), tuple(w.tables),
                  MappingProxyType(w.numbers))
