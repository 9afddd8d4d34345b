"""Reference data printed in Wang et al. (2023), shipped with the package."""

from __future__ import annotations

import io
from importlib import resources

import numpy as np

__all__ = ["paper_table_saddle", "PAPER_DELTA", "PAPER_VX0", "PAPER_BETA"]

#: Steering angle [rad], initial speed [m/s] and brake share of the paper's tables.
PAPER_DELTA = 0.015
PAPER_VX0 = 30.0
PAPER_BETA = 0.7


def paper_table_saddle() -> dict[str, np.ndarray]:
    """The paper's equilibrium table (the branch present at every Tb), as columns.

    Keys: ``Tb`` [N m], ``vy`` [m/s], ``r`` [rad/s], ``vx`` [m/s], ``wf``, ``wr``
    [rad/s], the printed rates ``dvy``, ``dr``, ``dvx``, ``dwf``, ``dwr`` (with the
    paper's inertia force) and ``fitness`` (the paper's GA+SQP residual).
    """
    text = resources.files("vehstab").joinpath("data/paper_table_saddle.csv").read_text("utf-8")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    names = lines[0].split(",")
    data = np.loadtxt(io.StringIO("\n".join(lines[1:])), delimiter=",", ndmin=2)
    return {n: data[:, i] for i, n in enumerate(names)}
