"""The plant physics, once: atmosphere, rotor, motor, ESC, battery, thermal, vehicle, and the plant that
combines them (steady operating points and the closed-loop step). Parameters in :mod:`.params`."""
from . import atmosphere, battery, esc, motor, params, plant, rotor, thermal, vehicle
from .params import (BatteryParams, EscParams, MotorParams, PlantParams, RotorParams, ThermalParams,
                     VehicleParams)

__all__ = ["atmosphere", "battery", "esc", "motor", "params", "plant", "rotor", "thermal", "vehicle",
           "PlantParams", "RotorParams", "MotorParams", "EscParams", "BatteryParams", "ThermalParams",
           "VehicleParams"]
