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


#: Coarse region-bound grid for the tests (the default grid takes ~5 s on 2 cores).
TEST_BOUND = {"speeds": (10.0, 20.0, 30.0, 40.0, 50.0), "tb_step": 25.0}


@pytest.fixture(scope="session")
def bound_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("region_cache")


@pytest.fixture(scope="session")
def bound(bound_cache):
    from vehstab.region import BoundSettings, region_bound

    return region_bound(settings=BoundSettings(**TEST_BOUND), cache=bound_cache)


@pytest.fixture(scope="session")
def augmented_fold():
    """The fold at 30 m/s, 0.015 rad from the augmented system (F = 0, F_z v = 0), started
    from an equilibrium that find_equilibria finds at 280 N m: independent of the
    continuation's own fold location. Returns (Tb [N m], z)."""
    from vehstab.models import paper_vehicle
    from vehstab.region import find_equilibria, solve_fold, theta_vector, vehicle_problem

    car = paper_vehicle()
    eqs = [e for e in find_equilibria(30.0, 0.015, 280.0, car) if e.vy < 0]
    start = max(eqs, key=lambda e: max(e.eigenvalues.real))  # the saddle of the new pair
    prob = vehicle_problem(theta_vector(30.0, 0.015, 280.0, car), "Tb")
    z, lam, _ = solve_fold(prob, start.z, 280.0)
    return float(lam), np.asarray(z)


def ideal(**settings):
    """``(MPCSettings, RunSettings)`` of an ideal run: perfect information, commands that act
    at once (the controller told so too), for tests of a controller's own logic."""
    from vehstab.models.actuators import ActuatorSettings
    from vehstab.ocp import MPCSettings
    from vehstab.ocp.closed_loop import RunSettings

    return MPCSettings(actuators=ActuatorSettings.none(), **settings), RunSettings.ideal()
