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


def test_compiled_libraries_are_keyed_by_content(tmp_path, monkeypatch):
    """The on-disk cache is keyed by what the Function computes: the same Function built
    twice loads one library, a changed constant or optimisation flag builds another, and
    each library computes its own Function."""
    import shutil

    import casadi as ca

    if shutil.which("cc") is None and shutil.which("gcc") is None:
        pytest.skip("no C compiler")
    monkeypatch.setenv("VEHSTAB_CACHE", str(tmp_path))

    def make(c):
        x = ca.SX.sym("x", 2)
        return ca.Function("keyed", [x], [ca.sin(x) * c])

    a, b = compile_function(make(2.0)), compile_function(make(2.0))
    assert len(list((tmp_path / "compiled").glob("keyed_*.so"))) == 1 and a is b
    c = compile_function(make(3.0))
    d = compile_function(make(2.0), "-O1")
    assert len(list((tmp_path / "compiled").glob("keyed_*.so"))) == 3
    x = [0.3, -1.2]
    for fn, k in ((a, 2.0), (c, 3.0), (d, 2.0)):
        assert np.allclose(np.asarray(fn(x)).ravel(), k * np.sin(x), rtol=0, atol=1e-15)
