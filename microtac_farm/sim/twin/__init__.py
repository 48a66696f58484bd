"""The microTac digital twin: geometry, contact mechanics and rendering of five distinct sensors.

Pure logic (arrays and dataclasses): ``geometry`` (pins, dome, each sensor's variation),
``contact`` (forces and the skin's displacement for a flat surface), ``sensor`` (``TwinSensor``:
markers, camera, rendering).
"""

from microtac_farm.sim.twin.contact import Contact, ContactParams, ContactPose, solve_contact
from microtac_farm.sim.twin.geometry import (
           MicroTacDesign,
           SensorParams,
           farm_sensor_params,
           make_sensor_params,
)
from microtac_farm.sim.twin.sensor import TwinSensor

__all__ = ["Contact", "ContactParams", "ContactPose", "MicroTacDesign", "SensorParams", "TwinSensor",
           "farm_sensor_params", "make_sensor_params", "solve_contact"]
