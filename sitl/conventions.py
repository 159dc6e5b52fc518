"""PX4 SITL's facts that ``flight`` and ``sitl`` both rely on, in one place: its UDP ports, the
shared-port rule, the MAVSDK URL that reaches an instance, and the ranges of ids.

No imports of the project: ``flight`` (the vehicle link, the wire, ``flight run``'s options)
and ``sitl`` (the built-in simulator, the launcher) take them from here.
"""

from __future__ import annotations

from typing import Final

PX4_LOCAL_PORT_BASE: Final = 14580
"""PX4 SITL instance k binds UDP 14580+k (a client may send to it)."""
PX4_REMOTE_PORT_BASE: Final = 14540
"""PX4 SITL instance k sends to UDP 14540+k ..."""
PX4_SHARED_REMOTE_PORT: Final = 14549
"""... and every instance from k = 10 on sends to 14549, shared."""
PX4_GCS_LOCAL_PORT_BASE: Final = 18570
"""The port of instance k's ground-station link."""
GCS_PORT: Final = 14550
"""Where the ground-station links send (QGroundControl listens there)."""

MAVLINK_SYSTEM_IDS: Final = (1, 255)
"""Every MAVLink system id (the wire accepts a state from any of them)."""
DRONE_IDS: Final = (1, 250)
"""The ids a drone of this project may fly with (its MAVLink system id, PX4 SITL instance
id - 1); 251 to 255 are left to ground stations and other MAVLink systems (QGroundControl is
255)."""


def px4_local_port(k: int) -> int:
    """The UDP port PX4 SITL instance k binds (and a client may send to)."""
    return PX4_LOCAL_PORT_BASE + k


def px4_remote_port(k: int) -> int:
    """The UDP port PX4 SITL instance k sends to: 14540+k, and 14549 from k = 10 on."""
    return PX4_REMOTE_PORT_BASE + k if k < 10 else PX4_SHARED_REMOTE_PORT


def shares_port(k: int, count: int | None = None) -> bool:
    """Whether instance k of ``count`` sends to the shared port with others listening there:
    from k = 10 on, and instance 9 (which sends to 14549 too) in a swarm of more than 10."""
    return k >= 10 or (k == 9 and count is not None and count > 10)


def client_url(k: int, count: int | None = None) -> str:
    """The MAVSDK connection URL that reaches instance k of ``count``, as with PX4 SITL: listen
    where it sends, unless that port is shared (then a client listening there would hear them
    all), where the client sends first to the port the instance binds."""
    if not shares_port(k, count):
        return f"udpin://0.0.0.0:{px4_remote_port(k)}"
    return f"udpout://127.0.0.1:{px4_local_port(k)}"
