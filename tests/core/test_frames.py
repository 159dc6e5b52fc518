"""Geodetic <-> camera frame: known directions, round trips, and agreement with pymap3d's NED."""

from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.frames import CameraFrame
from flight.scenario import DEFAULT_GEODETIC, GeodeticPose

LAT, LON, ALT = 35.6833, 139.4833, 60.0


def at(north: float, east: float, up: float, pose: GeodeticPose) -> tuple[float, float, float]:
    """The geodetic point ``north``/``east``/``up`` metres from the camera's optical centre."""
    lat, lon, alt = pymap3d.ned2geodetic(
        north, east, -up, pose.lat_deg, pose.lon_deg, pose.alt_amsl_m
    )
    return float(lat), float(lon), float(alt)


def close(a: tuple[float, ...], b: tuple[float, ...], tol: float = 1e-6) -> bool:
    return bool(np.allclose(a, b, atol=tol, rtol=0))


def test_heading_0_optical_axis_is_north_and_x_is_east() -> None:
    frame = CameraFrame(GeodeticPose(LAT, LON, ALT, heading_deg=0.0))
    assert close(frame.from_geodetic(*at(10.0, 0.0, 0.0, frame.pose)), (0.0, 10.0, 0.0))
    assert close(frame.from_geodetic(*at(0.0, 4.0, 0.0, frame.pose)), (4.0, 0.0, 0.0))
    assert close(frame.from_geodetic(*at(0.0, 0.0, 3.0, frame.pose)), (0.0, 0.0, 3.0))


def test_heading_90_optical_axis_is_east_and_x_is_south() -> None:
    frame = CameraFrame(GeodeticPose(LAT, LON, ALT, heading_deg=90.0))
    assert close(frame.from_geodetic(*at(0.0, 10.0, 0.0, frame.pose)), (0.0, 10.0, 0.0))
    assert close(frame.from_geodetic(*at(-4.0, 0.0, 0.0, frame.pose)), (4.0, 0.0, 0.0))
    assert close(frame.vector_to_ned((0.0, 1.0, 0.0)), (0.0, 1.0, 0.0), 1e-12)
    assert close(frame.vector_to_ned((1.0, 0.0, 0.0)), (-1.0, 0.0, 0.0), 1e-12)


def test_pitch_up_tilts_the_optical_axis_up_and_the_image_up_backwards() -> None:
    frame = CameraFrame(GeodeticPose(LAT, LON, ALT, heading_deg=0.0, pitch_deg=30.0))
    s, c = math.sin(math.radians(30)), math.cos(math.radians(30))
    # A point on the tilted optical axis 10 m out.
    assert close(frame.from_geodetic(*at(10 * c, 0.0, 10 * s, frame.pose)), (0.0, 10.0, 0.0))
    # Image-up points up and back towards the camera's rear.
    assert close(frame.vector_to_ned((0.0, 0.0, 1.0)), (-s, 0.0, -c), 1e-12)


def test_the_users_example_destination_lies_where_expected_for_the_default_pose() -> None:
    frame = CameraFrame(DEFAULT_GEODETIC)
    lat, lon, alt = frame.to_geodetic((3.0, 5.0, 4.0))
    n, e, d = pymap3d.geodetic2ned(
        lat,
        lon,
        alt,
        DEFAULT_GEODETIC.lat_deg,
        DEFAULT_GEODETIC.lon_deg,
        DEFAULT_GEODETIC.alt_amsl_m,
    )
    assert close((float(n), float(e), float(d)), (5.0, 3.0, -4.0))
    assert alt == pytest.approx(DEFAULT_GEODETIC.alt_amsl_m + 4.0, abs=1e-5)


def test_axes_are_a_right_handed_orthonormal_basis() -> None:
    for heading in (0.0, 37.0, 90.0, 181.0, -45.0):
        for pitch in (-20.0, 0.0, 15.0):
            axes = CameraFrame(GeodeticPose(LAT, LON, ALT, heading, pitch)).enu_axes
            assert np.allclose(axes @ axes.T, np.eye(3), atol=1e-12)
            assert np.allclose(np.cross(axes[0], axes[1]), axes[2], atol=1e-12)


poses = st.builds(
    GeodeticPose,
    lat_deg=st.floats(-80, 80),
    lon_deg=st.floats(-179, 179),
    alt_amsl_m=st.floats(-100, 3000),
    heading_deg=st.floats(-360, 360),
    pitch_deg=st.floats(-60, 60),
)
points = st.tuples(st.floats(-200, 200), st.floats(-200, 200), st.floats(-50, 150))


@settings(max_examples=200, deadline=None)
@given(pose=poses, p=points)
def test_position_round_trip(pose: GeodeticPose, p: tuple[float, float, float]) -> None:
    frame = CameraFrame(pose)
    assert close(frame.from_geodetic(*frame.to_geodetic(p)), p, 1e-5)


@settings(max_examples=200, deadline=None)
@given(pose=poses, v=points)
def test_vector_round_trip(pose: GeodeticPose, v: tuple[float, float, float]) -> None:
    frame = CameraFrame(pose)
    assert close(frame.vector_from_ned(*frame.vector_to_ned(v)), v, 1e-9)


@settings(max_examples=100, deadline=None)
@given(pose=poses, p=points, v=st.tuples(*(st.floats(-5, 5),) * 3))
def test_ned_velocity_moves_the_geodetic_position_as_the_camera_frame_says(
    pose: GeodeticPose, p: tuple[float, float, float], v: tuple[float, float, float]
) -> None:
    # Flying the NED velocity for 1 s from p must land where p + v is in the camera frame.
    frame = CameraFrame(pose)
    lat, lon, alt = frame.to_geodetic(p)
    n, e, d = frame.vector_to_ned(v)
    lat2, lon2, alt2 = pymap3d.ned2geodetic(n, e, d, lat, lon, alt)
    moved = frame.from_geodetic(float(lat2), float(lon2), float(alt2))
    # The local verticals at p and at the camera differ by about |p| / R_earth.
    tol = 1e-3 + 5 * math.hypot(*p) / 6.37e6
    assert close(moved, tuple(a + b for a, b in zip(p, v, strict=True)), tol)


def test_ground_below_keeps_latitude_and_longitude() -> None:
    frame = CameraFrame(DEFAULT_GEODETIC)
    lat, lon, alt = frame.ground_below((3.0, 5.0, 4.0), DEFAULT_GEODETIC.alt_amsl_m - 1.0)
    assert alt == DEFAULT_GEODETIC.alt_amsl_m - 1.0
    x, y, z = frame.from_geodetic(lat, lon, alt)
    assert (x, y, z) == pytest.approx((3.0, 5.0, -1.0), abs=1e-5)


def test_non_finite_input_is_refused_with_the_value() -> None:
    frame = CameraFrame(DEFAULT_GEODETIC)
    with pytest.raises(ValueError, match="nan"):
        frame.from_geodetic(math.nan, LON, ALT)
    with pytest.raises(ValueError, match="inf"):
        frame.vector_to_ned((0.0, math.inf, 0.0))
