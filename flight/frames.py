"""Geodetic positions and NED vectors to and from the camera frame (pure: numbers in, numbers out).

The camera frame is the paper's: origin at the camera's optical centre, +y along the optical
axis, +x to the right in the image, +z up in the image (``flight.camera``). On Earth it is
fixed by the camera's :class:`~flight.scenario.GeodeticPose`: the optical axis points at
``heading_deg`` clockwise from true north and is pitched up by ``pitch_deg``; the image's x axis
stays horizontal (no roll). In the local east-north-up (ENU) frame at the optical centre::

    x = ( cos h,         -sin h,          0     )   right in the image, horizontal
    y = ( sin h cos p,    cos h cos p,    sin p )   the optical axis
    z = (-sin h sin p,   -cos h sin p,    cos p )   up in the image (x cross y)

so with heading 0 the optical axis is north and x is east; with heading 90 the optical axis is
east and x is south.

Altitudes are metres above mean sea level, as PX4 reports them (``absolute_altitude_m``), and
are taken (in pymap3d's WGS-84 formulas) as if they were ellipsoidal heights. Over a field a
few hundred metres wide the geoid undulation is the same at the camera and at the drone, so it
cancels in every difference this module takes; the remaining error (the ellipsoid's curvature
at a height offset of tens of metres) is far below a millimetre.

A vehicle's own local NED frame (PX4's ``LOCAL_POSITION_NED``) has its origin where the vehicle
booted, so only *vectors* (velocities, displacements) are converted between camera frame and
NED here; positions go through geodetic coordinates.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pymap3d

from flight._state import Vec3
from flight.scenario import GeodeticPose

FloatArray = npt.NDArray[np.float64]

__all__ = ["CameraFrame", "Geodetic"]

Geodetic = tuple[float, float, float]
"""(latitude deg, longitude deg, altitude m AMSL)."""


_WGS84 = pymap3d.Ellipsoid.from_name("wgs84")
_A2, _B_OVER_A_2 = _WGS84.semimajor_axis**2, (_WGS84.semiminor_axis / _WGS84.semimajor_axis) ** 2


def _geodetic2ecef(lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    """pymap3d's ``geodetic2ecef`` on WGS-84, its formula in plain floats: pymap3d builds the
    ellipsoid and goes through numpy for every scalar call, which cost the runner more per
    tick than the rest of its own-state reading."""
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    slat, clat, slon, clon = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
    n = _A2 / math.hypot(_WGS84.semimajor_axis * clat, _WGS84.semiminor_axis * slat)
    return (n + alt_m) * clat * clon, (n + alt_m) * clat * slon, (n * _B_OVER_A_2 + alt_m) * slat


def _check_finite(what: str, values: tuple[float, ...]) -> None:
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"{what} {values!r} holds {v!r}, not a finite number")


@dataclass(frozen=True)
class CameraFrame:
    """The camera frame anchored on Earth by the camera's geodetic pose.

    The runner converts a position and two vectors every control tick, so what depends on the
    pose alone (the axes, the optical centre in ECEF) is computed once, and the 3x3 products
    are done in plain floats (numpy costs more than the arithmetic on 3-vectors).
    """

    pose: GeodeticPose

    @property
    def enu_axes(self) -> FloatArray:
        """Rows: the camera frame's x, y, z axes written in ENU at the optical centre."""
        return np.array(self._axes)

    @functools.cached_property
    def _axes(self) -> tuple[Vec3, Vec3, Vec3]:
        h = math.radians(self.pose.heading_deg)
        p = math.radians(self.pose.pitch_deg)
        sh, ch, sp, cp = math.sin(h), math.cos(h), math.sin(p), math.cos(p)
        return ((ch, -sh, 0.0), (sh * cp, ch * cp, sp), (-sh * sp, -ch * sp, cp))

    @functools.cached_property
    def _origin(self) -> tuple[Vec3, tuple[float, float, float, float]]:
        """The optical centre in ECEF, and (sin, cos) of its latitude and longitude."""
        lat0, lon0 = math.radians(self.pose.lat_deg), math.radians(self.pose.lon_deg)
        origin = _geodetic2ecef(self.pose.lat_deg, self.pose.lon_deg, self.pose.alt_amsl_m)
        trig = (math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0))
        return origin, trig

    def _from_enu(self, e: float, n: float, u: float) -> Vec3:
        (a, b, c), (d, f, g), (h, i, j) = self._axes
        return (a * e + b * n + c * u, d * e + f * n + g * u, h * e + i * n + j * u)

    def _to_enu(self, v: Vec3) -> Vec3:
        (a, b, c), (d, f, g), (h, i, j) = self._axes
        x, y, z = float(v[0]), float(v[1]), float(v[2])
        return (a * x + d * y + h * z, b * x + f * y + i * z, c * x + g * y + j * z)

    # -- positions ---------------------------------------------------------------------------

    def from_geodetic(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> Vec3:
        """A geodetic position to the camera frame (metres).

        pymap3d's ``geodetic2enu`` as it computes it (the point and the optical centre in
        ECEF, the difference rotated into ENU at the optical centre), with the optical
        centre's part computed once."""
        _check_finite("geodetic position", (lat_deg, lon_deg, alt_amsl_m))
        x, y, z = _geodetic2ecef(lat_deg, lon_deg, alt_amsl_m)
        (x0, y0, z0), (slat, clat, slon, clon) = self._origin
        du, dv, dw = x - x0, y - y0, z - z0
        t = clon * du + slon * dv
        e = -slon * du + clon * dv
        u = clat * t + slat * dw
        n = -slat * t + clat * dw
        return self._from_enu(e, n, u)

    def to_geodetic(self, position: Vec3) -> Geodetic:
        """A camera-frame position (metres) to (latitude, longitude, altitude AMSL)."""
        _check_finite("camera-frame position", tuple(position))
        e, n, u = self._to_enu(position)
        lat, lon, alt = pymap3d.enu2geodetic(
            e, n, u, self.pose.lat_deg, self.pose.lon_deg, self.pose.alt_amsl_m,
        )  # fmt: skip
        return (float(lat), float(lon), float(alt))

    # -- vectors -----------------------------------------------------------------------------

    def vector_to_ned(self, v: Vec3) -> Vec3:
        """A camera-frame vector (a velocity in m/s, a displacement in m) to north-east-down.

        Exact near the camera: over a field the NED frames at the camera and at the drone are
        parallel to well under a milliradian.
        """
        _check_finite("camera-frame vector", tuple(v))
        e, n, u = self._to_enu(v)
        return (n, e, -u)

    def vector_from_ned(self, north: float, east: float, down: float) -> Vec3:
        """A north-east-down vector to the camera frame."""
        _check_finite("NED vector", (north, east, down))
        return self._from_enu(float(east), float(north), -float(down))

    def ground_below(self, position: Vec3, ground_alt_amsl_m: float) -> Geodetic:
        """The point on flat ground at ``ground_alt_amsl_m`` straight below a camera-frame
        position (where a vehicle must spawn to take off vertically into it)."""
        lat, lon, _ = self.to_geodetic(position)
        _check_finite("ground altitude", (ground_alt_amsl_m,))
        return (lat, lon, float(ground_alt_amsl_m))
