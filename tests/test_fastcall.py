import casadi as ca
import numpy as np
import pytest

from vehstab.models import build_model
from vehstab.models.codegen import compile_function
from vehstab.models.fastcall import FastFunction


@pytest.mark.parametrize("form", ["original", "equivalent", "paper"])
def test_fast_call_equals_function_call(vehicle, rng, form):
    model = build_model(form)
    p = model.p(vehicle, vx=25.0, vx0=30.0) if form != "original" else model.p(vehicle)
    fast_f, fast_j = FastFunction(model.f), FastFunction(model.jac)
    for _ in range(10):
        x = rng.uniform([-1, -0.3, 80, 80], [1, 0.3, 140, 140])
        if model.n_x == 5:
            x = np.r_[rng.uniform(10, 40), x]
        u = rng.uniform([-0.05, 0], [0.05, 800])
        assert np.array_equal(fast_f(x, u, p)[0], np.asarray(model.f(x, u, p)).ravel())
        A, B = fast_j(x, u, p)
        assert np.array_equal(A, np.asarray(model.jac(x, u, p)[0]))
        assert np.array_equal(B, np.asarray(model.jac(x, u, p)[1]))


def test_sparse_output_rejected():
    x = ca.SX.sym("x", 2)
    fn = ca.Function("g", [x], [ca.jacobian(ca.vertcat(x[0], x[1] ** 2), x)])
    with pytest.raises(ValueError, match="must be dense"):
        FastFunction(fn)


def test_compiled_function_agrees(vehicle, tmp_path, monkeypatch):
    monkeypatch.setenv("VEHSTAB_CACHE", str(tmp_path))
    model = build_model("original")
    g = compile_function(model.jac)
    x, u, p = [28, 0.3, 0.05, 120, 122], [0.01, 200], model.p(vehicle)
    A0, A1 = np.asarray(model.jac(x, u, p)[0]), np.asarray(g(x, u, p)[0])
    assert np.allclose(A0, A1, rtol=1e-13, atol=1e-12)
