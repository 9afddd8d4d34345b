import os

import numpy as np
import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def vehicle():
    from vehstab.models import paper_vehicle

    return paper_vehicle()


@pytest.fixture
def rng():
    return np.random.default_rng(20231307)


def central_jacobian(fun, z, h=1e-6):
    """Central finite differences of a vector function, step relative to |z|."""
    z = np.asarray(z, float)
    f0 = np.asarray(fun(z), float).ravel()
    J = np.zeros((f0.size, z.size))
    for j in range(z.size):
        step = h * max(1.0, abs(z[j]))
        zp, zm = z.copy(), z.copy()
        zp[j] += step
        zm[j] -= step
        J[:, j] = (np.asarray(fun(zp)).ravel() - np.asarray(fun(zm)).ravel()) / (2 * step)
    return J
