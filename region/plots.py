"""Plots of bifurcation diagrams and phase portraits (matplotlib)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["plot_bifurcation", "plot_phase_portrait", "plot_region", "plot_region_3d", "MARKERS",
           "TYPE_COLORS", "plot_basin", "plot_margin_map"]

MARKERS = {"fold": ("o", "C3"), "hopf": ("s", "C1"), "branch_point": ("^", "C4"),
           "wheel_lock": ("X", "k"), "left_box": ("|", "0.5"), "neutral_saddle": ("d", "0.6")}
TYPE_COLORS = {"stable_node": "C2", "stable_focus": "C2", "saddle": "C3", "saddle_focus": "C3",
               "unstable_node": "C1", "unstable_focus": "C1"}
_UNITS = {"vy": "m/s", "r": "rad/s", "wf": "rad/s", "wr": "rad/s", "Tb": "N m", "delta": "rad",
          "vx": "m/s"}


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [i, j] (inclusive, overlapping by one) of equal values of mask."""
    out = []
    i = 0
    n = mask.size
    while i < n - 1:
        j = i
        while j + 1 < n and mask[j + 1] == mask[i]:
            j += 1
        out.append((i, min(j + 1, n - 1)))
        i = j + 1
    return out or [(0, n - 1)]


def plot_bifurcation(diagram: Any, state: str = "vy", ax: Any = None, count: bool = True) -> Any:
    """Branches of a :class:`~vehstab.region.BifurcationDiagram` against the parameter:
    stable parts solid, unstable parts dashed, special points marked; with ``count`` a
    second panel shows the number of equilibria. Returns the figure."""
    import matplotlib.pyplot as plt

    names = ("vy", "r", "wf", "wr")
    if state not in names:
        raise ValueError(f"state must be one of {names}, got {state!r}")
    k = names.index(state)
    if ax is None:
        if count:
            fig, (ax, axc) = plt.subplots(2, 1, figsize=(10, 7), sharex=True,
                                          gridspec_kw={"height_ratios": [3, 1]},
                                          layout="constrained")
        else:
            fig, ax = plt.subplots(figsize=(8, 5), layout="constrained")
            axc = None
    else:
        fig, axc = ax.figure, None
    for bi, b in enumerate(diagram.branches):
        col = f"C{bi % 10}"
        lo, hi = float(np.min(b.lam)), float(np.max(b.lam))
        for n, (i, j) in enumerate(_runs(b.stable)):
            ax.plot(b.lam[i:j + 1], b.z[i:j + 1, k], "-" if b.stable[i] else "--", color=col,
                    lw=2.2 if b.stable[i] else 1.2,
                    label=f"branch {bi + 1} ({diagram.param} {lo:.4g}-{hi:.4g})" if n == 0
                    else None)
    # the bifurcations proper, and apart from them the points that only end a branch
    # (leaving the search box) or are not bifurcations (neutral saddles)
    names = {"fold": "fold", "hopf": "Hopf point", "branch_point": "branch point",
             "wheel_lock": "wheel lock (branch end)", "left_box": "leaves the box (branch end)",
             "neutral_saddle": "neutral saddle (not a bifurcation)"}
    seen = set()
    for s in diagram.special_points:
        mk, c = MARKERS.get(s.kind, ("*", "k"))
        ms = 14 if s.kind == "left_box" else 8
        ax.plot(s.value, s.z[k], mk, color=c, ms=ms, mew=2 if s.kind == "left_box" else 1,
                mfc="none" if s.kind in ("hopf", "neutral_saddle") else c,
                label=names.get(s.kind, s.kind) if s.kind not in seen else None)
        seen.add(s.kind)
    ax.plot([], [], "k-", lw=2.2, label="stable")
    ax.plot([], [], "k--", lw=1.2, label="unstable")
    ax.set_ylabel(f"{state} [{_UNITS[state]}]")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
    ax.grid(True, alpha=0.3)
    units = {"vx": "m/s", "delta": "rad", "Tb": "N m"}
    fx = {n: diagram.theta[i] for i, n in enumerate(("vx", "delta", "Tb"))}
    fixed = ", ".join(f"{n} = {v:g} {units[n]}" for n, v in fx.items() if n != diagram.param)
    ax.set_title(f"Equilibria of the equivalent system against {diagram.param} "
                 f"[{_UNITS.get(diagram.param, '-')}] ({fixed})")
    if axc is not None:
        from matplotlib.ticker import MaxNLocator

        grid = np.linspace(*diagram.lam_range, 801)
        axc.step(grid, diagram.count(grid), where="mid", color="k",
                 label="equilibria in the search box")
        axc.yaxis.set_major_locator(MaxNLocator(integer=True))
        axc.set_ylabel("number of\nequilibria [-]")
        axc.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small")
        axc.grid(True, alpha=0.3)
        axc.set_xlabel(f"{diagram.param} [{_UNITS.get(diagram.param, '-')}]")
    else:
        ax.set_xlabel(f"{diagram.param} [{_UNITS.get(diagram.param, '-')}]")
    return fig


def plot_phase_portrait(portrait: Any, ax: Any = None) -> Any:
    """A :class:`~vehstab.region.PhasePortrait`: the (vy, r) field with the wheels relaxed,
    trajectories of the full system, equilibria by type. Returns the figure."""
    import matplotlib.pyplot as plt

    if ax is None:
        fig, ax = plt.subplots(figsize=(7, 6), layout="constrained")
    else:
        fig = ax.figure
    P = portrait
    if np.any(np.isfinite(P.dvy) & np.isfinite(P.dr)):
        speed = np.hypot(P.dvy / max(np.nanmax(np.abs(P.dvy)), 1e-12),
                         P.dr / max(np.nanmax(np.abs(P.dr)), 1e-12))
        sp = ax.streamplot(P.vy, P.r, P.dvy, P.dr, color=speed, cmap="Greys", density=1.2,
                           linewidth=0.6, arrowsize=0.8)
        fig.colorbar(sp.lines, ax=ax, label="field speed, wheels relaxed [-] (normalised)")
    else:  # no wheel has a rolling state anywhere in the window (braking past lock)
        ax.text(0.5, 0.5, "no rolling wheel state in this window:\nthe brakes lock the wheels",
                transform=ax.transAxes, ha="center", va="center")
    for n, tr in enumerate(P.trajectories):
        ax.plot(tr[:, 0], tr[:, 1], "C0", lw=1.0, alpha=0.8,
                label="trajectories of the full system" if n == 0 else None)
        ax.plot(tr[0, 0], tr[0, 1], "C0.", ms=4, label="their starts" if n == 0 else None)
    seen = set()
    for e in P.equilibria:
        c = TYPE_COLORS[e.type.value]
        ax.plot(e.vy, e.r, "o", color=c, ms=9, mec="k",
                label=e.type.value if e.type.value not in seen else None)
        seen.add(e.type.value)
    ax.set_xlim(P.vy[0], P.vy[-1])
    ax.set_ylim(P.r[0], P.r[-1])
    ax.set_xlabel("vy [m/s]")
    ax.set_ylabel("r [rad/s]")
    ax.set_title(f"Phase portrait: vx = {P.vx:g} m/s, delta = {P.delta:g} rad, "
                 f"Tb = {P.Tb:g} N m")
    # equilibria by type (the colours of TYPE_COLORS), labelled once each
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize="small")
    return fig


_KIND_STYLE = {"fold": ("C3", "-"), "hopf": ("C1", "-"), "wheel_lock": ("k", "-"),
               "none": ("0.6", ":")}


def plot_region(regions: Any, ax: Any = None, show_samples: bool = True,
                symmetric: bool = True, computed: int | None = None) -> Any:
    """Stability regions (one or several speeds) in the (delta, Tb) plane: the connected
    region filled, its boundary coloured by kind, traced curves thin, codimension-2 points
    marked; where nothing bounds the region up to the delta limit the edge is the
    computation's limit, drawn dotted; where straight running itself is unstable nothing is
    filled. Several speeds share a colour bar; ``computed``, the number of speeds the
    regions were chosen from, goes into the title when more were computed than shown.
    Returns the figure."""
    import matplotlib.pyplot as plt
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    many = len(regions) > 1
    if ax is None:
        fig, ax = plt.subplots(figsize=(8 if many else 11, 6), layout="constrained")
    else:
        fig = ax.figure
    cmap = plt.get_cmap("viridis")
    speeds = [r.vx for r in regions]
    norm = Normalize(min(speeds), max(speeds) if max(speeds) > min(speeds) else min(speeds) + 1)
    lim_drawn = False
    for reg in regions:
        col = cmap(norm(reg.vx)) if many else "C0"
        grid = np.linspace(*reg.settings.tb_range, 1201)
        grid = np.unique(np.r_[grid, [sg.tb_lo for sg in reg.segments],
                               [sg.tb_hi for sg in reg.segments]])
        d = reg.delta_max(grid)
        at_limit = np.array([reg.kind_at(t) == "delta_limit" for t in grid])
        on = d > 0
        ax.fill_betweenx(grid, np.where(on, -d if symmetric else 0 * d, 0), np.where(on, d, 0),
                         where=on, color=col, alpha=0.12 if many else 0.25, lw=0,
                         label=None if many else "connected region")
        bounded = np.where(on & ~at_limit, d, np.nan)
        ax.plot(bounded, grid, color=col, lw=1.5, label=None if many else "boundary")
        if symmetric:
            ax.plot(-bounded, grid, color=col, lw=1.5)
        if at_limit.any():
            lim = np.where(at_limit, reg.settings.delta_limit, np.nan)
            ax.plot(lim, grid, color="0.4", lw=1.0, ls=":", label=None if lim_drawn else
                    "no bound up to the delta limit (computation edge)")
            if symmetric:
                ax.plot(-lim, grid, color="0.4", lw=1.0, ls=":")
            lim_drawn = True
        if not many:
            names = {"fold": "fold curve (traced)", "hopf": "Hopf curve (traced)",
                     "wheel_lock": "wheel-lock fold curve (traced)"}
            for c in reg.curves:
                ax.plot(c.delta, c.Tb, color=_KIND_STYLE.get(c.kind, ("k", "-"))[0], lw=0.7,
                        alpha=0.6, label=names.get(c.kind, c.kind))
                for sp in c.special_points:
                    if sp.kind in ("cusp", "bogdanov_takens"):
                        ax.plot(sp.z[4], sp.value, "*", color="m", ms=11,
                                label=sp.kind.replace("_", "-"))
            if show_samples:
                for kind in ("fold", "hopf", "wheel_lock", "none"):
                    ss = [s for s in reg.samples if s.kind == kind]
                    if ss:
                        x = [reg.settings.delta_limit if np.isnan(s.delta) else s.delta
                             for s in ss]
                        ax.plot(x, [s.Tb for s in ss], "o", ms=4,
                                color=_KIND_STYLE[kind][0], label=f"first loss: {kind}")
                for s in reg.samples:
                    for a, b in s.stretches:
                        ax.plot([a, b], [s.Tb, s.Tb], color="C2", lw=2.5, alpha=0.7,
                                label="stable beyond a Hopf gap")
            for comp in reg.components:
                ax.plot([comp["delta_lo"], comp["delta_hi"]], [comp["Tb"]] * 2, color="C4",
                        lw=2.5, alpha=0.7, label="other stable component")
    ax.set_xlabel("steering angle delta [rad]")
    ax.set_ylabel("braking torque Tb [N m]")
    if not many:
        r = regions[0]
        ax.set_title(f"Stability region at vx = {r.vx:g} m/s (connected to straight running)")
        ax.set_xlim(-r.settings.delta_limit if symmetric else 0, r.settings.delta_limit * 1.02)
    else:
        shown = (f"{len(regions)} of {computed} computed speeds"
                 if computed and computed > len(regions) else f"{len(regions)} speeds")
        ax.set_title(f"Stability regions at {shown}, {min(speeds):g}-"
                     f"{max(speeds):g} m/s (connected to straight running)")
        fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=ax, label="speed vx [m/s]")
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles, strict=True))
    if uniq:  # beside the axes: the region fills most of them
        ax.legend(uniq.values(), uniq.keys(), fontsize="small",
                  **({"loc": "upper right"} if many else
                     {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0)}))
    ax.grid(True, alpha=0.3)
    return fig


def plot_region_3d(region3d: Any) -> Any:
    """The 3-D region: surface ``delta_max(vx, Tb)`` over speed and braking torque (the
    connected region lies below it; unbounded parts drawn at the delta limit), coloured by
    its value with a colour bar. Where the boundary's kind differs between neighbouring
    speeds or torques (a switch) the surface is left open instead of drawing a wall
    across the switch. The fit's inner approximation is drawn as a red mesh
    over the fit's domain, whose end is marked."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize

    fig = plt.figure(figsize=(10, 7), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    sp = region3d.speeds
    lo, hi = region3d.settings.tb_range
    tb = np.linspace(lo, hi, 361)
    V, T = np.meshgrid(sp, tb, indexing="ij")
    D = np.array([r.delta_max(tb) for r in region3d.regions])
    K = np.array([[r.kind_at(t) for t in tb] for r in region3d.regions])
    open_ = np.zeros(D.shape, bool)
    if K.shape[0] > 1:  # a switch that moves between speeds
        diff = K[1:] != K[:-1]
        open_[1:] |= diff
        open_[:-1] |= diff
    jump = K[:, 1:] != K[:, :-1]  # a switch along Tb: a jump, not a wall
    open_[:, 1:] |= jump
    Dm = np.where(open_, np.nan, D)
    norm = Normalize(0.0, region3d.settings.delta_limit)
    cmap = plt.get_cmap("viridis")
    ax.plot_surface(V, T, Dm, facecolors=cmap(norm(np.nan_to_num(Dm))), alpha=0.85,
                    linewidth=0, antialiased=True, shade=False)
    fig.colorbar(plt.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.6,
                 label="delta_max [rad] (delta limit: no bound)")
    if region3d.fit is not None:
        f = region3d.fit
        tbf = np.linspace(*f.tb_domain, 60)
        Vf, Tf = np.meshgrid(np.linspace(*f.vx_domain, 21), tbf, indexing="ij")
        ax.plot_wireframe(Vf, Tf, f.inner(Vf, Tf), color="r", linewidth=0.6, rstride=4,
                          cstride=6, label="inner approximation (fit - margin)")
        ve = np.linspace(*f.vx_domain, 2)
        ax.plot(ve, [f.tb_domain[1]] * 2, [0, 0], "r--", lw=1.5,
                label=f"end of the fit's domain (Tb = {f.tb_domain[1]:.1f} N m)")
        ax.legend(loc="upper left", fontsize="small")
    ax.set_xlabel("vx [m/s]")
    ax.set_ylabel("Tb [N m]")
    ax.set_zlabel("delta_max [rad]")
    ax.set_title(f"Stability region over speed ({sp[0]:g}-{sp[-1]:g} m/s): largest steering "
                 "angle\n(open where the boundary switches kind: no walls across switches)")
    ax.view_init(elev=25, azim=-130)
    return fig


def plot_basin(basin: Any, ax: Any = None, trajectories: Any = None, grid: Any = None) -> Any:
    """A :class:`~vehstab.region.basin.Basin` in the (sideslip [rad], r [rad/s]) plane: the
    rays' boundary (open rays marked), the equilibrium and the other equilibria by type,
    the Lyapunov estimate's slice, ``trajectories`` (``[(x (N, 4), inside), ...]`` from
    :func:`~vehstab.region.basin.sample_trajectories`) and a classified ``grid``
    (:class:`~vehstab.region.basin.BasinGrid`). Returns the figure."""
    import matplotlib.pyplot as plt

    if ax is None:
        fig, ax = plt.subplots(figsize=(7, 6), layout="constrained")
    else:
        fig = ax.figure
    b = basin
    vx = b.vx
    if grid is not None:
        beta = np.arctan2(grid.vy, vx)
        ok = grid.returned
        ax.scatter(beta[ok], grid.r[ok], s=7, c="C2", alpha=0.5, lw=0,
                   label="grid starts that return")
        ax.scatter(beta[~ok], grid.r[~ok], s=7, c="C3", alpha=0.35, lw=0,
                   label="grid starts that do not")
    if trajectories:
        seen = set()
        for x, inside in trajectories:
            c = "C0" if inside else "C1"
            lab = ("from inside" if inside else "from outside") if inside not in seen else None
            seen.add(inside)
            ax.plot(np.arctan2(x[:, 0], vx), x[:, 1], color=c, lw=0.9, alpha=0.8, label=lab)
            ax.plot(np.arctan2(x[0, 0], vx), x[0, 1], ".", color=c, ms=5)
    bb = b.boundary_beta_r()
    ax.fill(bb[:, 0], bb[:, 1], color="C2", alpha=0.12, lw=0)
    closed = np.r_[bb, bb[:1]]
    ax.plot(closed[:, 0], closed[:, 1], "C2-", lw=1.8, label="basin boundary (rays)")
    if np.any(b.open):
        ax.plot(bb[b.open, 0], bb[b.open, 1], "k^", ms=5, label="open rays (box edge)")
    el = b.lyapunov.slice_ellipse()
    ax.plot(np.arctan2(el[:, 0], vx), el[:, 1], "C4--", lw=1.2, label="Lyapunov estimate")
    seen = set()
    for e in b.others:
        c = TYPE_COLORS[e.type.value]
        if np.allclose(e.z, b.equilibrium.z, rtol=1e-8, atol=1e-10):
            continue
        ax.plot(np.arctan2(e.vy, vx), e.r, "o", color=c, ms=8, mec="k",
                label=e.type.value if e.type.value not in seen else None)
        seen.add(e.type.value)
    ax.plot(np.arctan2(b.equilibrium.vy, vx), b.equilibrium.r, "*", color="C2", ms=14, mec="k",
            label=f"the turn ({b.equilibrium.type.value})")
    m = b.margin * b.margin_direction * np.array(b.scale)
    b0 = np.arctan2(b.equilibrium.vy, vx)
    ax.annotate("", xy=(b0 + m[0], b.equilibrium.r + m[1]), xytext=(b0, b.equilibrium.r),
                arrowprops={"arrowstyle": "->", "color": "k"})
    pad = 0.15
    lo, hi = bb.min(axis=0), bb.max(axis=0)
    span = np.maximum(hi - lo, 1e-6)
    ax.set_xlim(lo[0] - pad * span[0], hi[0] + pad * span[0])
    ax.set_ylim(lo[1] - pad * span[1], hi[1] + pad * span[1])
    ax.set_xlabel("sideslip atan(vy / vx) [rad]")
    ax.set_ylabel("yaw rate r [rad/s]")
    ax.set_title(f"Basin: vx = {vx:g} m/s, delta = {b.delta:g} rad, Tb = {b.Tb:g} N m; "
                 f"margin {b.margin:.3g}", fontsize="medium")
    ax.legend(loc="best", fontsize="x-small")
    return fig


def plot_margin_map(mm: Any, ax: Any = None, region: Any = None) -> Any:
    """A :class:`~vehstab.region.basin.MarginMap`: the basin margin over (Tb, delta),
    0 (grey) outside the region, with the traced region's boundary when ``region`` (a
    :class:`~vehstab.region.StabilityRegion`) is given. Returns the figure."""
    import matplotlib.pyplot as plt

    if ax is None:
        fig, ax = plt.subplots(figsize=(7, 5), layout="constrained")
    else:
        fig = ax.figure
    M = np.where(mm.margin > 0, mm.margin, np.nan)
    pc = ax.pcolormesh(mm.Tb, mm.delta, M, shading="nearest", cmap="viridis")
    from matplotlib.colors import ListedColormap

    ax.pcolormesh(mm.Tb, mm.delta, np.where(mm.margin > 0, np.nan, 0.0), shading="nearest",
                  cmap=ListedColormap(["0.82"]), vmin=0, vmax=1)
    fig.colorbar(pc, ax=ax, label="basin margin [scaled units] (grey: no stable turn)")
    if region is not None:
        rows = region.boundary_rows()
        tb = np.array([t for t, _, _ in rows])
        dm = np.array([d for _, d, _ in rows])
        ax.plot(tb, dm, "w-", lw=1.5, label="region boundary")
        ax.legend(loc="upper right", fontsize="small")
    ax.set_xlabel("Tb [N m]")
    ax.set_ylabel("delta [rad]")
    ax.set_ylim(mm.delta.min(), mm.delta.max())
    ax.set_title(f"Basin margin at {mm.vx:g} m/s: where a turn is robust and where fragile",
                 fontsize="medium")
    return fig
