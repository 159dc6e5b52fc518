"""What one drone knows of itself and of its peers, in the camera frame.

These are the plain values that cross every boundary of the project: the planner reads them,
the MQTT bus carries them (``flight._wire`` encodes them), the simulator and the runner make
them. Positions and velocities are in the camera frame of the paper (metres, m/s): origin at
the camera's optical centre, +y along the optical axis, +x right, +z up.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

Vec3 = tuple[float, float, float]


class Mode(enum.StrEnum):
    """What a drone is doing.

    The planner emits CRUISE, DETOUR, WAIT, ARRIVED and HOLD. The runner adds the phases around
    the planned flight (TAKEOFF, LANDING, LANDED) so that peers see them on the bus.
    """

    CRUISE = "CRUISE"  # straight line to the destination
    DETOUR = "DETOUR"  # moving around a no-entry area
    WAIT = "WAIT"  # stopped, waiting for the opponent to clear the path
    ARRIVED = "ARRIVED"  # at the destination
    HOLD = "HOLD"  # hovering for safety (overlap resolution pending, stale peer, no data)
    TAKEOFF = "TAKEOFF"
    LANDING = "LANDING"
    LANDED = "LANDED"


PLANNER_MODES = frozenset({Mode.CRUISE, Mode.DETOUR, Mode.WAIT, Mode.ARRIVED, Mode.HOLD})


@dataclass(frozen=True, slots=True)
class DroneState:
    """One drone's published state.

    ``stamp`` is the sender's wall-clock time (seconds since the epoch, GNSS-disciplined on a
    real drone) at which ``position`` was measured; ``seq`` increases by one per publication.
    ``online`` is False once the drone's last will (or a clean goodbye) says it left.

    ``sigma_h_m`` and ``sigma_v_m`` are the 1-sigma error of ``position`` (metres) across the
    camera's line of sight, horizontally and vertically: the part of the error that moves the
    drone's image. From GNSS alone they are the fix's horizontal and vertical accuracy (an
    isotropic horizontal error is the same across every line of sight); a position corrected by
    the camera's measurement (``flight.estimate``) has a much smaller one. The error along the
    line of sight (depth) does not move the image and is not shared. 0: not known (a version-1
    peer), and the planner's fixed ``position_uncertainty_m`` alone covers it.
    """

    drone_id: int
    seq: int
    stamp: float
    position: Vec3
    velocity: Vec3
    destination: Vec3
    mode: Mode
    online: bool = True
    sigma_h_m: float = 0.0
    sigma_v_m: float = 0.0


@dataclass(frozen=True, slots=True)
class Peer:
    """A peer's latest state as the receiving drone sees it.

    ``age_s`` is how old that state is: the time since it arrived by the receiver's own clock,
    plus the time it spent travelling beyond the fastest delivery seen from that peer
    (``flight.bus._peers.ClockOffset``: clocks of different drones are not synchronised, so only
    the excess over the peer's smallest arrival-minus-stamp counts). The planner treats a peer
    whose age exceeds its staleness threshold conservatively.
    """

    state: DroneState
    age_s: float = 0.0
    silent_s: float | None = None
    """Time since the last message from this peer arrived (None: the same as ``age_s``)."""
    replayed: bool = False
    """Known only from a retained replay: no live state of its run has arrived yet."""
    sway_m: float = 0.0
    """How far the peer's vehicle may stray from its reported position, in metres across the
    line of sight, before the next state shows it (a position hold's sway): the planner widens
    the peer's no-entry area by it. Unlike the shared sigmas it says nothing about where the
    peer is, so it never makes which side of it this drone is on a guess. Set by
    ``flight.supervisor.select_peers``; 0 for a peer taken as it is."""


@dataclass(frozen=True, slots=True)
class CameraMeasurement:
    """The edge server's measurement of one identified drone in one frame of one camera.

    ``stamp`` is the frame's capture time by the edge server's clock (seconds since the epoch,
    disciplined like the drones' clocks); ``centre_px`` is the centre of the drone's image in
    pixels (column, row; rows grow downwards, :meth:`flight.camera.Camera.to_pixels`);
    ``size_px`` the width and height of its image (the detector's box); ``sigma_px`` the
    1-sigma error of the centre per image axis, in pixels.
    """

    drone_id: int
    camera_id: str
    frame: int
    stamp: float
    centre_px: tuple[float, float]
    size_px: tuple[float, float]
    sigma_px: float
