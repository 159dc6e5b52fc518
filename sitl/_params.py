"""The PX4 parameters the built-in simulator honours, with PX4's names, types and defaults."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ParamSpec:
    name: str
    is_int: bool
    default: float
    minimum: float
    maximum: float
    doc: str


# PX4 v1.16 defaults (multicopter). Only what the vehicle model reads is here; MAVSDK asks
# for MIS_TAKEOFF_ALT before every takeoff.
PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("MIS_TAKEOFF_ALT", False, 2.5, 0.0, 1000.0, "takeoff altitude above home, m"),
    ParamSpec("COM_OF_LOSS_T", False, 1.0, 0.0, 60.0, "offboard setpoint loss timeout, s"),
    ParamSpec("COM_DISARM_LAND", False, 2.0, -1.0, 20.0, "disarm this long after landing, s"),
    ParamSpec("COM_DISARM_PRFLT", False, 10.0, -1.0, 20.0, "disarm if no takeoff after arming, s"),
    ParamSpec("MPC_XY_VEL_MAX", False, 12.0, 0.0, 20.0, "horizontal speed limit, m/s"),
    ParamSpec("MPC_Z_VEL_MAX_UP", False, 3.0, 0.5, 8.0, "climb speed limit, m/s"),
    ParamSpec("MPC_Z_VEL_MAX_DN", False, 1.5, 0.5, 4.0, "descent speed limit, m/s"),
    ParamSpec("MPC_ACC_HOR", False, 3.0, 2.0, 15.0, "horizontal acceleration limit, m/s^2"),
    ParamSpec("MPC_ACC_UP_MAX", False, 4.0, 1.0, 15.0, "vertical acceleration limit, m/s^2"),
    ParamSpec("MPC_TKO_SPEED", False, 1.5, 1.0, 5.0, "takeoff climb speed, m/s"),
    ParamSpec("MPC_LAND_SPEED", False, 0.7, 0.6, 4.0, "landing descent speed, m/s"),
    ParamSpec("MPC_XY_CRUISE", False, 5.0, 3.0, 20.0, "auto-mode horizontal speed, m/s"),
    ParamSpec("COM_OBL_RC_ACT", True, 0.0, 0.0, 7.0, "offboard loss action (flown as Hold)"),
    ParamSpec("NAV_DLL_ACT", True, 0.0, 0.0, 6.0, "data link loss action (not simulated)"),
    ParamSpec("MAV_SYS_ID", True, 1.0, 1.0, 250.0, "MAVLink system id"),
    ParamSpec("SDLOG_MODE", True, -1.0, -1.0, 4.0, "logging (the simulator never logs)"),
)

_BY_NAME = {spec.name: spec for spec in PARAM_SPECS}


class ParamError(ValueError):
    """A parameter that does not exist or a value it may not take."""


class Params:
    """One vehicle's parameter table: ordered like PX4's (by index) and typed."""

    def __init__(self, overrides: dict[str, float] | None = None) -> None:
        self._values: dict[str, float] = {spec.name: spec.default for spec in PARAM_SPECS}
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __len__(self) -> int:
        return len(self._values)

    def names(self) -> list[str]:
        return list(self._values)

    def index_of(self, name: str) -> int:
        return self.names().index(name)

    def spec(self, name: str) -> ParamSpec:
        try:
            return _BY_NAME[name]
        except KeyError:
            raise ParamError(f"no parameter {name!r}") from None

    def set(self, name: str, value: float) -> float:
        """Set a parameter; ints are rounded. Returns the value now held."""
        spec = self.spec(name)
        if not math.isfinite(value):
            raise ParamError(f"{name} = {value!r} is not a finite number")
        if not spec.minimum <= value <= spec.maximum:
            raise ParamError(
                f"{name} = {value:g} is outside its range [{spec.minimum:g}, {spec.maximum:g}]"
            )
        held = float(round(value)) if spec.is_int else float(value)
        self._values[name] = held
        return held
