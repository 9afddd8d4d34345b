"""Cost of the model: one f, one Jacobian, one 5 s simulation, as ratios to plain numpy.

Run by hand: ``python benchmarks/bench_model.py``. Prints a table; results go to
BENCHMARKS.md with the machine and date. The baseline is the same equations written in
plain numpy (below, only for this comparison; it is checked against the CasADi model
first), with a central-difference Jacobian and SciPy's Radau on the same tolerances.
"""

from __future__ import annotations

import math
import platform
import time

import numpy as np
from scipy.integrate import solve_ivp

from vehstab.models import build_model, paper_case, paper_vehicle, simulate
from vehstab.models.codegen import compile_function
from vehstab.models.fastcall import FastFunction


def numpy_model(vehicle):
    v = vehicle
    F, R = v.front, v.rear

    def mf(s, B, C, D, E):
        bs = B * s
        return v.mu * D * math.sin(C * math.atan(bs - E * (bs - math.atan(bs))))

    def comb(k, a, t):
        fx0 = mf(k, t.Bx, t.Cx, t.Dx, t.Ex)
        fy0 = mf(a, t.By, t.Cy, t.Dy, t.Ey)
        gx = math.cos(math.atan(v.rx1 * math.cos(math.atan(v.rx2 * k)) * a))
        gy = math.cos(math.atan(v.ry1 * math.cos(math.atan(v.ry2 * a)) * k))
        return gx * fx0, gy * fy0

    def f(t, x, delta, tb):
        vx, vy, r, wf, wr = x
        cd, sd = math.cos(delta), math.sin(delta)
        vyl = vy + v.lf * r
        vxf = vx * cd + vyl * sd
        vyf = -vx * sd + vyl * cd
        vyr = vy - v.lr * r
        gf, gr = max(vxf, 0.1), max(vx, 0.1)
        af, ar = -math.atan(vyf / gf), -math.atan(vyr / gr)
        kf, kr = (wf * v.Re - vxf) / gf, (wr * v.Re - vx) / gr
        fxf, fyf = comb(kf, af, F)
        fxr, fyr = comb(kr, ar, R)
        fwx = 0.5 * v.rho * v.Cair_x * v.AL_x * vx * vx
        fwy = 0.5 * v.rho * v.Cair_y * v.AL_y * vy * abs(vy)
        lat = fxf * sd + fyf * cd
        return np.array([
            (fxf * cd - fyf * sd + fxr - fwx) / v.m + vy * r,
            (lat + fyr - fwy) / v.m - vx * r,
            (v.lf * lat - v.lr * fyr) / v.Iz,
            (-v.Re * fxf - v.beta * tb) / v.J,
            (-v.Re * fxr - (1 - v.beta) * tb) / v.J,
        ])

    def jac(t, x, delta, tb, h=1e-6):
        J = np.empty((5, 5))
        for j in range(5):
            s = h * max(1.0, abs(x[j]))
            xp, xm = np.array(x, float), np.array(x, float)
            xp[j] += s
            xm[j] -= s
            J[:, j] = (f(t, xp, delta, tb) - f(t, xm, delta, tb)) / (2 * s)
        return J

    return f, jac


def timeit(fn, n):
    fn()
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def main() -> None:
    vehicle = paper_vehicle()
    model = build_model("original")
    p = model.p(vehicle)
    x0, u = paper_case(2)
    xs = np.array([29.0, 0.4, 0.05, 126.0, 128.0])
    fnp, jnp_ = numpy_model(vehicle)
    assert np.allclose(fnp(0, xs, *u), model.rhs(xs, u, p), rtol=1e-12, atol=1e-12)
    fc, jc = compile_function(model.f), compile_function(model.jac)

    rows = []
    base_f = timeit(lambda: fnp(0, xs, *u), 20000)
    rows.append(("f: plain numpy/math (baseline)", base_f, 1.0))
    t = timeit(lambda: model.f(xs, u, p), 20000)
    rows.append(("f: CasADi Function call", t, base_f / t))
    t = timeit(lambda: fc(xs, u, p), 20000)
    rows.append(("f: generated C (casadi.external)", t, base_f / t))
    ff, fj = FastFunction(model.f), FastFunction(model.jac)
    t = timeit(lambda: ff(xs, u, p), 20000)
    rows.append(("f: FastFunction (CasADi buffer call, used by simulate)", t, base_f / t))
    base_j = timeit(lambda: jnp_(0, xs, *u), 5000)
    rows.append(("Jacobian: numpy central differences (baseline)", base_j, 1.0))
    t = timeit(lambda: model.jac(xs, u, p), 20000)
    rows.append(("Jacobian: CasADi exact A, B", t, base_j / t))
    t = timeit(lambda: jc(xs, u, p), 20000)
    rows.append(("Jacobian: generated C exact A, B", t, base_j / t))
    t = timeit(lambda: fj(xs, u, p), 20000)
    rows.append(("Jacobian: FastFunction exact A, B", t, base_j / t))

    def sim_base():
        return solve_ivp(fnp, (0, 5), x0, method="Radau", args=tuple(u), rtol=1e-8, atol=1e-9,
                         jac=lambda t, x, d, tb: jnp_(t, x, d, tb))

    def sim_ours():
        return simulate(x0, u, 5.0, vehicle)

    ref = simulate(x0, u, 5.0, vehicle)
    base_s = timeit(sim_base, 1)
    b = sim_base()
    assert abs(b.y[0, -1] - ref.x[-1, 0]) < 1e-5
    rows.append(("5 s simulation: scipy Radau + numpy, FD Jacobian (baseline)", base_s, 1.0))
    t = timeit(sim_ours, 1)
    rows.append(("5 s simulation: vehstab.simulate (exact Jacobian, lock events)", t, base_s / t))

    print(f"machine: {platform.machine()}, {platform.processor() or 'cpu'}, "
          f"python {platform.python_version()}")
    print(f"{'what':66s} {'time':>12s} {'speed-up':>9s}")
    for name, tt, ratio in rows:
        print(f"{name:66s} {tt * 1e6:10.2f}us {ratio:8.2f}x")


if __name__ == "__main__":
    main()
