import json
import math

import numpy as np
import pytest

from vehstab.models import Vehicle, load_vehicle, paper_vehicle, param_names, save_vehicle


def test_paper_values_and_derived(vehicle):
    assert vehicle.m == 1500 and vehicle.Iz == 3000 and vehicle.beta == 0.7
    assert vehicle.front.Dx == 2574.8 and vehicle.rear.Ey == -1.7908
    # MODEL.md: cornering stiffnesses B C D and the understeer gradient
    assert vehicle.front.cornering_stiffness == pytest.approx(45287, abs=1)
    assert vehicle.rear.cornering_stiffness == pytest.approx(50854, abs=1)
    cf, cr = 45287.0, 50854.0
    K = 1500 * (1.3 / cf - 1.2 / cr) / 2.5**2
    assert vehicle.understeer_gradient == pytest.approx(K, rel=1e-4)
    assert vehicle.understeer_gradient == pytest.approx(1.23e-3, rel=0.01)


@pytest.mark.parametrize(
    "name,value,fragment",
    [
        ("m", 0.0, "m = 0.0 is outside the allowed range [50, 100000] kg"),
        ("Iz", -1.0, "Iz"),
        ("beta", 1.5, "beta = 1.5 is outside the allowed range [0, 1]"),
        ("mu", 0.0, "mu"),
        ("J", math.nan, "J"),
        ("Re", math.inf, "Re"),
        ("Cair_x", -0.1, "Cair_x"),
        ("front.Dy", -5.0, "front.Dy"),
        ("rear.Ex", 1.5, "rear.Ex"),
    ],
)
def test_invalid_values_name_the_field(vehicle, name, value, fragment):
    with pytest.raises(ValueError, match=None) as err:
        vehicle.with_values({name: value})
    assert fragment in str(err.value)


def test_unknown_name_rejected(vehicle):
    with pytest.raises(ValueError, match="unknown vehicle parameter 'mass'"):
        vehicle.with_values({"mass": 1.0})
    with pytest.raises(ValueError, match="unknown vehicle parameter"):
        vehicle.replace(mass=1.0)
    with pytest.raises(ValueError, match="front.Q"):
        Vehicle.from_dict({"front": {"Q": 1.0}})


def test_zero_drag_is_legitimate(vehicle):
    v = vehicle.replace(Cair_x=0.0, Cair_y=0.0)
    assert v.Cair_x == 0.0


def test_vector_round_trip(vehicle):
    v = vehicle.with_values({"mu": 0.8, "front.By": 10.0, "beta": 0.6})
    p = v.to_vector()
    assert p.shape == (len(param_names()),)
    assert Vehicle.from_vector(p) == v
    assert p[param_names().index("front.By")] == 10.0
    with pytest.raises(ValueError, match="p must have"):
        Vehicle.from_vector(p[:-1])


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_file_round_trip(tmp_path, suffix):
    v = paper_vehicle().with_values({"mu": 0.55, "rear.Dy": 1700.0})
    path = save_vehicle(v, tmp_path / f"car{suffix}")
    assert load_vehicle(path) == v


def test_partial_file_and_table(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[vehicle]\nm = 1600\n[vehicle.front]\nDy = 2400\n")
    v = load_vehicle(f)
    assert v.m == 1600 and v.front.Dy == 2400 and v.front.By == 11.275
    g = tmp_path / "p.json"
    g.write_text(json.dumps({"beta": 2}))
    with pytest.raises(ValueError, match="beta"):
        load_vehicle(g)
    with pytest.raises(ValueError, match="must end in .toml or .json"):
        load_vehicle(tmp_path / "p.yaml")
    with pytest.raises(ValueError, match="cannot read"):
        load_vehicle(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("m = = 3")
    with pytest.raises(ValueError, match="cannot parse"):
        load_vehicle(bad)


def test_frozen(vehicle):
    with pytest.raises(AttributeError):
        vehicle.m = 3.0  # type: ignore[misc]
    assert np.isfinite(vehicle.to_vector()).all()


def test_tyre_errors_name_the_axle():
    from vehstab.models import Vehicle, paper_vehicle

    with pytest.raises(ValueError, match=r"front\.Bx = -1"):
        paper_vehicle().with_values({"front.Bx": -1})
    with pytest.raises(ValueError, match=r"rear\.Dy = 0"):
        Vehicle.from_dict({"rear": {"Dy": 0}})
