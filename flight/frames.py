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
are handed to ``pymap3d`` as if they were ellipsoidal heights. Over a field a few hundred metres
wide the geoid undulation is the same at the camera and at the drone, so it cancels in every
difference this module takes; the remaining error (the ellipsoid's curvature at a height
offset of tens of metres) is far below a millimetre.

A vehicle's own local NED frame (PX4's ``LOCAL_POSITION_NED``) has its origin where the vehicle
booted, so only *vectors* (velocities, displacements) are converted between camera frame and
NED here; positions go through geodetic coordinates.
"""

from __future__ import annotations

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


def _check_finite(what: str, values: tuple[float, ...]) -> None:
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"{what} {values!r} holds {v!r}, not a finite number")


@dataclass(frozen=True)
class CameraFrame:
    """The camera frame anchored on Earth by the camera's geodetic pose."""

    pose: GeodeticPose

    @property
    def enu_axes(self) -> FloatArray:
        """Rows: the camera frame's x, y, z axes written in ENU at the optical centre."""
        h = math.radians(self.pose.heading_deg)
        p = math.radians(self.pose.pitch_deg)
        sh, ch, sp, cp = math.sin(h), math.cos(h), math.sin(p), math.cos(p)
        return np.array(
            [
                [ch, -sh, 0.0],
                [sh * cp, ch * cp, sp],
                [-sh * sp, -ch * sp, cp],
            ]
        )

    # -- positions ---------------------------------------------------------------------------

    def from_geodetic(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> Vec3:
        """A geodetic position to the camera frame (metres)."""
        _check_finite("geodetic position", (lat_deg, lon_deg, alt_amsl_m))
        e, n, u = pymap3d.geodetic2enu(
            lat_deg, lon_deg, alt_amsl_m,
            self.pose.lat_deg, self.pose.lon_deg, self.pose.alt_amsl_m,
        )  # fmt: skip
        return _vec(self.enu_axes @ np.array([e, n, u], dtype=np.float64))

    def to_geodetic(self, position: Vec3) -> Geodetic:
        """A camera-frame position (metres) to (latitude, longitude, altitude AMSL)."""
        _check_finite("camera-frame position", tuple(position))
        e, n, u = self.enu_axes.T @ np.asarray(position, dtype=np.float64)
        lat, lon, alt = pymap3d.enu2geodetic(
            float(e), float(n), float(u),
            self.pose.lat_deg, self.pose.lon_deg, self.pose.alt_amsl_m,
        )  # fmt: skip
        return (float(lat), float(lon), float(alt))

    # -- vectors -----------------------------------------------------------------------------

    def vector_to_ned(self, v: Vec3) -> Vec3:
        """A camera-frame vector (a velocity in m/s, a displacement in m) to north-east-down.

        Exact near the camera: over a field the NED frames at the camera and at the drone are
        parallel to well under a milliradian.
        """
        _check_finite("camera-frame vector", tuple(v))
        e, n, u = self.enu_axes.T @ np.asarray(v, dtype=np.float64)
        return (float(n), float(e), float(-u))

    def vector_from_ned(self, north: float, east: float, down: float) -> Vec3:
        """A north-east-down vector to the camera frame."""
        _check_finite("NED vector", (north, east, down))
        return _vec(self.enu_axes @ np.array([east, north, -down], dtype=np.float64))

    def ground_below(self, position: Vec3, ground_alt_amsl_m: float) -> Geodetic:
        """The point on flat ground at ``ground_alt_amsl_m`` straight below a camera-frame
        position (where a vehicle must spawn to take off vertically into it)."""
        lat, lon, _ = self.to_geodetic(position)
        _check_finite("ground altitude", (ground_alt_amsl_m,))
        return (lat, lon, float(ground_alt_amsl_m))


def _vec(a: FloatArray) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))
