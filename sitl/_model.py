"""The vehicle model behind the built-in simulator: PX4's mode logic and a first-order multicopter.

Pure: numbers in, numbers out. The caller owns the clock (``step(dt)`` advances simulated time)
and the wire (``sitl/_endpoint.py`` turns MAVLink into calls here and the state into telemetry).

What it reproduces of PX4 v1.16, because the mission runner relies on it:

- not ready to arm for ``ready_delay_s`` after boot (no GNSS fix, no home): arming is refused;
- arm / disarm, auto-disarm ``COM_DISARM_PRFLT`` s after arming without a takeoff, and
  ``COM_DISARM_LAND`` s after touching down;
- Takeoff climbs to ``MIS_TAKEOFF_ALT`` above home at ``MPC_TKO_SPEED`` and then holds (Hold is
  PX4's AUTO.LOITER); Land descends at ``MPC_LAND_SPEED`` and disarms on the ground;
- Offboard is refused unless a setpoint stream faster than 2 Hz is arriving; in Offboard,
  no setpoint for ``COM_OF_LOSS_T`` s is a failsafe: the vehicle leaves Offboard into Hold;
- velocity and position setpoints are flown with PX4's speed and acceleration limits through a
  first-order response;
- a hovering vehicle wanders about +-0.25 m and its velocity estimate is noisy by about 0.3 m/s,
  as a PX4 SIH vehicle does (seeded; off for exact tests).
"""

from __future__ import annotations

import enum
import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field

from sitl._modes import FlightMode
from sitl._params import Params

GRAVITY = 9.80665
_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


class CommandResult(enum.IntEnum):
    """``MAV_RESULT``."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class LandedState(enum.IntEnum):
    """``MAV_LANDED_STATE``."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class Geodetic:
    """A point on the WGS-84 ellipsoid; altitude in metres above mean sea level."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -90.0 <= self.lat_deg <= 90.0):
            raise ValueError(f"latitude {self.lat_deg!r} is not in [-90, 90] degrees")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"longitude {self.lon_deg!r} is not in [-180, 180] degrees")
        if not (math.isfinite(self.alt_amsl_m) and -500.0 <= self.alt_amsl_m <= 9000.0):
            raise ValueError(f"altitude {self.alt_amsl_m!r} m AMSL is not in [-500, 9000] m")


@dataclass(frozen=True)
class NoiseSpec:
    """How far the simulated vehicle departs from the ideal one (PX4 SIH-like defaults)."""

    wander_m: float = 0.25
    """Peak horizontal wander of a hovering vehicle about its setpoint (vertical: half)."""
    velocity_std_m_s: float = 0.2
    """Standard deviation of the velocity estimate's error per horizontal axis (vertical: half)."""
    position_std_m: float = 0.05
    """Standard deviation of the position estimate's error per axis."""

    @classmethod
    def off(cls) -> NoiseSpec:
        return cls(0.0, 0.0, 0.0)


@dataclass
class Setpoint:
    """The latest offboard setpoint, in the vehicle's local NED frame."""

    position: tuple[float, float, float] | None
    velocity: tuple[float, float, float] | None
    yaw_rad: float | None
    received_at: float


@dataclass
class Vec:
    n: float = 0.0
    e: float = 0.0
    d: float = 0.0

    def tup(self) -> tuple[float, float, float]:
        return (self.n, self.e, self.d)


@dataclass
class _Wander:
    """Smooth, bounded, seeded wander: a sum of slow sinusoids per axis."""

    amplitudes: list[tuple[float, float, float]] = field(default_factory=list)
    freqs: list[tuple[float, float, float]] = field(default_factory=list)
    phases: list[tuple[float, float, float]] = field(default_factory=list)

    @classmethod
    def make(cls, rng: random.Random, peak_m: float) -> _Wander:
        wander = cls()
        weights = (0.45, 0.33, 0.22)  # sums to 1: the peak never exceeds peak_m
        for w in weights:
            a = peak_m * w / math.sqrt(2.0)  # per axis, so the horizontal norm stays <= peak
            wander.amplitudes.append((a, a, a * 0.7))
            wander.freqs.append(tuple(rng.uniform(0.03, 0.25) for _ in range(3)))  # type: ignore[arg-type]
            wander.phases.append(tuple(rng.uniform(0.0, 2 * math.pi) for _ in range(3)))  # type: ignore[arg-type]
        return wander

    def at(self, t: float) -> tuple[Vec, Vec]:
        pos, vel = Vec(), Vec()
        for amp, freq, phase in zip(self.amplitudes, self.freqs, self.phases, strict=True):
            for axis in range(3):
                w = 2 * math.pi * freq[axis]
                p = amp[axis] * math.sin(w * t + phase[axis])
                v = amp[axis] * w * math.cos(w * t + phase[axis])
                name = "ned"[axis]
                setattr(pos, name, getattr(pos, name) + p)
                setattr(vel, name, getattr(vel, name) + v)
        return pos, vel


class VehicleModel:
    """One simulated PX4 multicopter. All times are simulated seconds since its boot."""

    def __init__(
        self,
        sys_id: int,
        spawn: Geodetic,
        *,
        params: dict[str, float] | None = None,
        noise: NoiseSpec | None = None,
        seed: int = 0,
        ready_delay_s: float = 5.0,
        velocity_tau_s: float = 0.3,
    ) -> None:
        if not 1 <= sys_id <= 250:
            raise ValueError(f"MAVLink system id {sys_id} is not in [1, 250]")
        if not (math.isfinite(ready_delay_s) and ready_delay_s >= 0.0):
            raise ValueError(f"ready_delay_s {ready_delay_s!r} must be a finite number >= 0")
        self.sys_id = sys_id
        self.spawn = spawn
        self.home = spawn
        """Home: the spawn point until the vehicle arms, then where it armed (as PX4)."""
        self.home_ned = Vec()
        self.params = Params({**(params or {}), "MAV_SYS_ID": float(sys_id)})
        self.noise = noise if noise is not None else NoiseSpec()
        self.ready_delay_s = ready_delay_s
        self.velocity_tau_s = velocity_tau_s
        self._rng = random.Random(seed * 7919 + sys_id)
        phi = math.radians(spawn.lat_deg)
        w = math.sqrt(1.0 - _WGS84_E2 * math.sin(phi) ** 2)
        self._r_north = _WGS84_A * (1.0 - _WGS84_E2) / w**3 + spawn.alt_amsl_m
        self._r_east = max((_WGS84_A / w + spawn.alt_amsl_m) * math.cos(phi), 1e-3)
        self._cache_at = -1.0
        self._cache: tuple[Vec, Vec, Vec, Vec] | None = None
        self._wander = _Wander.make(self._rng, self.noise.wander_m)
        self.time = 0.0

        self.mode = FlightMode.HOLD
        self.armed = False
        self.landed_state = LandedState.ON_GROUND
        self.yaw_rad = 0.0

        # The ideal vehicle (what the controller flies) and its estimate errors.
        self._pos = Vec()
        self._vel = Vec()
        self._acc = Vec()
        self._vel_err = Vec()
        self._pos_err = Vec()
        self._wander_gain = 0.0  # 0 on the ground, 1 in the air: a landed vehicle does not wander

        self._hold_point = Vec()
        self._takeoff_target_d = 0.0
        self._armed_at: float | None = None
        self._landed_at: float | None = None
        self._rtl_phase = 0
        self.setpoint: Setpoint | None = None
        self._previous_setpoint_at: float | None = None
        self.setpoint_drop = False
        """Fault injection: setpoints are lost on the way in (a link fault), as if never sent."""
        self.setpoints_received = 0
        self.setpoints_rejected = 0
        self.on_status_text: Callable[[int, str], None] | None = None
        """Called with (MAV_SEVERITY, text) where PX4 would send a STATUSTEXT."""

    # -- what the vehicle knows --------------------------------------------------------------

    @property
    def ready(self) -> bool:
        """GNSS fix, position estimate and home all valid: PX4 is ready to arm."""
        return self.time >= self.ready_delay_s

    @property
    def in_air(self) -> bool:
        return self.landed_state != LandedState.ON_GROUND

    def _snapshot(self) -> tuple[Vec, Vec, Vec, Vec]:
        # Telemetry asks many times per step; compute once per simulated instant.
        if self._cache is None or self._cache_at != self.time:
            pos, vel = self._true_ned()
            est = (
                Vec(pos.n + self._pos_err.n, pos.e + self._pos_err.e, pos.d + self._pos_err.d),
                Vec(vel.n + self._vel_err.n, vel.e + self._vel_err.e, vel.d + self._vel_err.d),
            )
            self._cache = (pos, vel, *est)
            self._cache_at = self.time
        return self._cache

    def true_ned(self) -> tuple[Vec, Vec]:
        """Ground truth position and velocity in the local NED frame (origin: spawn point)."""
        pos, vel, _, _ = self._snapshot()
        return Vec(pos.n, pos.e, pos.d), Vec(vel.n, vel.e, vel.d)

    def _true_ned(self) -> tuple[Vec, Vec]:
        wp, wv = self._wander.at(self.time)
        g = self._wander_gain
        pos = Vec(self._pos.n + g * wp.n, self._pos.e + g * wp.e, self._pos.d + g * wp.d)
        pos.d = min(pos.d, 0.0)
        vel = Vec(self._vel.n + g * wv.n, self._vel.e + g * wv.e, self._vel.d + g * wv.d)
        return pos, vel

    def estimated_ned(self) -> tuple[Vec, Vec]:
        """What the vehicle reports: ground truth plus estimate error."""
        _, _, pos, vel = self._snapshot()
        return Vec(pos.n, pos.e, pos.d), Vec(vel.n, vel.e, vel.d)

    def to_geodetic(self, ned: Vec) -> Geodetic:
        """A point of the local NED frame on the globe.

        Linearised about the spawn point with WGS-84's radii of curvature there: over the few
        hundred metres a vehicle flies it matches ``pymap3d.ned2geodetic`` to a few millimetres
        at a small fraction of the cost (64 vehicles send ~4000 positions a second).
        """
        s = self.spawn
        return Geodetic(
            s.lat_deg + math.degrees(ned.n / self._r_north),
            s.lon_deg + math.degrees(ned.e / self._r_east),
            s.alt_amsl_m - ned.d,
        )

    @property
    def acceleration(self) -> Vec:
        return self._acc

    # -- commands ----------------------------------------------------------------------------

    def _say(self, severity: int, text: str) -> None:
        if self.on_status_text is not None:
            self.on_status_text(severity, text)

    def arm(self, force: bool = False) -> CommandResult:
        if self.armed:
            return CommandResult.ACCEPTED
        if not force:
            if not self.ready:
                self._say(2, "Arming denied: Resolve system health failures first")
                return CommandResult.TEMPORARILY_REJECTED
            if self.mode == FlightMode.OFFBOARD and not self._offboard_stream_ok():
                self._say(2, "Arming denied: offboard mode without setpoints")
                return CommandResult.TEMPORARILY_REJECTED
        self.armed = True
        self._armed_at = self.time
        if not self.in_air:
            # PX4 sets home where the vehicle arms on the ground.
            pos, _ = self.estimated_ned()
            self.home_ned = Vec(pos.n, pos.e, 0.0)
            self.home = self.to_geodetic(self.home_ned)
        self._landed_at = None
        self._hold_point = Vec(self._pos.n, self._pos.e, self._pos.d)
        self._say(6, "Armed by external command")
        return CommandResult.ACCEPTED

    def disarm(self, force: bool = False) -> CommandResult:
        if not self.armed:
            return CommandResult.ACCEPTED
        if self.in_air and not force:
            self._say(2, "Disarming denied: not landed")
            return CommandResult.TEMPORARILY_REJECTED
        self._disarm()
        return CommandResult.ACCEPTED

    def _disarm(self) -> None:
        self.armed = False
        self._armed_at = None
        self._say(6, "Disarmed by external command" if not self._landed_at else "Disarmed")

    def takeoff(self) -> CommandResult:
        if not self.ready:
            self._say(2, "Takeoff denied: no valid position estimate")
            return CommandResult.TEMPORARILY_REJECTED
        height = self.params["MIS_TAKEOFF_ALT"]
        self._hold_point = Vec(self._pos.n, self._pos.e, self._pos.d)
        self._takeoff_target_d = min(self._pos.d, -height) if self.in_air else -height
        self.mode = FlightMode.TAKEOFF
        return CommandResult.ACCEPTED

    def land(self) -> CommandResult:
        if not self.ready:
            return CommandResult.TEMPORARILY_REJECTED
        self._hold_point = Vec(self._pos.n, self._pos.e, self._pos.d)
        self.mode = FlightMode.LAND
        return CommandResult.ACCEPTED

    def set_mode(self, mode: FlightMode) -> CommandResult:
        """``MAV_CMD_DO_SET_MODE``; PX4 answers TEMPORARILY_REJECTED where the mode cannot run."""
        if mode == self.mode:
            return CommandResult.ACCEPTED
        if not self.ready:
            self._say(2, f"Switching to {mode.value} is currently not available")
            return CommandResult.TEMPORARILY_REJECTED
        if mode == FlightMode.OFFBOARD and not self._offboard_stream_ok():
            self._say(2, "Switching to Offboard is currently not available")
            return CommandResult.TEMPORARILY_REJECTED
        if mode == FlightMode.TAKEOFF:
            return self.takeoff()
        if mode == FlightMode.LAND:
            return self.land()
        if mode == FlightMode.HOLD:
            self._enter_hold()
            return CommandResult.ACCEPTED
        if mode == FlightMode.RETURN_TO_LAUNCH:
            self._rtl_phase = 0
        self.mode = mode
        return CommandResult.ACCEPTED

    def _enter_hold(self) -> None:
        # PX4 brakes and loiters where it stopped; holding the current point is close enough.
        self._hold_point = Vec(self._pos.n, self._pos.e, self._pos.d)
        self.mode = FlightMode.HOLD

    # -- setpoints ---------------------------------------------------------------------------

    def offer_setpoint(
        self,
        position: tuple[float, float, float] | None,
        velocity: tuple[float, float, float] | None,
        yaw_rad: float | None,
    ) -> bool:
        """A SET_POSITION_TARGET_LOCAL_NED that reached the vehicle. False if refused."""
        if self.setpoint_drop:
            return False
        values = [*(position or ()), *(velocity or ())]
        if (position is None and velocity is None) or not all(math.isfinite(v) for v in values):
            self.setpoints_rejected += 1
            return False
        if yaw_rad is not None and not math.isfinite(yaw_rad):
            yaw_rad = None
        self._previous_setpoint_at = self.setpoint.received_at if self.setpoint else None
        self.setpoint = Setpoint(position, velocity, yaw_rad, self.time)
        self.setpoints_received += 1
        return True

    def _offboard_stream_ok(self) -> bool:
        """A setpoint stream faster than 2 Hz: the last two arrived within 0.5 s of each other
        and the last is less than 0.5 s old."""
        sp = self.setpoint
        if sp is None or self._previous_setpoint_at is None:
            return False
        return (self.time - sp.received_at) < 0.5 and (
            sp.received_at - self._previous_setpoint_at
        ) < 0.5

    # -- time --------------------------------------------------------------------------------

    def step(self, dt: float) -> None:
        """Advance simulated time by ``dt`` seconds."""
        if dt <= 0.0:
            return
        # Sub-step so that large speed factors still integrate smoothly.
        n = max(1, math.ceil(dt / 0.02))
        for _ in range(n):
            self._step(dt / n)

    def _step(self, dt: float) -> None:
        self.time += dt
        self._check_failsafes()
        v_sp = self._velocity_setpoint(dt)
        self._integrate(v_sp, dt)
        self._update_landed(dt)
        self._update_noise(dt)

    def _check_failsafes(self) -> None:
        if self.mode == FlightMode.OFFBOARD:
            sp = self.setpoint
            loss_t = self.params["COM_OF_LOSS_T"]
            if sp is None or self.time - sp.received_at > loss_t:
                self._enter_hold()
                self._say(2, "Failsafe: no offboard signal, switching to Hold")
        if (
            self.armed
            and self._armed_at is not None
            and not self.in_air
            and self.params["COM_DISARM_PRFLT"] > 0
            and self.time - self._armed_at > self.params["COM_DISARM_PRFLT"]
            and self._landed_at is None
        ):
            self._say(4, "Disarmed: no takeoff after arming")
            self._disarm()

    def _velocity_setpoint(self, dt: float) -> Vec:
        if not self.armed:
            return Vec()
        p = self._params_cache()
        if self.mode == FlightMode.OFFBOARD and self.setpoint is not None:
            sp = self.setpoint
            if sp.yaw_rad is not None:
                self.yaw_rad = sp.yaw_rad
            ff = Vec(*sp.velocity) if sp.velocity is not None else Vec()
            if sp.position is not None:
                return self._position_control(Vec(*sp.position), ff, p)
            return ff
        if self.mode == FlightMode.TAKEOFF:
            target = Vec(self._hold_point.n, self._hold_point.e, self._takeoff_target_d)
            v = self._position_control(target, Vec(), p)
            v.d = max(v.d, -p["tko"])
            if abs(self._pos.d - self._takeoff_target_d) < 0.1 and abs(self._vel.d) < 0.2:
                self._hold_point = target
                self.mode = FlightMode.HOLD
            return v
        if self.mode == FlightMode.LAND:
            v = self._position_control(
                Vec(self._hold_point.n, self._hold_point.e, self._pos.d), Vec(), p
            )
            v.d = p["land"]
            return v
        if self.mode == FlightMode.RETURN_TO_LAUNCH:
            return self._rtl(p)
        # HOLD
        if not self.in_air:
            return Vec()
        return self._position_control(self._hold_point, Vec(), p)

    def _rtl(self, p: dict[str, float]) -> Vec:
        if self._rtl_phase == 0:
            target = Vec(0.0, 0.0, self._pos.d)
            if math.hypot(self._pos.n, self._pos.e) < 0.5:
                self._rtl_phase = 1
                self._hold_point = Vec(0.0, 0.0, self._pos.d)
            v = self._position_control(target, Vec(), p)
            h = math.hypot(v.n, v.e)
            if h > p["cruise"]:
                v.n, v.e = v.n * p["cruise"] / h, v.e * p["cruise"] / h
            return v
        v = self._position_control(Vec(0.0, 0.0, self._pos.d), Vec(), p)
        v.d = p["land"]
        return v

    def _params_cache(self) -> dict[str, float]:
        pr = self.params
        return {
            "xy": pr["MPC_XY_VEL_MAX"],
            "up": pr["MPC_Z_VEL_MAX_UP"],
            "dn": pr["MPC_Z_VEL_MAX_DN"],
            "acc_h": pr["MPC_ACC_HOR"],
            "acc_v": pr["MPC_ACC_UP_MAX"],
            "tko": pr["MPC_TKO_SPEED"],
            "land": pr["MPC_LAND_SPEED"],
            "cruise": pr["MPC_XY_CRUISE"],
        }

    def _position_control(self, target: Vec, ff: Vec, p: dict[str, float]) -> Vec:
        """P controller with a braking limit so the accel-limited vehicle stops on the point."""
        en, ee, ed = target.n - self._pos.n, target.e - self._pos.e, target.d - self._pos.d
        v = Vec(ff.n + 0.95 * en, ff.e + 0.95 * ee, ff.d + 1.0 * ed)
        dist_h = math.hypot(en, ee)
        brake_h = math.sqrt(2.0 * p["acc_h"] * 0.7 * dist_h)
        h = math.hypot(v.n, v.e)
        if h > brake_h and h > 0:
            v.n, v.e = v.n * brake_h / h, v.e * brake_h / h
        brake_v = math.sqrt(2.0 * p["acc_v"] * 0.7 * abs(ed))
        if abs(v.d) > brake_v:
            v.d = math.copysign(brake_v, v.d)
        return v

    def _integrate(self, v_sp: Vec, dt: float) -> None:
        p = self._params_cache()
        if not self.armed:
            if self.in_air:
                # Motors off in the air (kill): it falls.
                self._acc = Vec(0.0, 0.0, GRAVITY)
                self._vel.d += GRAVITY * dt
                self._pos.d += self._vel.d * dt
            else:
                self._acc = Vec()
                self._vel = Vec()
            self._clamp_ground()
            return
        h = math.hypot(v_sp.n, v_sp.e)
        if h > p["xy"]:
            v_sp.n, v_sp.e = v_sp.n * p["xy"] / h, v_sp.e * p["xy"] / h
        v_sp.d = min(max(v_sp.d, -p["up"]), p["dn"])
        if not self.in_air and v_sp.d >= 0.0:
            # On the ground and not asked to climb: PX4 keeps the vehicle sitting there.
            self._acc = Vec()
            self._vel = Vec()
            return
        alpha = 1.0 - math.exp(-dt / self.velocity_tau_s)
        dvn, dve, dvd = (
            (v_sp.n - self._vel.n) * alpha,
            (v_sp.e - self._vel.e) * alpha,
            (v_sp.d - self._vel.d) * alpha,
        )
        dh = math.hypot(dvn, dve)
        max_dh = p["acc_h"] * dt
        if dh > max_dh:
            dvn, dve = dvn * max_dh / dh, dve * max_dh / dh
        max_dv = p["acc_v"] * dt
        dvd = min(max(dvd, -max_dv), max_dv)
        self._acc = Vec(dvn / dt, dve / dt, dvd / dt)
        self._vel.n += dvn
        self._vel.e += dve
        self._vel.d += dvd
        self._pos.n += self._vel.n * dt
        self._pos.e += self._vel.e * dt
        self._pos.d += self._vel.d * dt
        self._clamp_ground()

    def _clamp_ground(self) -> None:
        if self._pos.d >= 0.0:
            self._pos.d = 0.0
            if self._vel.d > 0.0:
                self._vel.d = 0.0
            self._vel.n *= 0.5
            self._vel.e *= 0.5

    def _update_landed(self, dt: float) -> None:
        height = -self._pos.d
        if self.landed_state == LandedState.ON_GROUND:
            if self.armed and height > 0.05:
                self.landed_state = LandedState.TAKEOFF
                self._landed_at = None
                self._say(6, "Takeoff detected")
        elif height <= 0.01 and self._vel.d >= -0.01:
            self.landed_state = LandedState.ON_GROUND
            self._vel = Vec()
            self._landed_at = self.time
            if self.mode in (FlightMode.LAND, FlightMode.RETURN_TO_LAUNCH):
                self._say(6, "Landing detected")
        elif self.mode in (FlightMode.LAND,) or (
            self.mode == FlightMode.RETURN_TO_LAUNCH and self._rtl_phase == 1
        ):
            self.landed_state = LandedState.LANDING
        elif self.mode == FlightMode.TAKEOFF:
            self.landed_state = LandedState.TAKEOFF
        else:
            self.landed_state = LandedState.IN_AIR
        target = 1.0 if self.landed_state != LandedState.ON_GROUND else 0.0
        # Ease the wander in and out so the ground truth stays continuous.
        self._wander_gain += (target - self._wander_gain) * min(1.0, dt / 1.0)
        if (
            self.armed
            and self._landed_at is not None
            and self.landed_state == LandedState.ON_GROUND
            and self.params["COM_DISARM_LAND"] >= 0
            and self.time - self._landed_at >= self.params["COM_DISARM_LAND"]
        ):
            # PX4 stays in the mode it landed in (Land) after the automatic disarm.
            self._disarm()

    def _update_noise(self, dt: float) -> None:
        # First-order (AR(1)) errors: correlated over ~0.2 s like an EKF's output, not white.
        a = math.exp(-dt / 0.2)
        b = math.sqrt(1.0 - a * a)
        s_v, s_p = self.noise.velocity_std_m_s, self.noise.position_std_m
        g = self._rng.gauss
        self._vel_err = Vec(
            a * self._vel_err.n + b * s_v * g(0.0, 1.0),
            a * self._vel_err.e + b * s_v * g(0.0, 1.0),
            a * self._vel_err.d + b * 0.5 * s_v * g(0.0, 1.0),
        )
        self._pos_err = Vec(
            a * self._pos_err.n + b * s_p * g(0.0, 1.0),
            a * self._pos_err.e + b * s_p * g(0.0, 1.0),
            a * self._pos_err.d + b * s_p * g(0.0, 1.0),
        )
