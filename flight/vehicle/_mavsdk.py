"""The vehicle link over MAVSDK (``mavsdk.asyncio``, the native binding): PX4 or the stand-in.

Each link owns its own :class:`mavsdk.asyncio.Mavsdk` instance and connection, so several
runners on one machine never share state. MAVSDK's blocking calls already run in the default
executor inside ``mavsdk.asyncio``; what is left blocking here (destroying the instance) is
moved there too.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import math
import re
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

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

log = logging.getLogger(__name__)

_URL = re.compile(r"^(udpin|udpout|udp|tcpin|tcpout|tcp|serial)://\S+$")
_SETPOINT_WARMUP_S = 0.3  # MAVSDK resends at 20 Hz: ~6 setpoints, well above PX4's 2 Hz
_TAKEOFF_DONE_SHORT_M = 1.0  # PX4 finished its take-off this far short at most: accepted
_MODE_CONFIRM_S = 2.5  # two of PX4's 1 Hz heartbeats, and some
# Starting offboard (:meth:`MavsdkVehicle.start_offboard`). PX4 reports its mode in a 1 Hz
# heartbeat, which a loaded machine delivers late: a switch counts as not taken once this many
# mode reports after PX4's accept all say otherwise, and at least the shorter time has passed;
# the longer one bounds a link whose reports stopped coming.
OFFBOARD_START_TRIES = 3
_OFFBOARD_MODE_REPORTS = 3
_OFFBOARD_MODE_MIN_S = 2.5
_OFFBOARD_MODE_MAX_S = 8.0
# PX4's documentation asks for the setpoint stream to run for a second before the switch; the
# first try keeps the short warm-up that has always sufficed, a retry streams this long first.
_OFFBOARD_RETRY_STREAM_S = 1.0
# How often the zero setpoint is set again around a switch: well inside PX4's 2 Hz rule.
_OFFBOARD_RESTREAM_S = 0.25


class MavsdkVehicle(VehicleLink):
    """A vehicle reached through MAVSDK at ``url`` (e.g. ``udpin://0.0.0.0:14540``).

    ``telemetry_rate_hz``: ask the vehicle, once connected, for the position streams at this
    rate (the runner's control rate); None leaves the vehicle's own rates.
    """

    def __init__(
        self, url: str, *, system_id: int | None = None, telemetry_rate_hz: float | None = None
    ) -> None:
        super().__init__()
        if telemetry_rate_hz is not None and not (
            math.isfinite(telemetry_rate_hz) and 0 < telemetry_rate_hz <= 1000
        ):
            raise ValueError(f"telemetry rate {telemetry_rate_hz!r} Hz is not in (0, 1000] Hz")
        if not isinstance(url, str) or not _URL.match(url):
            raise ValueError(
                f"connection URL {url!r} is not a MAVSDK URL such as udpin://0.0.0.0:14540,"
                " udpout://127.0.0.1:14590 or serial:///dev/ttyUSB0:57600"
            )
        self.url = url
        self.system_id = system_id
        self._mavsdk: Any = None
        self._telemetry: Any = None
        self._action: Any = None
        self._seen_takeoff = False  # PX4 has been in TAKEOFF since the last take-off asked
        self._offboard: Any = None
        self._param: Any = None
        self.telemetry_rate_hz = telemetry_rate_hz
        self.telemetry_rates_hz: dict[str, float] = {}
        """The stream rates the vehicle accepted: ``position``, ``local``."""
        self._tasks: list[asyncio.Task[None]] = []
        self._native_subscriptions = 0
        self._native_offboard: Any = None
        self._system: Any = None
        self._yaw_deg = 0.0
        self._mode_reports = 0
        self._closed = False

    # -- lifecycle ---------------------------------------------------------------------------

    async def connect(self, timeout_s: float) -> None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk, MavsdkConnectionError
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        check_finite("connect timeout", timeout_s)
        if self._mavsdk is not None:
            raise VehicleError(f"already connected to {self.url}")
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        self._mavsdk = Mavsdk(config)
        try:
            await self._mavsdk.add_any_connection(self.url)
        except MavsdkConnectionError as exc:
            await self._destroy()
            hint = (
                ": the port is taken; is another runner already listening on it?"
                if "BIND" in str(exc).upper()
                else ""
            )
            raise VehicleError(f"cannot open the vehicle link {self.url} ({exc}){hint}") from exc
        if self.system_id is None:
            system = await self._mavsdk.first_autopilot(timeout_s=timeout_s)
            seen: list[int] = []
        else:
            # Several vehicles may send to one port (PX4 sends instances 9 and up all to
            # 14549): wait for ours, not for whichever speaks first.
            system, seen = await self._find_system(self.system_id, timeout_s)
        if system is None:
            await self._destroy()
            if seen:
                raise VehicleError(
                    f"the vehicles on {self.url} are MAVLink system(s)"
                    f" {', '.join(map(str, sorted(seen)))}, not {self.system_id} as expected:"
                    " wrong port?"
                )
            raise VehicleNotFound(
                f"no vehicle found on {self.url} within {timeout_s:g} s (no autopilot heartbeat):"
                " is the vehicle powered, and the link and port right?"
            )
        found_id = await system.get_system_id()
        self.system_id = found_id
        self._system = system
        self._telemetry = TelemetryAsync(system)
        self._action = ActionAsync(system)
        self._offboard = OffboardAsync(system)
        # Setpoints go straight to the native plugin: MAVSDK's set_velocity_ned and
        # set_position_ned only store the setpoint and send one datagram, never wait for the
        # vehicle, so the round trip through the executor (a thread hand-off each way, every
        # tick) that mavsdk.asyncio makes of them buys nothing.
        self._native_offboard = getattr(self._offboard, "_plugin", None)
        self._start_streams()
        if self.telemetry_rate_hz is not None:
            await self._request_rates(self.telemetry_rate_hz)

    async def _find_system(self, want: int, timeout_s: float) -> tuple[Any, list[int]]:
        seen: set[int] = set()
        try:
            async with asyncio.timeout(timeout_s):
                while True:
                    for system in await self._mavsdk.get_systems():
                        if not await system.has_autopilot():
                            continue
                        sid = await system.get_system_id()
                        if sid == want:
                            return system, sorted(seen)
                        seen.add(sid)
                    await asyncio.sleep(0.1)
        except TimeoutError:
            return None, sorted(seen)

    async def _request_rates(self, rate_hz: float) -> None:
        """Ask the vehicle for the position streams at ``rate_hz`` and no faster.

        PX4's onboard link sends GLOBAL_POSITION_INT at 50 Hz and LOCAL_POSITION_NED at 30 Hz
        by default; every sample costs the runner a trip through MAVSDK's callback thread,
        while the control loop reads one per tick. MAVSDK turns each request into
        MAV_CMD_SET_MESSAGE_INTERVAL (``set_rate_position`` also sets the velocity and heading,
        which come from the same message). A vehicle that refuses keeps its own rates: the
        runner still flies, only at a higher cost, so a refusal is logged and not raised.
        """
        from mavsdk.asyncio.plugins.telemetry import TelemetryError

        tel = self._telemetry
        for what, request in (
            ("position (GLOBAL_POSITION_INT)", tel.set_rate_position),
            ("local position (LOCAL_POSITION_NED)", tel.set_rate_position_velocity_ned),
        ):
            try:
                await request(rate_hz)
            except TelemetryError as exc:
                log.warning(
                    "vehicle %s did not take the %s rate of %g Hz (%s); it keeps its own",
                    self.system_id, what, rate_hz, exc,
                )  # fmt: skip
            else:
                self.telemetry_rates_hz[what.split(" ")[0]] = rate_hz

    def _start_streams(self) -> None:
        """Follow the telemetry, the latest value of each stream kept in an attribute.

        The two position streams (the global position from GLOBAL_POSITION_INT; the local
        position and the velocity, both from LOCAL_POSITION_NED; each at the control rate
        once :meth:`_request_rates` got it) are stored by MAVSDK's callback thread itself:
        the control loop reads the latest value once per tick, so waking the event loop for
        every sample (what ``mavsdk.asyncio``'s ``subscribe_*`` generators do) would cost a
        loop iteration, a queue and a task switch per sample for nothing. The loop is woken
        only while a ``wait_until`` waits. The other streams (arming, modes, health, home,
        status text: a few a second) change what the runner decides, so they are handed to
        the event loop. The heading is read when offboard starts (:meth:`_read_heading`).
        """
        loop = asyncio.get_running_loop()
        native = getattr(self._telemetry, "_plugin", None)
        if native is None:  # a binding without the native plugin underneath: all async
            log.debug("mavsdk.asyncio has no native telemetry plugin; following streams async")

        def fix(p: Any) -> None:
            if math.isfinite(p.latitude_deg) and math.isfinite(p.longitude_deg):
                self.position = GeodeticFix(
                    p.latitude_deg, p.longitude_deg, p.absolute_altitude_m, time.monotonic()
                )

        def home(h: Any) -> None:
            self.home = GeodeticFix(
                h.latitude_deg, h.longitude_deg, h.absolute_altitude_m, time.monotonic()
            )

        def pos_vel_ned(pv: Any) -> None:
            # LOCAL_POSITION_NED carries the velocity too (as floats; GLOBAL_POSITION_INT's
            # copy of it is rounded to cm/s): one stream, one callback, for both.
            p, v, stamp = pv.position, pv.velocity, time.monotonic()
            self.velocity_ned = NedVector(v.north_m_s, v.east_m_s, v.down_m_s, stamp)
            self.position_ned = NedVector(p.north_m, p.east_m, p.down_m, stamp)

        def health(h: Any) -> None:
            self.health = Health(
                h.is_global_position_ok,
                h.is_local_position_ok,
                h.is_home_position_ok,
                h.is_armable,
            )

        def status(s: Any) -> None:
            self.last_status_text = s.text
            log.info("vehicle %s says: %s", self.system_id, s.text)

        def setter(name: str, conv: Callable[[Any], Any] = lambda x: x) -> Callable[[Any], None]:
            def apply(v: Any) -> None:
                setattr(self, name, conv(v))

            return apply

        # (stream, stored by the callback thread?, what to do with a sample)
        streams: list[tuple[str, bool, Callable[[Any], None]]] = [
            ("position", True, fix),
            ("position_velocity_ned", True, pos_vel_ned),
            ("home", False, home),
            ("armed", False, setter("armed", bool)),
            ("in_air", False, setter("in_air", bool)),
            ("landed_state", False, setter("landed_state", _name)),
            ("flight_mode", False, self._on_mode_report),
            ("health", False, health),
            ("status_text", False, status),
        ]
        for name, stored, apply in streams:
            if native is None:
                subscribe = getattr(self._telemetry, f"subscribe_{name}")
                self._tasks.append(
                    asyncio.create_task(
                        self._follow(name, subscribe, apply), name=f"telemetry-{name}"
                    )
                )
                continue
            callback = (
                self._stored_callback(loop, name, apply)
                if stored
                else self._posted_callback(loop, name, apply)
            )
            getattr(native, f"subscribe_{name}")(callback)
            self._native_subscriptions += 1

    def _on_mode_report(self, mode: Any) -> None:
        # MAVSDK reports the mode with every autopilot heartbeat (1 Hz on PX4), changed or not:
        # the count tells how many heartbeats came while a switch was awaited.
        self._mode_reports += 1
        self._note_flight_mode(_name(mode))

    def _stored_callback(
        self, loop: asyncio.AbstractEventLoop, name: str, apply: Callable[[Any], None]
    ) -> Callable[[Any, Any], None]:
        """A callback run by MAVSDK's thread that stores the sample (an attribute assignment,
        atomic under the GIL) and wakes the loop only if someone waits for telemetry."""

        def callback(value: Any, _user_data: Any) -> None:
            try:
                apply(value)
            except Exception:  # one odd sample must not end the stream
                log.exception("telemetry %s: cannot use %r", name, value)
                return
            if self._waiters:
                with contextlib.suppress(RuntimeError):  # the loop is closing
                    loop.call_soon_threadsafe(self._notify)

        return callback

    def _posted_callback(
        self, loop: asyncio.AbstractEventLoop, name: str, apply: Callable[[Any], None]
    ) -> Callable[[Any, Any], None]:
        """A callback run by MAVSDK's thread that hands the sample to the event loop."""

        def on_loop(value: Any) -> None:
            if self._closed:
                return
            try:
                apply(value)
            except Exception:  # one odd sample must not end the stream
                log.exception("telemetry %s: cannot use %r", name, value)
            self._notify()

        def callback(value: Any, _user_data: Any) -> None:
            with contextlib.suppress(RuntimeError):  # the loop is closing
                loop.call_soon_threadsafe(on_loop, value)

        return callback

    async def _follow(
        self,
        name: str,
        subscribe: Callable[[], AsyncIterator[Any]],
        apply: Callable[[Any], None],
    ) -> None:
        try:
            async for value in subscribe():
                try:
                    apply(value)
                except Exception:  # one odd sample must not end the stream
                    log.exception("telemetry %s: cannot use %r", name, value)
                self._notify()
        except asyncio.CancelledError:
            raise
        except Exception:
            log.exception("telemetry stream %s ended", name)

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._offboard_expected and self.flight_mode == "OFFBOARD" and self._offboard:
            # Safety: never leave the vehicle in offboard with nobody sending setpoints.
            with contextlib.suppress(Exception):
                async with asyncio.timeout(3.0):
                    await self._offboard.stop()
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks.clear()
        await self._destroy()

    async def _destroy(self) -> None:
        # On the event loop's own thread, on purpose: MAVSDK aborts the process when a System
        # handle is released (by the garbage collector, on this thread) while another thread
        # runs Mavsdk.destroy. Closing blocks the loop once, for a few milliseconds.
        plugins = [p for p in (self._offboard, self._action, self._telemetry) if p is not None]
        self._offboard = self._action = self._telemetry = self._native_offboard = None
        self._param = None
        for plugin in plugins:
            plugin.destroy()
        if self._system is not None:
            system, self._system = self._system, None
            system._system.destroy()
        if self._mavsdk is not None:
            mavsdk, self._mavsdk = self._mavsdk, None
            gc.collect()  # stray System wrappers go now, not in the middle of destroy()
            started = time.monotonic()
            mavsdk.destroy()
            log.debug(
                "MAVSDK instance for %s destroyed in %.3f s", self.url, time.monotonic() - started
            )

    # -- actions -----------------------------------------------------------------------------

    def _require(self) -> None:
        if self._action is None:
            raise VehicleError(f"not connected to a vehicle on {self.url}")

    async def _refused(self, action: str, exc: Exception) -> VehicleRefused:
        # PX4 sends its reason as a status text next to the rejection; let it arrive.
        await asyncio.sleep(0.2)
        result = getattr(getattr(exc, "result", None), "name", str(exc))
        reason = f"{result}" + (
            f"; vehicle says: {self.last_status_text}" if self.last_status_text else ""
        )
        return VehicleRefused(action, reason)

    async def arm(self) -> None:
        from mavsdk.asyncio.plugins.action import ActionError

        self._require()
        self.last_status_text = ""
        try:
            await self._action.arm()
        except ActionError as exc:
            raise await self._refused("arm", exc) from exc

    async def _send_takeoff(self, altitude_m: float) -> None:
        from mavsdk.asyncio.plugins.action import ActionError

        self.last_status_text = ""
        self._seen_takeoff = False
        try:
            await self._action.set_takeoff_altitude(altitude_m)
        except ActionError as exc:
            raise await self._refused(f"set the takeoff altitude to {altitude_m:g} m", exc) from exc
        try:
            await self._action.takeoff()
        except ActionError as exc:
            raise await self._refused("take off", exc) from exc

    def _takeoff_done(self, altitude_m: float, height_m: float) -> bool:
        # PX4 says its take-off is done by leaving TAKEOFF for HOLD; its estimate may then
        # read short of the altitude asked (its position loop and sway), so its word counts,
        # within reason.
        self._seen_takeoff = self._seen_takeoff or self.flight_mode == "TAKEOFF"
        return (
            self._seen_takeoff
            and self.flight_mode == "HOLD"
            and self.in_air
            and height_m >= altitude_m - _TAKEOFF_DONE_SHORT_M
        )

    async def _read_heading(self) -> None:
        """The vehicle's latest heading, which offboard setpoints keep. Read when needed, not
        followed: it would be one more callback per position sample for a value used once."""
        from mavsdk.asyncio.plugins.telemetry import TelemetryError

        with contextlib.suppress(TelemetryError):
            h = await self._telemetry.heading()
            if math.isfinite(h.heading_deg):
                self.heading_deg = h.heading_deg

    async def start_offboard(self) -> None:
        """Stream the zero setpoint, switch to OFFBOARD and wait until the vehicle reports it;
        up to :data:`OFFBOARD_START_TRIES` times, each try logged with the vehicle's last
        status text. PX4 refuses the switch, or leaves offboard again at once (its
        offboard-loss fallback, HOLD), while its last setpoint is older than ``COM_OF_LOSS_T``
        or its local position or velocity is invalid; and MAVSDK stops resending the setpoint
        by itself once a heartbeat more than 3 s after the switch does not say OFFBOARD, so
        the setpoint is set again before every try and while the mode is awaited. After the
        last try the vehicle is asked for HOLD (where it is after a take-off) and the error
        says what happened: :class:`VehicleRefused` if the last switch was refused,
        :class:`VehicleError` if it was accepted but never reported."""
        from mavsdk.asyncio.plugins.offboard import OffboardError

        self._require()
        await self._read_heading()
        self._yaw_deg = self.heading_deg if self.heading_deg is not None else 0.0
        started = time.monotonic()
        refusal: OffboardError | None = None
        for attempt in range(1, OFFBOARD_START_TRIES + 1):
            self.last_status_text = ""
            await self._stream_zero_setpoint_for(
                _SETPOINT_WARMUP_S if attempt == 1 else _OFFBOARD_RETRY_STREAM_S
            )
            self._expect_offboard(True)
            try:
                await self._offboard.start()
            except OffboardError as exc:
                self._expect_offboard(False)
                refusal = exc
                await asyncio.sleep(0.2)  # PX4 sends its reason as a status text beside it
                self._log_offboard_try(attempt, f"refused ({_name(exc.result)})")
                continue
            refusal = None
            if await self._await_offboard():
                if attempt > 1:
                    log.warning(
                        "vehicle %s: in OFFBOARD on try %d of %d, %.1f s after the first",
                        self.system_id, attempt, OFFBOARD_START_TRIES,
                        time.monotonic() - started,
                    )  # fmt: skip
                return
            self._expect_offboard(False)
            self._log_offboard_try(attempt, f"accepted, but it still reports {self.flight_mode}")
        said = self.last_status_text
        left_in = await self._hold_after_failed_start()
        tries = f"{OFFBOARD_START_TRIES} tries over {time.monotonic() - started:.0f} s"
        check = (
            "check that the setpoints reach the vehicle (more than 2 Hz, none older than its "
            "COM_OF_LOSS_T) and that its local position and velocity are valid"
        )
        if refusal is not None:
            reason = f"{_name(refusal.result)} on the last of {tries}" + (
                f"; vehicle says: {said}" if said else ""
            )
            raise VehicleRefused("start offboard", f"{reason}; {left_in}; {check}")
        raise VehicleError(
            f"the vehicle accepted offboard but reports {self.flight_mode}, {tries}"
            + (f" (vehicle says: {said})" if said else "")
            + f"; {left_in}; {check}"
        )

    async def _stream_zero_setpoint(self) -> None:
        """Set the zero-velocity setpoint: MAVSDK sends it at once and resends it at 20 Hz,
        and starts resending again if it had stopped."""
        await self._send_velocity(0.0, 0.0, 0.0, "the zero setpoint before offboard")

    async def _stream_zero_setpoint_for(self, seconds: float) -> None:
        """Stream the zero setpoint for ``seconds``, set again every
        :data:`_OFFBOARD_RESTREAM_S` and last just before returning: after a try that PX4 did
        not take, MAVSDK stops its resend at the next heartbeat (its 3 s since the last switch
        have passed), and a switch asked for then would find no setpoint set."""
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            await self._stream_zero_setpoint()
            await asyncio.sleep(min(left, _OFFBOARD_RESTREAM_S))
        await self._stream_zero_setpoint()

    async def _await_offboard(self) -> bool:
        """True once the vehicle reports OFFBOARD; False once :data:`_OFFBOARD_MODE_REPORTS`
        mode reports since now said otherwise and :data:`_OFFBOARD_MODE_MIN_S` passed, or
        after :data:`_OFFBOARD_MODE_MAX_S` whatever came."""
        start, reports = time.monotonic(), self._mode_reports

        def decided() -> bool:
            if self.flight_mode == "OFFBOARD":
                return True
            waited = time.monotonic() - start
            return waited >= _OFFBOARD_MODE_MAX_S or (
                waited >= _OFFBOARD_MODE_MIN_S
                and self._mode_reports - reports >= _OFFBOARD_MODE_REPORTS
            )

        while not decided():
            with contextlib.suppress(TimeoutError):
                await self.wait_until(decided, _OFFBOARD_RESTREAM_S)
            if self.flight_mode != "OFFBOARD":
                await self._stream_zero_setpoint()
        return self.flight_mode == "OFFBOARD"

    def _log_offboard_try(self, attempt: int, what: str) -> None:
        said = f"; vehicle says: {self.last_status_text}" if self.last_status_text else ""
        again = "trying again" if attempt < OFFBOARD_START_TRIES else "giving up"
        log.warning(
            "vehicle %s: offboard start, try %d of %d: %s%s; %s",
            self.system_id, attempt, OFFBOARD_START_TRIES, what, said, again,
        )  # fmt: skip

    async def _hold_after_failed_start(self) -> str:
        """Stop MAVSDK's setpoint stream and ask for HOLD, which PX4 keeps in the air (the mode
        a take-off ends in); returns where the vehicle was left, for the error message."""
        from mavsdk.asyncio.plugins.action import ActionError
        from mavsdk.asyncio.plugins.offboard import OffboardError

        try:
            async with asyncio.timeout(3.0):
                await self._offboard.stop()  # no more setpoints, and HOLD
        except (OffboardError, ActionError, TimeoutError) as exc:
            log.warning("vehicle %s: HOLD after the failed offboard start: %s", self.system_id, exc)
        if await self.wait_mode("HOLD", _MODE_CONFIRM_S):
            return "the vehicle was left in HOLD"
        return f"the vehicle reports {self.flight_mode}, not HOLD, after being asked for HOLD"

    async def set_velocity_ned(
        self, north: float, east: float, down: float, yaw_deg: float | None = None
    ) -> None:
        self._require()
        self._raise_if_failsafe()
        check_finite("velocity setpoint", north, east, down, yaw_deg)
        if yaw_deg is not None:
            self._yaw_deg = yaw_deg
        await self._send_velocity(north, east, down, "the velocity setpoint")

    async def _send_velocity(self, north: float, east: float, down: float, what: str) -> None:
        from mavsdk.asyncio.plugins.offboard import OffboardError, VelocityNedYaw

        setpoint = VelocityNedYaw(north, east, down, self._yaw_deg)
        try:
            if self._native_offboard is not None:
                self._native_offboard.set_velocity_ned(setpoint)
            else:
                await self._offboard.set_velocity_ned(setpoint)
        except OffboardError as exc:
            raise VehicleError(f"cannot send {what}: {exc}") from exc

    async def set_position_ned(
        self, north: float, east: float, down: float, yaw_deg: float | None = None
    ) -> None:
        from mavsdk.asyncio.plugins.offboard import OffboardError, PositionNedYaw

        self._require()
        self._raise_if_failsafe()
        check_finite("position setpoint", north, east, down, yaw_deg)
        if yaw_deg is not None:
            self._yaw_deg = yaw_deg
        setpoint = PositionNedYaw(north, east, down, self._yaw_deg)
        try:
            if self._native_offboard is not None:
                self._native_offboard.set_position_ned(setpoint)
            else:
                await self._offboard.set_position_ned(setpoint)
        except OffboardError as exc:
            raise VehicleError(f"cannot send the position setpoint: {exc}") from exc

    async def _send_position_velocity(
        self, position: tuple[float, float, float], velocity: tuple[float, float, float],
        yaw_deg: float | None,
    ) -> None:  # fmt: skip
        from mavsdk.asyncio.plugins.offboard import OffboardError, PositionNedYaw, VelocityNedYaw

        if yaw_deg is not None:
            self._yaw_deg = yaw_deg
        pos = PositionNedYaw(*position, self._yaw_deg)
        vel = VelocityNedYaw(*velocity, self._yaw_deg)
        try:
            if self._native_offboard is not None:
                self._native_offboard.set_position_velocity_ned(pos, vel)
            else:
                await self._offboard.set_position_velocity_ned(pos, vel)
        except OffboardError as exc:
            raise VehicleError(f"cannot send the position-velocity setpoint: {exc}") from exc

    async def hold(self) -> None:
        from mavsdk.asyncio.plugins.action import ActionError
        from mavsdk.asyncio.plugins.offboard import OffboardError

        self._require()
        self._expect_offboard(False)
        self.last_status_text = ""
        try:
            if await self._offboard.is_active():
                await self._offboard.stop()
            else:
                await self._action.hold()
        except (OffboardError, ActionError) as exc:
            raise await self._refused("hold", exc) from exc
        # An accepted command is not yet a mode: confirm HOLD from the heartbeat (1 Hz on
        # PX4), and ask once more if it does not come, so that the vehicle is never left in
        # OFFBOARD once setpoints stop.
        if await self.wait_mode("HOLD", _MODE_CONFIRM_S):
            return
        try:
            await self._action.hold()
        except ActionError as exc:
            raise await self._refused("hold", exc) from exc
        if not await self.wait_mode("HOLD", _MODE_CONFIRM_S):
            raise VehicleError(
                f"the vehicle accepted HOLD twice but still reports {self.flight_mode} after "
                f"{2 * _MODE_CONFIRM_S:g} s"
            )

    async def reposition(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> None:
        """PX4's own flight to a point and hold there (MAV_CMD_DO_REPOSITION, MAVSDK's
        ``goto_location``): not used by the runner, but the reference its position control is
        measured against (``benchmarks/px4_hold.py``)."""
        from mavsdk.asyncio.plugins.action import ActionError

        self._require()
        check_finite("reposition target", lat_deg, lon_deg, alt_amsl_m)
        self._expect_offboard(False)
        self.last_status_text = ""
        try:
            await self._action.goto_location(lat_deg, lon_deg, alt_amsl_m, math.nan)
        except ActionError as exc:
            raise await self._refused("reposition", exc) from exc

    async def return_to_launch(self) -> None:
        from mavsdk.asyncio.plugins.action import ActionError

        self._require()
        self._expect_offboard(False)
        self.last_status_text = ""
        try:
            await self._action.return_to_launch()
        except ActionError as exc:
            raise await self._refused("return to launch", exc) from exc

    def zero_velocity_now(self) -> None:
        native = self._native_offboard
        if native is None:
            return
        try:
            from mavsdk.asyncio.plugins.offboard import VelocityNedYaw

            # MAVSDK's plugin keeps and resends the last setpoint by itself: replacing it is
            # one C++ call, safe from any thread.
            native.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, self._yaw_deg))
        except Exception:  # never raise from a safety path
            log.exception("could not set a zero velocity setpoint")

    async def set_param_int(self, name: str, value: int) -> None:
        from mavsdk.asyncio.plugins.param import ParamAsync, ParamError

        self._require()
        if self._param is None:
            self._param = ParamAsync(self._system)
        self.last_status_text = ""
        try:
            await self._param.set_param_int(name, int(value))
        except ParamError as exc:
            raise await self._refused(f"set {name} to {value}", exc) from exc

    async def land(self) -> None:
        from mavsdk.asyncio.plugins.action import ActionError

        self._require()
        self._expect_offboard(False)
        self.last_status_text = ""
        try:
            await self._action.land()
        except ActionError as exc:
            raise await self._refused("land", exc) from exc


def forward_mavsdk_logs(logger: logging.Logger | None = None) -> None:
    """Send MAVSDK's own log lines (process-wide) to ``logger`` instead of stdout.

    MAVSDK prints every debug line of every instance to stdout by default; a runner wants
    them in its log at the right level.
    """
    from mavsdk.logging import LogLevel, log_subscribe

    target = logger if logger is not None else logging.getLogger("mavsdk")
    levels = {
        LogLevel.DEBUG: logging.DEBUG,
        LogLevel.INFO: logging.INFO,
        LogLevel.WARN: logging.WARNING,
        LogLevel.ERROR: logging.ERROR,
    }

    def forward(level: Any, message: str, file: str | None, line: int) -> bool:
        target.log(levels.get(level, logging.INFO), "%s", message)
        return True  # handled: MAVSDK prints nothing itself

    log_subscribe(forward)


def _name(value: Any) -> str:
    return str(getattr(value, "name", value))
