"""PX4's flight modes as they travel in MAVLink: main and sub mode packed into ``custom_mode``.

PX4 packs its mode into the HEARTBEAT's 32-bit ``custom_mode`` as a union of
``{uint16 reserved; uint8 main_mode; uint8 sub_mode}`` (``px4_custom_mode.h``), so on a
little-endian wire the main mode sits in bits 16-23 and the sub mode in bits 24-31.
MAVSDK decodes exactly this to name the flight mode, and sends ``MAV_CMD_DO_SET_MODE`` with
``param2 = main_mode`` and ``param3 = sub_mode`` to change it.
"""

from __future__ import annotations

import enum


class MainMode(enum.IntEnum):
    """``PX4_CUSTOM_MAIN_MODE``."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class AutoSubMode(enum.IntEnum):
    """``PX4_CUSTOM_SUB_MODE_AUTO``."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6
    RTGS = 7
    FOLLOW_TARGET = 8
    PRECLAND = 9


class FlightMode(enum.StrEnum):
    """The modes the built-in simulator flies, named as MAVSDK names them."""

    HOLD = "HOLD"
    TAKEOFF = "TAKEOFF"
    LAND = "LAND"
    RETURN_TO_LAUNCH = "RETURN_TO_LAUNCH"
    OFFBOARD = "OFFBOARD"


_TO_PX4: dict[FlightMode, tuple[MainMode, int]] = {
    FlightMode.HOLD: (MainMode.AUTO, AutoSubMode.LOITER),
    FlightMode.TAKEOFF: (MainMode.AUTO, AutoSubMode.TAKEOFF),
    FlightMode.LAND: (MainMode.AUTO, AutoSubMode.LAND),
    FlightMode.RETURN_TO_LAUNCH: (MainMode.AUTO, AutoSubMode.RTL),
    FlightMode.OFFBOARD: (MainMode.OFFBOARD, 0),
}


def encode_custom_mode(mode: FlightMode) -> int:
    """The HEARTBEAT ``custom_mode`` PX4 reports for ``mode``."""
    main, sub = _TO_PX4[mode]
    return (int(main) << 16) | (int(sub) << 24)


def decode_custom_mode(custom_mode: int) -> tuple[int, int]:
    """``(main_mode, sub_mode)`` out of a HEARTBEAT ``custom_mode``."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def requested_mode(main_mode: int, sub_mode: int) -> FlightMode | None:
    """The mode a ``MAV_CMD_DO_SET_MODE`` asks for, or None where the simulator has no such mode.

    Like PX4, an AUTO request without a sub mode means Hold (loiter).
    """
    if main_mode == MainMode.OFFBOARD:
        return FlightMode.OFFBOARD
    if main_mode == MainMode.AUTO:
        if sub_mode in (0, AutoSubMode.LOITER, AutoSubMode.READY):
            return FlightMode.HOLD
        for mode, (main, sub) in _TO_PX4.items():
            if main == MainMode.AUTO and sub == sub_mode:
                return mode
    return None


def mode_name(main_mode: int, sub_mode: int) -> str:
    """A readable name for any PX4 main/sub mode pair (for messages)."""
    try:
        main = MainMode(main_mode)
    except ValueError:
        return f"unknown mode (main {main_mode}, sub {sub_mode})"
    if main != MainMode.AUTO:
        return main.name
    try:
        return f"AUTO.{AutoSubMode(sub_mode).name}"
    except ValueError:
        return f"AUTO (sub {sub_mode})"
