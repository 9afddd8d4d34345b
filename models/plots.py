"""Plots of trajectories (matplotlib)."""

from __future__ import annotations

from typing import Any

__all__ = ["plot_trajectory"]


def plot_trajectory(traj: Any, fig: Any = None) -> Any:
    """Time histories of a :class:`~vehstab.models.Trajectory`: speeds, yaw rate, wheel
    speeds, slips, tyre forces and lock flags. Returns the figure."""
    import matplotlib.pyplot as plt

    c = traj.columns()
    if fig is None:
        fig = plt.figure(figsize=(11, 8), layout="constrained")
    axs = fig.subplots(3, 2, sharex=True)
    t = c["t"]
    a = axs[0, 0]
    a.plot(t, c["vx"], label="vx")
    a.set_ylabel("vx [m/s]")
    a2 = a.twinx()
    a2.plot(t, c["vy"], "C1", label="vy")
    a2.set_ylabel("vy [m/s]", color="C1")
    axs[0, 1].plot(t, c["r"], "C2")
    axs[0, 1].set_ylabel("r [rad/s]")
    axs[1, 0].plot(t, c["wf"], label="wf")
    axs[1, 0].plot(t, c["wr"], label="wr")
    axs[1, 0].set_ylabel("wheel speed [rad/s]")
    axs[1, 0].legend(loc="best")
    axs[1, 1].plot(t, c["kappa_f"], label="kappa_f [-]")
    axs[1, 1].plot(t, c["kappa_r"], label="kappa_r [-]")
    axs[1, 1].plot(t, c["alpha_f"], "--", label="alpha_f [rad]")
    axs[1, 1].plot(t, c["alpha_r"], "--", label="alpha_r [rad]")
    axs[1, 1].set_ylabel("slip")
    axs[1, 1].legend(loc="best", fontsize="small")
    for n in ("Fxf", "Fyf", "Fxr", "Fyr"):
        axs[2, 0].plot(t, c[n], label=n)
    axs[2, 0].set_ylabel("tyre force [N]")
    axs[2, 0].legend(loc="best", fontsize="small")
    axs[2, 1].step(t, c["locked_f"], where="post", label="front locked")
    axs[2, 1].step(t, c["locked_r"] * 0.9, where="post", label="rear locked (x0.9)")
    axs[2, 1].set_ylim(-0.1, 1.1)
    axs[2, 1].set_ylabel("lock flag")
    axs[2, 1].legend(loc="best", fontsize="small")
    for a in axs[2]:
        a.set_xlabel("t [s]")
    for a in axs.flat:
        a.grid(True, alpha=0.3)
    fig.suptitle(f"vehstab simulation ({traj.form.value} system): {traj.message}")
    return fig
