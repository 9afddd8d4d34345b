"""Inputs that must be refused with the field, the allowed range and the reason (trust
issue), and the parameter range table against its documentation page."""

from pathlib import Path

import numpy as np
import pytest

from vehstab.cli import main
from vehstab.models import PARAMETER_RANGES, InputSignal, linearize, paper_vehicle, simulate
from vehstab.models.parameters import parameter_ranges_markdown

ROOT = Path(__file__).resolve().parents[1]


def test_parameter_page_is_the_table():
    page = (ROOT / "docs" / "PARAMETERS.md").read_text()
    assert parameter_ranges_markdown() in page
    # every range admits the paper vehicle
    paper_vehicle().with_values({})


@pytest.mark.parametrize("values,field", [
    ({"J": 1e-300}, "J"), ({"Iz": 1e-300}, "Iz"), ({"m": True}, "m"), ({"m": "1500"}, "m"),
    ({"front.Bx": -1}, "front.Bx"), ({"rear.Ey": 2.0}, "rear.Ey"), ({"mu": 0.0}, "mu"),
    ({"Re": 0.0}, "Re"), ({"rho": -1.0}, "rho"), ({"m": float("nan")}, "m"),
])
def test_bad_parameter_values_name_the_field_and_range(values, field):
    with pytest.raises(ValueError, match=rf"{field}\b.*(allowed range|real number)"):
        paper_vehicle().with_values(values)


@pytest.mark.parametrize("argv,needle", [
    (["bifurcation", "--param", "m", "--range", "-100", "2000"], "m range"),
    (["bifurcation", "--param", "Re", "--range", "0", "0.3"], "Re range"),
    (["bifurcation", "--param", "rho", "--range", "-1", "1"], "rho range"),
    (["simulate", "--case", "1", "--set", "J=1e-300"], "J = 1e-300"),
    (["simulate", "--case", "1", "--set", "Iz=1e-300"], "Iz = 1e-300"),
])
def test_cli_refuses_with_exit_2_and_one_line(argv, needle, tmp_path, capsys):
    rc = main([*argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert needle in err and "\n" not in err and "Traceback" not in err


def test_params_file_that_is_not_an_object(tmp_path, capsys):
    for name, text in (("a.json", "[1, 2]"), ("b.json", "3"), ("c.toml", "m = true")):
        f = tmp_path / name
        f.write_text(text)
        rc = main(["params", "--params", str(f)])
        err = capsys.readouterr().err
        assert rc == 2 and name in err, err
    bad = tmp_path / "d.json"
    bad.write_bytes(b'{"m": 15\xff00}')
    rc = main(["params", "--params", str(bad)])
    err = capsys.readouterr().err
    assert rc == 2 and "d.json" in err


def test_linearize_refuses_unphysical_points():
    car = paper_vehicle()
    w = 30 / car.Re
    for x, u, field in (([0.0, 0, 0, w, w], [0.0, 0.0], "vx"),
                        ([30.0, 0, 0, w, w], [0.0, -1.0], "Tb"),
                        ([np.nan, 0, 0, w, w], [0.0, 0.0], "x")):
        with pytest.raises(ValueError, match=field):
            linearize(x, u, car)


def test_api_type_errors_name_the_argument():
    car = paper_vehicle()
    x0 = [30.0, 0.0, 0.0, 30 / car.Re, 30 / car.Re]
    with pytest.raises((TypeError, ValueError), match="t_final"):
        simulate(x0, [0.0, 0.0], t_final="5")
    with pytest.raises((TypeError, ValueError), match="vehicle"):
        simulate(x0, [0.0, 0.0], vehicle="x")
    with pytest.raises((TypeError, ValueError), match="values"):
        car.with_values(None)
    from vehstab.region import region_over_speed, stability_region

    with pytest.raises(TypeError, match="speeds"):
        region_over_speed("30")
    with pytest.raises(TypeError, match="vx"):
        stability_region("30")


def test_negative_torque_inside_a_linear_input_segment_is_refused():
    with pytest.raises(ValueError, match="Tb"):
        InputSignal([0.0, 1.0], [[0.01, 300.0], [0.01, -5000.0]], kind="linear")


def test_every_range_is_a_closed_interval_with_a_reason():
    for name, (lo, hi, _incl, unit, why) in PARAMETER_RANGES.items():
        assert lo < hi and np.isfinite(hi) and unit and len(why) > 5, name
