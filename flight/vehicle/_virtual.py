"""An in-process vehicle for unit tests of the runner: the built-in simulator's model, no sockets.

It flies the same PX4 rules as the stand-in on the wire (offboard refused without a setpoint
stream, HOLD on setpoint loss, takeoff, land and auto-disarm) through the same vehicle model,
stepped by an asyncio task. Like MAVSDK, it keeps resending the last setpoint until told to stop.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import math
import time

from flight.vehicle._base import (
    GeodeticFix,
    Health,
    NedVector,
    VehicleError,
    VehicleLink,
    VehicleNotFound,
    VehicleRefused,
    check_finite,
)
from sitl import CommandResult, FlightMode, Geodetic, NoiseSpec, VehicleModel
from sitl.gnss import GnssErrorModel

_TICK_S = 0.02

_Stream = tuple[
    tuple[float, float, float] | None, tuple[float, float, float] | None, float | None
]


class VirtualVehicle(VehicleLink):
    """A simulated PX4 multicopter in this process.

    ``present=False`` makes a vehicle that never answers (connect raises VehicleNotFound).
    ``speed`` scales simulated time against the event loop's clock, like PX4_SIM_SPEED_FACTOR.
    ``gnss`` biases its reported position by that receiver model (its ground truth stays true).
    """

    def __init__(  # noqa: PLR0913 - keyword-only settings of the simulated vehicle
        self,
        home: Geodetic,
        *,
        system_id: int = 1,
        speed: float = 1.0,
        noise: NoiseSpec | None = None,
        seed: int = 0,
        ready_delay_s: float = 0.0,
        params: dict[str, float] | None = None,
        present: bool = True,
        gnss: GnssErrorModel | None = None,
    ) -> None:
        super().__init__()
        if not (math.isfinite(speed) and 0.1 <= speed <= 50.0):
            raise ValueError(f"speed factor {speed!r} is not in [0.1, 50]")
        self.model = VehicleModel(
            system_id,
            home,
            params=params,
            noise=noise if noise is not None else NoiseSpec.off(),
            seed=seed,
            ready_delay_s=ready_delay_s,
            gnss=gnss,
        )
        self.model.on_status_text = self._status
        self.system_id = system_id
        self.speed = speed
        self.present = present
        self._stream: _Stream | None = None
        self._task: asyncio.Task[None] | None = None
        self.setpoints_sent = 0
        self.setpoint_delay_s = 0.0
        """Fault injection: every setpoint reaches the vehicle this many simulated seconds
        after it was set, in order, as through the backlog of an overloaded link (seen in the
        32-drone benchmark: the stand-in's sockets read seconds behind the runners)."""
        self._in_flight: collections.deque[tuple[float, _Stream | None]] = collections.deque()
        self._delivered: _Stream | None = None

    def _status(self, severity: int, text: str) -> None:
        self.last_status_text = text

    # -- lifecycle ---------------------------------------------------------------------------

    async def connect(self, timeout_s: float) -> None:
        check_finite("connect timeout", timeout_s)
        if not self.present:
            await asyncio.sleep(timeout_s)
            raise VehicleNotFound(
                f"no vehicle found on virtual://{self.system_id} within {timeout_s:g} s"
            )
        if self._task is None:
            self._publish()
            self._task = asyncio.create_task(self._run(), name=f"virtual-{self.system_id}")

    async def close(self) -> None:
        if self._offboard_expected and self.model.mode == FlightMode.OFFBOARD:
            # As the MAVSDK link does: never leave the vehicle in offboard without setpoints.
            self._stream = None
            self.model.set_mode(FlightMode.HOLD)
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        last = loop.time()
        while True:
            await asyncio.sleep(_TICK_S)
            now = loop.time()
            self.step((now - last) * self.speed)
            last = now

    def step(self, dt: float) -> None:
        """Advance the vehicle by ``dt`` simulated seconds (the task does this in real time)."""
        stream = self._stream
        if self.setpoint_delay_s > 0.0:
            # The newest setpoint at least the delay old; until one is, the one before the
            # delay began (a backlog delivers old setpoints, it does not stop them).
            now = self.model.time
            self._in_flight.append((now + self.setpoint_delay_s, stream))
            while self._in_flight and self._in_flight[0][0] <= now:
                self._delivered = self._in_flight.popleft()[1]
            stream = self._delivered
        else:
            self._delivered = stream
        if stream is not None:
            position, velocity, yaw = stream
            if self.model.offer_setpoint(position, velocity, yaw):
                self.setpoints_sent += 1
        self.model.step(dt)
        self._publish()

    def _publish(self) -> None:
        m = self.model
        now = time.monotonic()
        pos, vel = m.estimated_ned()
        if m.ready:
            geo = m.to_geodetic(pos)
            self.position = GeodeticFix(geo.lat_deg, geo.lon_deg, geo.alt_amsl_m, now)
            self.home = GeodeticFix(m.home.lat_deg, m.home.lon_deg, m.home.alt_amsl_m, now)
            self.position_ned = NedVector(pos.n, pos.e, pos.d, now)
            self.velocity_ned = NedVector(vel.n, vel.e, vel.d, now)
        self.heading_deg = math.degrees(m.yaw_rad) % 360.0
        self.armed = m.armed
        self.in_air = m.in_air
        self.landed_state = m.landed_state.name
        self.health = Health(m.ready, m.ready, m.ready, m.ready)
        self._note_flight_mode(m.mode.value)
        self._notify()

    # -- actions -----------------------------------------------------------------------------

    def _require(self) -> None:
        if self._task is None:
            raise VehicleError(f"not connected to virtual vehicle {self.system_id}")

    def _check(self, action: str, result: CommandResult) -> None:
        if result != CommandResult.ACCEPTED:
            why = f"; vehicle says: {self.last_status_text}" if self.last_status_text else ""
            raise VehicleRefused(action, f"{result.name}{why}")

    async def arm(self) -> None:
        self._require()
        self.last_status_text = ""
        self._check("arm", self.model.arm())

    async def _send_takeoff(self, altitude_m: float) -> None:
        self.model.params.set("MIS_TAKEOFF_ALT", altitude_m)
        self._check("take off", self.model.takeoff())

    async def start_offboard(self) -> None:
        self._require()
        yaw = self.model.yaw_rad
        self._stream = (None, (0.0, 0.0, 0.0), yaw)
        await asyncio.sleep(0.3 / self.speed + 2 * _TICK_S)
        self._expect_offboard(True)
        try:
            self._check("start offboard", self.model.set_mode(FlightMode.OFFBOARD))
        except VehicleRefused:
            self._expect_offboard(False)
            raise
        self._publish()

    def _yaw(self, yaw_deg: float | None) -> float | None:
        return math.radians(yaw_deg) if yaw_deg is not None else None

    async def set_velocity_ned(
        self, north: float, east: float, down: float, yaw_deg: float | None = None
    ) -> None:
        self._require()
        self._raise_if_failsafe()
        check_finite("velocity setpoint", north, east, down, yaw_deg)
        self._stream = (None, (north, east, down), self._yaw(yaw_deg))

    async def set_position_ned(
        self, north: float, east: float, down: float, yaw_deg: float | None = None
    ) -> None:
        self._require()
        self._raise_if_failsafe()
        check_finite("position setpoint", north, east, down, yaw_deg)
        self._stream = ((north, east, down), None, self._yaw(yaw_deg))

    async def _send_position_velocity(
        self, position: tuple[float, float, float], velocity: tuple[float, float, float],
        yaw_deg: float | None,
    ) -> None:  # fmt: skip
        self._stream = (position, velocity, self._yaw(yaw_deg))

    async def hold(self) -> None:
        self._require()
        self._expect_offboard(False)
        self._stream = None
        self._check("hold", self.model.set_mode(FlightMode.HOLD))
        self._publish()

    async def set_param_int(self, name: str, value: int) -> None:
        self._require()
        try:
            self.model.params.set(name, float(value))
        except (KeyError, ValueError) as exc:
            raise VehicleRefused(f"set {name} to {value}", str(exc)) from exc

    async def land(self) -> None:
        self._require()
        self._expect_offboard(False)
        self._stream = None
        self._check("land", self.model.land())
        self._publish()

    async def return_to_launch(self) -> None:
        self._require()
        self._expect_offboard(False)
        self._stream = None
        self._check("return to launch", self.model.set_mode(FlightMode.RETURN_TO_LAUNCH))
        self._publish()

    def zero_velocity_now(self) -> None:
        if self._stream is not None:
            self._stream = (None, (0.0, 0.0, 0.0), self._stream[2])
