"""Headless software-in-the-loop vehicles: PX4 SITL instances or the built-in stand-in.

- :class:`SimSwarm` runs PX4-compatible simulated vehicles on PX4 SITL's UDP ports.
- :class:`VehicleModel` is one such vehicle without the wire (used by the virtual vehicle link).
- :mod:`sitl.launch` starts and stops real PX4 SITL or the simulator as background processes;
  ``python -m sitl up|down`` is its command line.
"""

from sitl._model import CommandResult, Geodetic, LandedState, NoiseSpec, VehicleModel
from sitl._modes import FlightMode, decode_custom_mode, encode_custom_mode
from sitl.conventions import client_url, px4_local_port, px4_remote_port
from sitl.vehicle_sim import (
    InstanceSpec,
    SimSwarm,
    SimVehicle,
    TruthSample,
    VehicleTruth,
    build_specs,
    default_starts,
    parse_start,
)

__all__ = [
    "CommandResult",
    "FlightMode",
    "Geodetic",
    "InstanceSpec",
    "LandedState",
    "NoiseSpec",
    "SimSwarm",
    "SimVehicle",
    "TruthSample",
    "VehicleModel",
    "VehicleTruth",
    "build_specs",
    "client_url",
    "decode_custom_mode",
    "default_starts",
    "encode_custom_mode",
    "parse_start",
    "px4_local_port",
    "px4_remote_port",
]
