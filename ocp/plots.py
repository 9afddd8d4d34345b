"""Figures of closed-loop runs: time histories, the (delta, Tb) path over the region, the
ground path. Every curve is labelled and every axis carries its unit."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from vehstab.region.bound import RegionBound

from .closed_loop import STABLE_SIDESLIP, ClosedLoopResult

__all__ = ["plot_run", "plot_region_path", "plot_ground_path", "plot_mismatch"]


def _title(res: ClosedLoopResult) -> str:
    m = res.metrics
    verdict = "stable" if m.get("stable") else "unstable"
    return (f"{res.scenario}, {res.controller}, vx0 = {res.vx0:g} m/s: {verdict} "
            f"(max |sideslip| {m.get('max_sideslip_rad', float('nan')):.3f} rad, "
            f"ended by {m.get('stopped_by', '?')})")


def plot_run(res: ClosedLoopResult, bound: RegionBound | None = None, fig: Any = None) -> Any:
    """Time histories: speed, sideslip, yaw rate and its reference, steering with the
    region's bound at the current speed and torque, braking torque, and
    ``|delta| / delta_max(Tb(t), vx(t))``."""
    import matplotlib.pyplot as plt

    fig = fig or plt.figure(figsize=(11, 9))
    ax = fig.subplots(3, 2, sharex=True).ravel()
    t = res.t
    ax[0].plot(t, res.x[:, 0], label="vx")
    ax[0].plot(t, np.hypot(res.x[:, 0], res.x[:, 1]), "--", label="total speed")
    ax[0].set_ylabel("speed [m/s]")
    ax[1].plot(t, res.sideslip, label="sideslip atan(vy/vx)")
    for s in (STABLE_SIDESLIP, -STABLE_SIDESLIP):
        ax[1].axhline(s, color="r", ls=":", lw=1,
                      label="stability limit +-0.15 rad" if s > 0 else None)
    ax[1].set_ylabel("sideslip [rad]")
    ax[2].plot(t, res.x[:, 2], label="yaw rate r")
    ax[2].plot(t, res.r_ref, "--", label="reference r_ref")
    ax[2].set_ylabel("yaw rate [rad/s]")
    ax[3].plot(t, res.u[:, 0], label="applied delta")
    ax[3].plot(t, res.driver[:, 0], ":", label="driver's delta")
    dmax = res.delta_max
    if bound is not None:
        dmax = bound(res.x[:, 0], res.u[:, 1])
    if np.any(np.isfinite(dmax)):
        ax[3].fill_between(t, -dmax, dmax, color="g", alpha=0.15,
                           label="region |delta| < delta_max(vx, Tb)")
    ax[3].set_ylabel("steering angle [rad]")
    ax[4].plot(t, res.u[:, 1], label="applied Tb")
    ax[4].plot(t, res.driver[:, 1], ":", label="driver's Tb")
    ax[4].set_ylabel("braking torque [N m]")
    ax[4].set_xlabel("time [s]")
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.abs(res.u[:, 0]) / dmax
    ax[5].plot(t, ratio, label="|delta| / delta_max(vx(t), Tb(t))")
    ax[5].axhline(1.0, color="r", ls=":", lw=1, label="region boundary")
    ax[5].set_ylabel("region use [-]")
    ax[5].set_xlabel("time [s]")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=7, loc="best")
    fig.suptitle(_title(res), fontsize=10)
    fig.tight_layout()
    return fig


def plot_region_path(res: ClosedLoopResult, bound: RegionBound, fig: Any = None) -> Any:
    """The run's (delta, Tb) path over the region at its first and last speeds."""
    import matplotlib.pyplot as plt

    fig = fig or plt.figure(figsize=(7, 5))
    ax = fig.add_subplot(111)
    tb = np.linspace(bound.tb[0], bound.tb[-1], 401)
    for v, style in ((res.x[0, 0], "-"), (res.x[-1, 0], "--")):
        dmax = bound(np.full_like(tb, v), tb)
        ax.plot(dmax, tb, "k" + style, label=f"region bound delta_max at {v:.1f} m/s")
        ax.plot(-dmax, tb, "k" + style)
    sc = ax.scatter(res.u[:, 0], res.u[:, 1], c=res.t, s=6, cmap="viridis", label="applied")
    ax.plot(res.driver[:, 0], res.driver[:, 1], "r:", lw=1, label="driver's request")
    fig.colorbar(sc, ax=ax, label="time [s]")
    ax.set_xlabel("steering angle delta [rad]")
    ax.set_ylabel("braking torque Tb [N m]")
    ax.set_title(f"{res.scenario}, {res.controller}, vx0 = {res.vx0:g} m/s: path in (delta, Tb)",
                 fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_ground_path(res: ClosedLoopResult, course: Any = None, fig: Any = None) -> Any:
    """Ground path (X, Y) [m], with the lane-change centre line and gates if any."""
    import matplotlib.pyplot as plt

    fig = fig or plt.figure(figsize=(9, 3.5))
    ax = fig.add_subplot(111)
    ax.plot(res.pose[:, 0], res.pose[:, 1], label=f"{res.controller} path")
    if course is not None:
        X = np.linspace(0, max(course.total_length, float(np.max(res.pose[:, 0]))), 600)
        ax.plot(X, course.y(X), "k--", lw=1, label="course centre line")
        first = True
        for gx, lo, hi in course.gates():
            ax.plot([gx, gx], [lo, hi], "r-", lw=3, label="gates" if first else None)
            first = False
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_title(f"{res.scenario}, vx0 = {res.vx0:g} m/s: ground path", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_mismatch(rows: Sequence[dict[str, Any]], fig: Any = None) -> Any:
    """Road mismatch: max |sideslip| against the plant's mu, controller's belief mu = 1 and
    mu = the plant's, per controller; stable runs filled, unstable hollow."""
    import matplotlib.pyplot as plt

    fig = fig or plt.figure(figsize=(7, 4.5))
    ax = fig.add_subplot(111)
    keys = sorted({(r["controller"], r["belief"]) for r in rows})
    for c, belief in keys:
        sel = sorted((r for r in rows if r["controller"] == c and r["belief"] == belief),
                     key=lambda r: r["plant_mu"])
        mu = [r["plant_mu"] for r in sel]
        b = [r["max_sideslip_rad"] for r in sel]
        line, = ax.plot(mu, b, "-", label=f"{c}, controller mu = {belief}")
        for m_, b_, r in zip(mu, b, sel, strict=True):
            ax.plot(m_, b_, "o", color=line.get_color(),
                    mfc=line.get_color() if r["stable"] else "none")
    ax.axhline(STABLE_SIDESLIP, color="r", ls=":", label="stability limit 0.15 rad")
    ax.set_xlabel("road (plant) mu [-]")
    ax.set_ylabel("max |sideslip| [rad]")
    ax.set_title("Road mismatch (filled: stable, hollow: unstable)", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig
