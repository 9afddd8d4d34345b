"""Which model a vehicle is: the one place that maps a vehicle object to its model family.

Two families today: the paper's single-track car (:class:`~vehstab.models.Vehicle`, tyre
forces independent of the axle load) and CommonRoad's single-track drift model with static
load transfer (:class:`~vehstab.models.commonroad.CommonRoadVehicle`). Code that only needs
the model's Functions takes them from :func:`vehicle_model`, never from a family's builder.
"""

from __future__ import annotations

from typing import Any

from .dynamics import ModelForm, VehicleModel, build_model
from .parameters import Vehicle

__all__ = ["vehicle_model", "family_of", "is_vehicle", "FAMILIES"]

#: Family names, as stored with results.
FAMILIES = ("paper", "commonroad-std")


def is_vehicle(obj: Any) -> bool:
    """Is ``obj`` a vehicle of a known family?"""
    from .commonroad import CommonRoadVehicle

    return isinstance(obj, (Vehicle, CommonRoadVehicle))


def family_of(vehicle: Any) -> str:
    """The family name of ``vehicle`` (``TypeError`` for anything else)."""
    from .commonroad import CommonRoadVehicle

    if isinstance(vehicle, Vehicle):
        return "paper"
    if isinstance(vehicle, CommonRoadVehicle):
        return "commonroad-std"
    raise TypeError(f"vehicle must be a Vehicle or a CommonRoadVehicle, got "
                    f"{type(vehicle).__name__}")


def vehicle_model(vehicle: Any, form: ModelForm | str = ModelForm.ORIGINAL) -> VehicleModel:
    """The CasADi Functions of ``vehicle``'s family in ``form``."""
    fam = family_of(vehicle)
    if fam == "paper":
        return build_model(form)
    from .commonroad import build_commonroad_model

    return build_commonroad_model(form)
