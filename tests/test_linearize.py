import control
import numpy as np
import pytest

from vehstab.models import build_model, linearize, modes


def test_statespace_names_and_matrices(vehicle):
    x = np.array([30.0, 0.5, 0.05, 130.0, 132.0])
    u = np.array([0.01, 200.0])
    sys = linearize(x, u, vehicle)
    assert isinstance(sys, control.StateSpace)
    assert sys.state_labels == ["vx", "vy", "r", "wf", "wr"]
    assert sys.input_labels == ["delta", "Tb"]
    model = build_model("original")
    A, B = (np.asarray(m) for m in model.jac(x, u, model.p(vehicle)))
    assert np.array_equal(sys.A, A) and np.array_equal(sys.B, B)


def test_equivalent_linearisation_and_modes(vehicle):
    sys = linearize([0.0, 0.0, 30 / 0.224, 30 / 0.224], [0, 0], vehicle, form="equivalent", vx=30)
    assert sys.nstates == 4 and sys.state_labels == ["vy", "r", "wf", "wr"]
    m = modes(sys)
    assert m.stable
    # the same poles python-control reports
    assert np.allclose(np.sort_complex(m.eigenvalues), np.sort_complex(sys.poles()))
    wn, zeta, _ = control.damp(sys, doprint=False)
    assert np.allclose(np.sort(m.wn), np.sort(wn))
    assert np.allclose(np.sort(m.zeta), np.sort(zeta))


def test_bad_shapes(vehicle):
    with pytest.raises(ValueError, match="x must have 5"):
        linearize([1, 2, 3], [0, 0], vehicle)
    with pytest.raises(ValueError, match="vx"):
        linearize([0, 0, 1, 1], [0, 0], vehicle, form="equivalent")
    with pytest.raises(ValueError, match="vx = -1"):
        linearize([0, 0, 1, 1], [0, 0], vehicle, form="equivalent", vx=-1)
