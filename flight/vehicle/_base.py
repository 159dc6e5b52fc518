"""The vehicle link the mission runner flies through: an abstract interface, a module per backend.

A link keeps the vehicle's latest telemetry (position, velocity, mode, ...) up to date in the
background and offers the few actions a mission needs. Every method is a coroutine that never
blocks the event loop; errors are :class:`VehicleError` subclasses with a message a field
operator understands.
"""

from __future__ import annotations

import abc
import asyncio
import math
import time
from collections.abc import AsyncGenerator, Callable
from dataclasses import dataclass

from sitl.conventions import DRONE_IDS, client_url

#: PX4's ``COM_OBL_RC_ACT`` value for "Hold mode" (commander_params.c, v1.16).
OFFBOARD_LOSS_HOLD = 5


def default_connection_url(drone_id: int, swarm_size: int | None = None) -> str:
    """The MAVSDK URL that reaches drone N, numbered from 1 like PX4 SITL instance N-1.

    ``udpin://0.0.0.0:<14540+N-1>`` for drones 1 to 10. From the 11th on, PX4 sends every
    instance to 14549, so there the link must send first: ``udpout://127.0.0.1:<14580+N-1>``.
    Drone 10 also sends to 14549, so in a swarm of more than 10 (``swarm_size``) it shares that
    port with the 11th and later and is reached by ``udpout`` too.
    """
    low, high = DRONE_IDS
    if not isinstance(drone_id, int) or not low <= drone_id <= high:
        raise ValueError(f"drone id {drone_id!r} is not an integer in [{low}, {high}]")
    if swarm_size is not None and (not isinstance(swarm_size, int) or swarm_size < drone_id):
        raise ValueError(f"swarm size {swarm_size!r} is not an integer >= drone id {drone_id}")
    return client_url(drone_id - 1, swarm_size)


@dataclass(frozen=True)
class GeodeticFix:
    """A GNSS position: WGS-84 degrees, metres above mean sea level."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    stamp: float
    """``time.monotonic()`` when received."""


@dataclass(frozen=True)
class NedVector:
    """A vector in the vehicle's local north-east-down frame (m or m/s)."""

    north: float
    east: float
    down: float
    stamp: float
    """``time.monotonic()`` when received."""


@dataclass(frozen=True)
class Health:
    """What the vehicle says about its readiness (MAVSDK's ``telemetry.health()``)."""

    global_position_ok: bool = False
    local_position_ok: bool = False
    home_position_ok: bool = False
    armable: bool = False


@dataclass(frozen=True)
class FailsafeEvent:
    """The vehicle left OFFBOARD without being asked: its own failsafe took over."""

    flight_mode: str
    """The mode it switched to, e.g. ``"HOLD"``."""
    stamp: float
    reason: str
    """The vehicle's last status text, if any."""

    def describe(self) -> str:
        why = f" (vehicle says: {self.reason})" if self.reason else ""
        return f"the vehicle left OFFBOARD by itself and is now in {self.flight_mode}{why}"


class VehicleError(Exception):
    """Base of every vehicle-link error; the message is meant for a field operator."""


class VehicleNotFound(VehicleError):
    """No heartbeat from an autopilot within the timeout."""


class VehicleRefused(VehicleError):
    """The vehicle refused an action (arm, takeoff, offboard, hold, land)."""

    def __init__(self, action: str, reason: str) -> None:
        super().__init__(f"the vehicle refused to {action}: {reason}")
        self.action = action
        self.reason = reason


class LandingTimeout(VehicleError):
    """The vehicle did not report itself on the ground and disarmed within the timeout."""


class FailsafeTakeover(VehicleError):
    """The vehicle left OFFBOARD by itself (a failsafe); setpoints are no longer flown."""

    def __init__(self, event: FailsafeEvent) -> None:
        super().__init__(event.describe())
        self.event = event


FailsafeCallback = Callable[[FailsafeEvent], None]


TAKEOFF_ALTITUDE_RANGE_M = (0.5, 120.0)
"""The take-off altitudes above home a link accepts (metres)."""
TAKEOFF_MARGIN_M = 0.3
"""A take-off has reached its altitude within this (metres)."""


def check_finite(name: str, *values: float | None) -> None:
    for v in values:
        if v is not None and not math.isfinite(v):
            raise ValueError(f"{name}: {v!r} is not a finite number")


class VehicleLink(abc.ABC):
    """One vehicle, as the mission runner sees it.

    The telemetry attributes are ``None`` until the first value arrives and are kept up to date
    in the background (one subscription per stream) between :meth:`connect` and :meth:`close`;
    ``heading_deg`` may be read only when offboard starts (the setpoints keep that heading).
    """

    def __init__(self) -> None:
        self.position: GeodeticFix | None = None
        self.velocity_ned: NedVector | None = None
        self.position_ned: NedVector | None = None
        self.home: GeodeticFix | None = None
        self.heading_deg: float | None = None
        self.armed: bool = False
        self.in_air: bool = False
        self.flight_mode: str = "UNKNOWN"
        self.landed_state: str = "UNKNOWN"
        self.health: Health = Health()
        self.last_status_text: str = ""
        self._waiters: set[asyncio.Event] = set()
        self._offboard_expected = False
        self._offboard_seen = False
        self._failsafe: FailsafeEvent | None = None
        self._failsafe_callbacks: list[FailsafeCallback] = []
        self._failsafe_queues: list[asyncio.Queue[FailsafeEvent]] = []

    # -- lifecycle ---------------------------------------------------------------------------

    @abc.abstractmethod
    async def connect(self, timeout_s: float) -> None:
        """Open the link and wait for the vehicle's heartbeat; VehicleNotFound after timeout."""

    @abc.abstractmethod
    async def close(self) -> None:
        """Stop the telemetry tasks and release the link. Safe to call twice."""

    async def __aenter__(self) -> VehicleLink:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def wait_ready(self, timeout_s: float) -> GeodeticFix:
        """Wait until the vehicle has a global position and a home position; returns home."""
        try:
            await self.wait_until(
                lambda: (
                    self.health.global_position_ok
                    and self.health.home_position_ok
                    and self.home is not None
                    and self.position is not None
                ),
                timeout_s,
            )
        except TimeoutError:
            missing = [
                what
                for what, ok in (
                    ("a global position", self.health.global_position_ok and self.position),
                    ("a home position", self.health.home_position_ok and self.home),
                )
                if not ok
            ]
            raise VehicleError(
                f"the vehicle reported no {' and no '.join(missing)} within {timeout_s:g} s"
                " (GNSS fix and estimator ready?)"
            ) from None
        assert self.home is not None
        return self.home

    # -- actions -----------------------------------------------------------------------------

    @abc.abstractmethod
    async def arm(self) -> None: ...

    async def takeoff(self, altitude_m: float, timeout_s: float) -> None:
        """Take off to ``altitude_m`` above home and return once there (in HOLD).

        The checks and the wait are every vehicle's; a backend only sends the command
        (:meth:`_send_takeoff`) and may take its vehicle's word that it is done
        (:meth:`_takeoff_done`)."""
        self._require()
        check_finite("takeoff altitude", altitude_m)
        low, high = TAKEOFF_ALTITUDE_RANGE_M
        if not low <= altitude_m <= high:
            raise ValueError(
                f"takeoff altitude {altitude_m:g} m is not in [{low:g}, {high:g}] m"
            )
        # The vehicle climbs to the altitude above home, where its estimate was when it armed
        # on the ground; its local frame's origin is elsewhere by the estimate's error then
        # (with a consumer receiver's vertical bias, up to a metre), so the climb counts from
        # where it stands now, not from that origin. (Counted from the origin, a take-off that
        # had ended waited 23 s more, until PX4's sway lifted the estimate past the mark.)
        p0 = self.position_ned
        ground_down = p0.down if p0 is not None and not self.in_air else 0.0
        await self._send_takeoff(altitude_m)

        def climbed() -> float:
            p = self.position_ned
            return -(p.down - ground_down) if p is not None else math.nan

        def reached() -> bool:
            height = climbed()
            if math.isnan(height):
                return False
            return height >= altitude_m - TAKEOFF_MARGIN_M or self._takeoff_done(
                altitude_m, height
            )

        try:
            await self.wait_until(reached, timeout_s)
        except TimeoutError:
            height = climbed()
            raise VehicleError(
                f"takeoff did not reach {altitude_m:g} m within {timeout_s:g} s"
                f" (at {height:.1f} m, mode {self.flight_mode})"
            ) from None

    @abc.abstractmethod
    def _require(self) -> None:
        """Raise VehicleError unless connected."""

    @abc.abstractmethod
    async def _send_takeoff(self, altitude_m: float) -> None:
        """Ask the vehicle to take off to ``altitude_m`` (checked); VehicleRefused if it won't."""

    def _takeoff_done(self, altitude_m: float, height_m: float) -> bool:
        """Whether the vehicle itself says its take-off is done (below the margin), having
        climbed ``height_m`` by its estimate; called with each new telemetry sample while
        :meth:`takeoff` waits."""
        return False

    @abc.abstractmethod
    async def start_offboard(self) -> None:
        """Stream zero-velocity setpoints (PX4 refuses offboard without them), then switch."""

    @abc.abstractmethod
    async def set_velocity_ned(
        self, north: float, east: float, down: float, yaw_deg: float | None = None
    ) -> None:
        """Command a velocity in m/s (NED). Raises FailsafeTakeover once the vehicle left
        OFFBOARD by itself."""

    @abc.abstractmethod
    async def set_position_ned(
        self, north: float, east: float, down: float, yaw_deg: float | None = None
    ) -> None:
        """Command a position in the vehicle's local NED frame (metres from its origin)."""

    async def set_position_velocity_ned(
        self, position: tuple[float, float, float], velocity: tuple[float, float, float],
        yaw_deg: float | None = None,
    ) -> None:  # fmt: skip
        """Command a moving position (local NED, m) with its velocity as feed-forward (m/s):
        the vehicle's own position loop follows the point. Raises FailsafeTakeover once the
        vehicle left OFFBOARD by itself."""
        self._require()
        self._raise_if_failsafe()
        check_finite("position-velocity setpoint", *position, *velocity, yaw_deg)
        await self._send_position_velocity(position, velocity, yaw_deg)

    @abc.abstractmethod
    async def _send_position_velocity(
        self, position: tuple[float, float, float], velocity: tuple[float, float, float],
        yaw_deg: float | None,
    ) -> None:  # fmt: skip
        """Send a checked position-velocity setpoint (:meth:`set_position_velocity_ned`)."""

    @abc.abstractmethod
    async def hold(self) -> None:
        """Leave offboard cleanly into HOLD (loiter where it is)."""

    @abc.abstractmethod
    async def land(self) -> None: ...

    @abc.abstractmethod
    async def return_to_launch(self) -> None:
        """Leave offboard into PX4's RETURN_TO_LAUNCH (the link-loss policy ``rtl``)."""

    @abc.abstractmethod
    def zero_velocity_now(self) -> None:
        """Replace the setpoint the link keeps resending with zero velocity, at once and
        without the event loop (a stalled loop's watchdog calls it from its thread). Never
        raises; does nothing when not in offboard."""

    @abc.abstractmethod
    async def set_param_int(self, name: str, value: int) -> None:
        """Set one of the vehicle's integer parameters (PX4's names); VehicleRefused if it
        does not take it."""

    async def hold_on_offboard_loss(self) -> None:
        """Make the vehicle's own answer to a lost setpoint stream (a runner that died, a
        broken link) a position hold where it is: PX4's ``COM_OBL_RC_ACT = 5``. Its default,
        Position mode, cannot run without RC, and PX4 v1.16 SIH was seen to fall back to
        Descend, which lands without position control: the orphan drifted 2.4 m sideways on
        the way down, into a peer's depth, while the peers avoid it at its last position."""
        await self.set_param_int("COM_OBL_RC_ACT", OFFBOARD_LOSS_HOLD)

    @property
    def landed(self) -> bool:
        """On the ground by the vehicle's own land detector, and disarmed: nothing left to do.

        A descending vehicle a few centimetres above the ground is not landed (PX4 still says
        in the air then), and one that touched down stays armed for ``COM_DISARM_LAND``."""
        return not self.in_air and self.landed_state == "ON_GROUND" and not self.armed

    async def wait_landed(self, timeout_s: float) -> None:
        """Wait until :attr:`landed`; :class:`LandingTimeout` after ``timeout_s``."""
        try:
            await self.wait_until(lambda: self.landed, timeout_s)
        except TimeoutError:
            raise LandingTimeout(
                f"the vehicle did not report itself on the ground and disarmed within "
                f"{timeout_s:g} s (mode {self.flight_mode}, landed state {self.landed_state}, "
                f"{'armed' if self.armed else 'disarmed'})"
            ) from None

    async def wait_mode(self, mode: str, timeout_s: float) -> bool:
        """Wait until the vehicle reports flight mode ``mode``; False after ``timeout_s``."""
        try:
            await self.wait_until(lambda: self.flight_mode == mode, timeout_s)
        except TimeoutError:
            return False
        return True

    # -- failsafe notice ---------------------------------------------------------------------

    @property
    def failsafe(self) -> FailsafeEvent | None:
        """The failsafe that took the vehicle out of OFFBOARD, if one did."""
        return self._failsafe

    def on_failsafe(self, callback: FailsafeCallback) -> Callable[[], None]:
        """Call ``callback`` (in the event loop) when a failsafe takes over; returns an
        unsubscribe function."""
        self._failsafe_callbacks.append(callback)
        return lambda: self._failsafe_callbacks.remove(callback)

    async def failsafes(self) -> AsyncGenerator[FailsafeEvent, None]:
        """Yield each failsafe takeover as it happens."""
        queue: asyncio.Queue[FailsafeEvent] = asyncio.Queue()
        self._failsafe_queues.append(queue)
        try:
            while True:
                yield await queue.get()
        finally:
            self._failsafe_queues.remove(queue)

    def _raise_if_failsafe(self) -> None:
        if self._failsafe is not None:
            raise FailsafeTakeover(self._failsafe)

    def _expect_offboard(self, expected: bool) -> None:
        self._offboard_expected = expected
        self._offboard_seen = False
        if expected:
            self._failsafe = None

    def _note_flight_mode(self, mode: str) -> None:
        """Called by the backend on every flight mode update."""
        self.flight_mode = mode
        if not self._offboard_expected:
            return
        if mode == "OFFBOARD":
            self._offboard_seen = True
        elif self._offboard_seen and self._failsafe is None:
            event = FailsafeEvent(mode, time.monotonic(), self.last_status_text)
            self._failsafe = event
            self._offboard_expected = False
            for cb in list(self._failsafe_callbacks):
                cb(event)
            for q in self._failsafe_queues:
                q.put_nowait(event)

    # -- waiting -----------------------------------------------------------------------------

    def _notify(self) -> None:
        """Wake every waiter; the backend calls this after each telemetry update."""
        for ev in self._waiters:
            ev.set()

    async def wait_until(self, predicate: Callable[[], bool], timeout_s: float) -> None:
        """Wait until ``predicate()`` holds, re-checked after every telemetry update;
        TimeoutError after ``timeout_s``. E.g. ``await link.wait_until(lambda: not link.armed, 5)``
        """
        async with asyncio.timeout(timeout_s):
            while True:
                # Registered before the check: a backend that stores samples from another
                # thread wakes waiters only if it sees one, so a sample landing between the
                # check and the wait must find this one already there.
                ev = asyncio.Event()
                self._waiters.add(ev)
                try:
                    if predicate():
                        return
                    await ev.wait()
                finally:
                    self._waiters.discard(ev)
