"""Plots of trajectories (matplotlib)."""

from __future__ import annotations

from typing import Any

__all__ = ["plot_trajectory"]


def plot_trajectory(traj: Any, fig: Any = None, title: str | None = None) -> Any:
    """Time histories of a :class:`~vehstab.models.Trajectory`: speeds, yaw rate, wheel
    speeds, slips (longitudinal [-] and slip angles [rad] on separate panels), tyre forces
    and lock flags. ``title`` names the run (default: its start and inputs). Returns the
    figure."""
    import matplotlib.pyplot as plt

    c = traj.columns()
    if fig is None:
        fig = plt.figure(figsize=(11, 10), layout="constrained")
    axs = fig.subplots(4, 2, sharex=True)
    t = c["t"]
    a = axs[0, 0]
    a.plot(t, c["vx"], label="vx")
    a.set_ylabel("vx [m/s]")
    a.legend(loc="lower left", fontsize="small")
    a2 = a.twinx()
    a2.plot(t, c["vy"], "C1", label="vy")
    a2.set_ylabel("vy [m/s]", color="C1")
    a2.legend(loc="upper right", fontsize="small")
    axs[0, 1].plot(t, c["r"], "C2", label="yaw rate r")
    axs[0, 1].set_ylabel("r [rad/s]")
    axs[0, 1].legend(loc="best", fontsize="small")
    axs[1, 0].plot(t, c["wf"], label="wf")
    axs[1, 0].plot(t, c["wr"], label="wr")
    axs[1, 0].set_ylabel("wheel speed [rad/s]")
    axs[1, 0].legend(loc="best")
    axs[1, 1].plot(t, c["kappa_f"], label="kappa_f")
    axs[1, 1].plot(t, c["kappa_r"], label="kappa_r")
    axs[1, 1].set_ylabel("longitudinal slip [-]")
    axs[1, 1].legend(loc="best", fontsize="small")
    axs[3, 1].plot(t, c["alpha_f"], label="alpha_f")
    axs[3, 1].plot(t, c["alpha_r"], label="alpha_r")
    axs[3, 1].set_ylabel("slip angle [rad]")
    axs[3, 1].legend(loc="best", fontsize="small")
    axs[3, 0].plot(t, c["delta"], label="delta")
    axs[3, 0].set_ylabel("steering angle [rad]")
    axs[3, 0].legend(loc="upper left", fontsize="small")
    a3 = axs[3, 0].twinx()
    a3.plot(t, c["Tb"], "C3", label="Tb")
    a3.set_ylabel("braking torque [N m]", color="C3")
    a3.legend(loc="upper right", fontsize="small")
    for n in ("Fxf", "Fyf", "Fxr", "Fyr"):
        axs[2, 0].plot(t, c[n], label=n)
    axs[2, 0].set_ylabel("tyre force [N]")
    axs[2, 0].legend(loc="best", fontsize="small")
    axs[2, 1].step(t, c["locked_f"], where="post", label="front locked")
    axs[2, 1].step(t, c["locked_r"] * 0.9, where="post", label="rear locked (x0.9)")
    axs[2, 1].set_ylim(-0.1, 1.1)
    axs[2, 1].set_ylabel("wheel locked [0/1]")
    axs[2, 1].legend(loc="best", fontsize="small")
    for a in axs[3]:
        a.set_xlabel("t [s]")
    for a in axs.flat:
        a.grid(True, alpha=0.3)
    x0, u0 = traj.x[0], traj.u[0]
    start = (f"from vx = {x0[0]:.4g} m/s, vy = {x0[1]:.3g} m/s, r = {x0[2]:.3g} rad/s; "
             f"delta = {u0[0]:.4g} rad, Tb = {u0[1]:.4g} N m")
    name = f"{title}, " if title else ""
    fig.suptitle(f"vehstab simulation ({traj.form.value} system), {name}{start}\n"
                 f"{traj.message}")
    return fig
