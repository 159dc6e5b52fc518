"""One MAVLink-over-UDP link of a simulated vehicle: what PX4's ``mavlink`` module does on a port.

Turns received datagrams into calls on the vehicle model and the model's state into the
telemetry MAVSDK reads. Like PX4 on UDP it sends to a configured remote port until it hears
from someone, then answers whoever spoke last.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, cast

from pymavlink.dialects.v20 import common as mavlink

from sitl._model import CommandResult, LandedState, VehicleModel
from sitl._modes import FlightMode, decode_custom_mode, encode_custom_mode, requested_mode
from sitl._params import ParamError

# MAV_SYS_STATUS_SENSOR bits PX4 reports for an SIH quadcopter.
_GYRO, _ACCEL, _MAG, _BARO, _GPS = 0x1, 0x2, 0x4, 0x8, 0x20
_AHRS, _MOTORS, _PREARM = 0x200000, 0x8000, 0x10000000
_POS_IGNORE, _VEL_IGNORE, _YAW_IGNORE = 0x7, 0x38, 0x400

# PX4 v1.16.0 release, FIRMWARE_VERSION_TYPE_OFFICIAL.
_PX4_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255
_CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)

# Default stream rates (Hz of simulated time), a lighter version of PX4's "onboard" profile.
DEFAULT_RATES_HZ: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 2.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 25.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 25.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_ALTITUDE: 5.0,
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
}


@dataclass
class LinkCounters:
    """What a link saw; malformed input is dropped and counted here, never raised."""

    received: int = 0
    sent: int = 0
    bad_data: int = 0
    not_for_us: int = 0
    unsupported_frame: int = 0
    commands: dict[int, int] = field(default_factory=dict)


@dataclass
class _Stream:
    interval_s: float
    next_due: float = 0.0


class MavlinkEndpoint(asyncio.DatagramProtocol):
    """PX4's MAVLink instance on one UDP port, for one simulated vehicle."""

    def __init__(
        self,
        model: VehicleModel,
        default_remote: tuple[str, int],
        *,
        time_us: Callable[[], int],
        name: str = "",
    ) -> None:
        self.model = model
        self.name = name
        self.remote = default_remote
        self.counters = LinkCounters()
        self._time_us = time_us
        self._mav = mavlink.MAVLink(None, srcSystem=model.sys_id, srcComponent=1)
        self._transport: asyncio.DatagramTransport | None = None
        self._streams = {m: _Stream(1.0 / hz) for m, hz in DEFAULT_RATES_HZ.items()}
        self._status_queue: list[tuple[int, str]] = []

    # -- asyncio -----------------------------------------------------------------------------

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = cast(asyncio.DatagramTransport, transport)

    def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while nobody listens yet: PX4 keeps sending, so do we.
        pass

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        # One parser per datagram: a UDP datagram holds whole messages, so a torn one is
        # dropped with its datagram instead of swallowing the next sender's message.
        rx = mavlink.MAVLink(None)
        rx.robust_parsing = True
        try:
            messages = rx.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some garbage even when robust
            self.counters.bad_data += 1
            return
        if rx.buf_len() > 0:
            self.counters.bad_data += 1  # a torn message at the end
        if any(msg.get_type() != "BAD_DATA" for msg in messages):
            # Like PX4 on UDP: answer whoever last sent us valid MAVLink.
            self.remote = (str(addr[0]), int(addr[1]))
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                self.counters.bad_data += 1
                continue
            self.counters.received += 1
            try:
                self._handle(msg)
            except Exception:
                # A message that decodes but makes no sense must not stop the vehicle.
                self.counters.bad_data += 1

    # -- output ------------------------------------------------------------------------------

    def send(self, msg: mavlink.MAVLink_message) -> None:
        if self._transport is None:
            return
        self._transport.sendto(msg.pack(self._mav), self.remote)
        self.counters.sent += 1

    def status_text(self, severity: int, text: str) -> None:
        self.send(self._mav.statustext_encode(severity, text.encode()[:50]))

    def tick(self, now: float) -> None:
        """Send whatever stream is due at simulated time ``now`` (at most one of each)."""
        for msg_id, stream in self._streams.items():
            if stream.interval_s <= 0 or now < stream.next_due:
                continue
            stream.next_due = max(stream.next_due + stream.interval_s, now)
            msg = self._build(msg_id)
            if msg is not None:
                self.send(msg)

    def _build(self, msg_id: int) -> mavlink.MAVLink_message | None:  # noqa: C901
        m = self.model
        mav = self._mav
        boot_ms = int(m.time * 1000) & 0xFFFFFFFF
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                mavlink.MAV_MODE_FLAG_AUTO_ENABLED
                | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            )
            if m.armed:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            state = mavlink.MAV_STATE_ACTIVE if m.armed else mavlink.MAV_STATE_STANDBY
            return mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR,
                mavlink.MAV_AUTOPILOT_PX4,
                base,
                encode_custom_mode(m.mode),
                state,
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            present = _GYRO | _ACCEL | _MAG | _BARO | _GPS | _AHRS | _MOTORS | _PREARM
            health = _GYRO | _ACCEL | _MAG | _BARO | _MOTORS
            if m.ready:
                health |= _GPS | _AHRS | _PREARM
            enabled = present & ~(_MOTORS if not m.armed else 0)
            return mav.sys_status_encode(
                present, enabled, health, 250, 16200, 500, 95, 0, 0, 0, 0, 0, 0
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return mav.extended_sys_state_encode(
                mavlink.MAV_VTOL_STATE_UNDEFINED, int(m.landed_state)
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            return self._home() if m.ready else None
        if msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            roll, pitch = self._tilt()
            return mav.attitude_encode(boot_ms, roll, pitch, _wrap(m.yaw_rad), 0.0, 0.0, 0.0)
        pos, vel = m.estimated_ned()
        if msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            if not m.ready:
                return None
            vn = math.nan if m.velocity_fault else vel.n
            return mav.local_position_ned_encode(boot_ms, pos.n, pos.e, pos.d, vn, vel.e, vel.d)
        geo = m.to_geodetic(pos)
        hdg = int(round(math.degrees(m.yaw_rad) % 360.0 * 100)) % 36000
        if msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            if not m.ready:
                return None
            return mav.global_position_int_encode(
                boot_ms,
                int(round(geo.lat_deg * 1e7)),
                int(round(geo.lon_deg * 1e7)),
                int(round(geo.alt_amsl_m * 1000)),
                int(round(-pos.d * 1000)),
                _i16(vel.n * 100),
                _i16(vel.e * 100),
                _i16(vel.d * 100),
                hdg,
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
            fix = 3 if m.ready else 1
            ground = math.hypot(vel.n, vel.e)
            cog = int(round(math.degrees(math.atan2(vel.e, vel.n)) % 360.0 * 100)) % 36000
            return mav.gps_raw_int_encode(
                self._time_us(),
                fix,
                int(round(geo.lat_deg * 1e7)) if m.ready else 0,
                int(round(geo.lon_deg * 1e7)) if m.ready else 0,
                int(round(geo.alt_amsl_m * 1000)) if m.ready else 0,
                70 if m.ready else 9999,
                100 if m.ready else 9999,
                int(round(ground * 100)) & 0xFFFF,
                cog,
                12 if m.ready else 0,
                int(round(geo.alt_amsl_m * 1000)),
                300,
                500,
                300,
                0,
                0,
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_ALTITUDE:
            if not m.ready:
                return None
            return mav.altitude_encode(
                self._time_us(),
                geo.alt_amsl_m,
                geo.alt_amsl_m,
                -pos.d,
                -pos.d,
                float("nan"),
                max(0.0, -pos.d),
            )
        if msg_id == mavlink.MAVLINK_MSG_ID_VFR_HUD:
            ground = math.hypot(vel.n, vel.e)
            throttle = 50 if m.in_air else 0
            return mav.vfr_hud_encode(ground, ground, hdg // 100, throttle, geo.alt_amsl_m, -vel.d)
        return None

    def _home(self) -> mavlink.MAVLink_message:
        s, local = self.model.home, self.model.home_ned
        return self._mav.home_position_encode(
            int(round(s.lat_deg * 1e7)),
            int(round(s.lon_deg * 1e7)),
            int(round(s.alt_amsl_m * 1000)),
            local.n,
            local.e,
            local.d,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self._time_us(),
        )

    def _tilt(self) -> tuple[float, float]:
        # A multicopter tilts into its acceleration: body-frame small-angle roll and pitch.
        a = self.model.acceleration
        c, s = math.cos(self.model.yaw_rad), math.sin(self.model.yaw_rad)
        forward = a.n * c + a.e * s
        right = -a.n * s + a.e * c
        return math.atan2(right, 9.80665), -math.atan2(forward, 9.80665)

    # -- input -------------------------------------------------------------------------------

    def _for_us(self, target_system: int, target_component: int) -> bool:
        ok = target_system in (0, self.model.sys_id) and target_component in (0, 1)
        if not ok:
            self.counters.not_for_us += 1
        return ok

    def _handle(self, msg: Any) -> None:  # noqa: C901 - one branch per MAVLink message kind the endpoint answers
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            if self._for_us(msg.target_system, msg.target_component):
                params = (
                    msg.param1,
                    msg.param2,
                    msg.param3,
                    msg.param4,
                    msg.param5,
                    msg.param6,
                    msg.param7,
                )
                self._command(msg, msg.command, params)
        elif kind == "COMMAND_INT":
            if self._for_us(msg.target_system, msg.target_component):
                params = (
                    msg.param1,
                    msg.param2,
                    msg.param3,
                    msg.param4,
                    float(msg.x),
                    float(msg.y),
                    msg.z,
                )
                self._command(msg, msg.command, params)
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            if self._for_us(msg.target_system, msg.target_component):
                self._setpoint(msg)
        elif kind == "SET_MODE":
            if msg.target_system in (0, self.model.sys_id):
                main, sub = decode_custom_mode(msg.custom_mode)
                mode = requested_mode(main, sub)
                if mode is not None:
                    self.model.set_mode(mode)
        elif kind == "PARAM_REQUEST_LIST":
            if self._for_us(msg.target_system, msg.target_component):
                for name in self.model.params.names():
                    self._send_param(name)
        elif kind == "PARAM_REQUEST_READ":
            if self._for_us(msg.target_system, msg.target_component):
                self._param_read(msg)
        elif kind == "PARAM_SET":
            if self._for_us(msg.target_system, msg.target_component):
                self._param_set(msg)
        elif kind == "PING":
            if msg.target_system == 0:
                self.send(
                    self._mav.ping_encode(
                        msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                    )
                )
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            now_ns = self._time_us() * 1000
            self.send(self._mav.timesync_encode(now_ns, msg.ts1))

    def _ack(self, msg: Any, command: int, result: int) -> None:
        self.send(
            self._mav.command_ack_encode(
                command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
            )
        )

    def _command(self, msg: Any, command: int, p: tuple[float, ...]) -> None:  # noqa: C901
        self.counters.commands[command] = self.counters.commands.get(command, 0) + 1
        m = self.model
        result: int = CommandResult.UNSUPPORTED
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - 21196.0) < 0.5
            if round(p[0]) == 1:
                result = m.arm(force=force)
            elif round(p[0]) == 0:
                result = m.disarm(force=force)
            else:
                result = CommandResult.DENIED
        elif command == mavlink.MAV_CMD_NAV_TAKEOFF:
            result = m.takeoff()
        elif command == mavlink.MAV_CMD_NAV_LAND:
            result = m.land()
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = m.set_mode(FlightMode.RETURN_TO_LAUNCH)
        elif command == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            result = m.set_mode(FlightMode.HOLD)
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            mode = requested_mode(int(p[1]), int(p[2]))
            if mode is None:
                # Manual-input modes cannot run: SITL has no RC (PX4 answers the same).
                m.on_status_text and m.on_status_text(2, "Switching to mode is not available")
                result = CommandResult.TEMPORARILY_REJECTED
            else:
                result = m.set_mode(mode)
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(int(p[0]), p[1])
        elif command == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            stream = self._streams.get(int(p[0]))
            interval = int(stream.interval_s * 1e6) if stream and stream.interval_s > 0 else -1
            self.send(self._mav.message_interval_encode(int(p[0]), interval))
            result = CommandResult.ACCEPTED
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            result = self._request_message(int(p[0]))
        elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result = self._request_message(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        self._ack(msg, command, int(result))

    def _set_interval(self, msg_id: int, interval_us: float) -> CommandResult:
        if msg_id not in DEFAULT_RATES_HZ:
            return CommandResult.UNSUPPORTED if msg_id != 0 else CommandResult.DENIED
        stream = self._streams[msg_id]
        if interval_us < 0:
            stream.interval_s = 0.0  # -1: stop the stream
        elif interval_us == 0:
            stream.interval_s = 1.0 / DEFAULT_RATES_HZ[msg_id]
        else:
            stream.interval_s = interval_us / 1e6
        stream.next_due = self.model.time
        return CommandResult.ACCEPTED

    def _request_message(self, msg_id: int) -> CommandResult:
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            uid = 0x5349544C00000000 + self.model.sys_id  # "SITL" + system id
            self.send(
                self._mav.autopilot_version_encode(
                    _CAPABILITIES,
                    _PX4_VERSION,
                    0,
                    0,
                    0,
                    [0] * 8,
                    [0] * 8,
                    [0] * 8,
                    0,
                    0,
                    uid,
                    [0] * 18,
                )
            )
            return CommandResult.ACCEPTED
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            if not self.model.ready:
                return CommandResult.FAILED
            self.send(self._home())
            return CommandResult.ACCEPTED
        if msg_id in DEFAULT_RATES_HZ:
            msg = self._build(msg_id)
            if msg is None:
                return CommandResult.FAILED
            self.send(msg)
            return CommandResult.ACCEPTED
        return CommandResult.UNSUPPORTED

    def _setpoint(self, msg: Any) -> None:
        mask = msg.type_mask
        m = self.model
        if msg.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED:
            rot = None
        elif msg.coordinate_frame == mavlink.MAV_FRAME_BODY_NED:
            rot = m.yaw_rad
        else:
            self.counters.unsupported_frame += 1
            return
        position = None if mask & _POS_IGNORE == _POS_IGNORE else (msg.x, msg.y, msg.z)
        velocity = None if mask & _VEL_IGNORE == _VEL_IGNORE else (msg.vx, msg.vy, msg.vz)
        if rot is not None:
            if position is not None:
                position = None  # body-frame positions are not flown (documented)
            if velocity is not None:
                c, s = math.cos(rot), math.sin(rot)
                velocity = (c * msg.vx - s * msg.vy, s * msg.vx + c * msg.vy, msg.vz)
        yaw = None if mask & _YAW_IGNORE else float(msg.yaw)
        if position is None and velocity is None:
            # Acceleration/force only: PX4 flies it; the simulator treats it as "stop here".
            velocity = (0.0, 0.0, 0.0)
        m.offer_setpoint(position, velocity, yaw)

    def _send_param(self, name: str) -> None:
        params = self.model.params
        spec = params.spec(name)
        value = params[name]
        if spec.is_int:
            # PX4 sends int32 parameters bytewise in the float field.
            wire = _int_bits_as_float(int(value))
            ptype = mavlink.MAV_PARAM_TYPE_INT32
        else:
            wire = value
            ptype = mavlink.MAV_PARAM_TYPE_REAL32
        self.send(
            self._mav.param_value_encode(
                name.encode(), wire, ptype, len(params), params.index_of(name)
            )
        )

    def _param_read(self, msg: Any) -> None:
        params = self.model.params
        name = _param_id(msg.param_id)
        if msg.param_index >= 0:
            names = params.names()
            if msg.param_index >= len(names):
                return
            name = names[msg.param_index]
        if name in params.names():
            self._send_param(name)

    def _param_set(self, msg: Any) -> None:
        params = self.model.params
        name = _param_id(msg.param_id)
        if name not in params.names():
            return  # PX4 ignores unknown names; the client times out
        spec = params.spec(name)
        value = float(_float_bits_as_int(msg.param_value)) if spec.is_int else msg.param_value
        try:
            params.set(name, value)
        except ParamError as exc:
            self.status_text(4, str(exc))
        self._send_param(name)


def _param_id(raw: Any) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


def _int_bits_as_float(value: int) -> float:
    import struct

    return float(struct.unpack("<f", struct.pack("<i", value))[0])


def _float_bits_as_int(value: float) -> int:
    import struct

    return int(struct.unpack("<i", struct.pack("<f", value))[0])


def _i16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def wall_time_us() -> int:
    return int(time.time() * 1e6)


__all__ = ["DEFAULT_RATES_HZ", "LandedState", "LinkCounters", "MavlinkEndpoint"]
