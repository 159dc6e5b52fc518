"""The vehicle link: how the mission runner talks to its autopilot.

``MavsdkVehicle`` reaches PX4 (or the built-in stand-in) through MAVSDK; ``VirtualVehicle`` is an
in-process twin for unit tests. Both implement :class:`VehicleLink`.
"""

from flight.vehicle._base import (
    FailsafeEvent,
    FailsafeTakeover,
    GeodeticFix,
    Health,
    LandingTimeout,
    NedVector,
    VehicleError,
    VehicleLink,
    VehicleNotFound,
    VehicleRefused,
    default_connection_url,
)
from flight.vehicle._mavsdk import MavsdkVehicle, forward_mavsdk_logs
from flight.vehicle._virtual import VirtualVehicle

__all__ = [
    "FailsafeEvent",
    "FailsafeTakeover",
    "GeodeticFix",
    "Health",
    "LandingTimeout",
    "MavsdkVehicle",
    "NedVector",
    "VehicleError",
    "VehicleLink",
    "VehicleNotFound",
    "VehicleRefused",
    "VirtualVehicle",
    "default_connection_url",
    "forward_mavsdk_logs",
]
