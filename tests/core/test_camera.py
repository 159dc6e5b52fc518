"""The camera model: frame, projection, detectable range, "is it detectable, and if not, why"."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.camera import (
    Camera,
    CameraModelError,
    CameraPose,
    DetectableRange,
    Intrinsics,
    image_radius,
)

D_R = 0.12  # the paper's drone radius (Mavic 2 Pro with panels)
SIM = Camera.simulation()
POC = Camera.poc()

finite = st.floats(allow_nan=False, allow_infinity=False)


# -- frame conventions -------------------------------------------------------------------------


def test_optical_axis_projects_to_the_image_centre() -> None:
    centres, _ = SIM.project([[0.0, 7.0, 0.0]], D_R)
    assert centres[0] == pytest.approx([960.0, 540.0])


def test_plus_x_is_right_and_plus_z_is_up_in_the_image() -> None:
    (c_right, c_up), _ = SIM.project([[1.0, 7.0, 0.0], [0.0, 7.0, 1.0]], D_R)
    assert c_right[0] > 960.0 and c_right[1] == pytest.approx(540.0)
    assert c_up[1] < 540.0 and c_up[0] == pytest.approx(960.0)  # rows grow downwards


@given(x=st.floats(-10, 10), y=st.floats(0.5, 50), z=st.floats(-10, 10), k=st.floats(0.1, 10))
def test_projection_is_central_through_the_optical_centre(
    x: float, y: float, z: float, k: float
) -> None:
    """Every point on a ray through the origin lands on the same pixel (eq. 6)."""
    a = SIM.normalised([x, y, z])
    b = SIM.normalised([k * x, k * y, k * z])
    assert a == pytest.approx([x / y, z / y])
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_pixels_use_the_focal_length_and_principal_point() -> None:
    intr = Intrinsics(
        width_px=1000, height_px=800, fx_px=500.0, fy_px=400.0, cx_px=450.0, cy_px=420.0
    )
    cam = Camera(intrinsics=intr)
    px = cam.to_pixels([0.2, 0.1])
    assert px == pytest.approx([450.0 + 500.0 * 0.2, 420.0 - 400.0 * 0.1])
    assert intr.u_bounds == pytest.approx((-450.0 / 500.0, 550.0 / 500.0))
    assert intr.v_bounds == pytest.approx((-380.0 / 400.0, 420.0 / 400.0))


def test_field_of_view_and_focal_length_agree() -> None:
    intr = Intrinsics.from_fov(1920, 1080, 70.0)
    assert intr.fx_px == pytest.approx(960.0 / math.tan(math.radians(35.0)))
    assert intr.hfov_deg == pytest.approx(70.0)
    assert intr.vfov_deg == pytest.approx(2 * math.degrees(math.atan(540.0 / intr.fx_px)))


def test_resizing_to_the_detector_input_scales_the_focal_length() -> None:
    small = POC.intrinsics.scaled(640, 360)  # the PoC resizes 1920x1080 frames to 640x360
    assert small.fx_px == pytest.approx(POC.intrinsics.fx_px / 3)
    assert small.hfov_deg == pytest.approx(POC.intrinsics.hfov_deg)


def test_height_above_ground_of_a_level_and_of_a_pitched_camera() -> None:
    assert SIM.height_above_ground([2.0, 8.0, 3.0]) == pytest.approx(4.0)  # z + 1 m camera
    pitched = Camera(pose=CameraPose(height_m=1.5, pitch_deg=30.0))
    want = 1.5 + 8.0 * math.sin(math.radians(30)) + 3.0 * math.cos(math.radians(30))
    assert pitched.height_above_ground([2.0, 8.0, 3.0]) == pytest.approx(want)


# -- image radius: the paper's disk and the bounding silhouette --------------------------------


@given(y=st.floats(0.5, 80), x=st.floats(-5, 5), z=st.floats(-5, 5))
def test_paper_disk_radius_is_d_r_over_y_in_pixels(x: float, y: float, z: float) -> None:
    _, radius = SIM.project([[x, y, z]], D_R, model="paper")
    assert radius[0] == pytest.approx(SIM.intrinsics.fx_px * D_R / y, rel=1e-12)


def test_bounding_radius_on_the_axis_is_the_exact_sphere_image() -> None:
    for dist in (0.5, 2.0, 10.0, 80.0):
        rho = float(image_radius(np.array([0.0, dist, 0.0]), D_R, "bounding"))
        assert rho == pytest.approx(math.tan(math.asin(D_R / dist)), rel=1e-12)


def _silhouette(c: np.ndarray, radius: float, n: int = 720) -> np.ndarray:
    """Normalised image points of the exact outline of a sphere (tangent rays from the origin)."""
    dist = float(np.linalg.norm(c))
    axis = c / dist
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    alpha = math.asin(radius / dist)
    phi = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    rays = math.cos(alpha) * axis[None, :] + math.sin(alpha) * (
        np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
    )
    return np.asarray(rays[:, [0, 2]] / rays[:, 1:2])


@settings(max_examples=60, deadline=None)
@given(
    u=st.floats(-1.2, 1.2), v=st.floats(-0.8, 0.8), y=st.floats(1.0, 40.0), d_r=st.floats(0.05, 0.5)
)
def test_bounding_disk_is_the_smallest_centred_disk_holding_the_exact_silhouette(
    u: float, v: float, y: float, d_r: float
) -> None:
    c = np.array([u * y, y, v * y])
    outline = _silhouette(c, d_r)
    far = float(np.max(np.linalg.norm(outline - np.array([u, v]), axis=1)))
    rho_b = float(image_radius(c, d_r, "bounding"))
    rho_p = float(image_radius(c, d_r, "paper"))
    assert far <= rho_b * (1 + 1e-9)  # contains it
    assert far >= rho_b * (1 - 1e-4)  # and no smaller disk would (sampled outline)
    assert rho_b >= rho_p


def test_the_stated_bound_of_the_bounding_disk_over_the_paper_disk() -> None:
    """1 / cos(theta + alpha): about 1.22 at 35 degrees off the axis and 2 at 60 degrees."""
    for deg, factor in ((0.0, 1.0), (35.0, 1.22), (60.0, 2.0)):
        th = math.radians(deg)
        p = 20.0 * np.array([math.sin(th), math.cos(th), 0.0])
        ratio = float(image_radius(p, D_R, "bounding") / image_radius(p, D_R, "paper"))
        alpha = math.asin(D_R / 20.0)
        assert ratio == pytest.approx(1 / math.cos(th + alpha), rel=1e-9)
        assert ratio == pytest.approx(factor, abs=0.025)


def test_the_paper_disk_misses_part_of_an_off_axis_sphere() -> None:
    c = np.array([12.0, 10.0, 0.0])  # 50 degrees off the axis
    far = float(np.max(np.linalg.norm(_silhouette(c, D_R) - c[[0, 2]] / c[1], axis=1)))
    assert far > 1.5 * float(image_radius(c, D_R, "paper"))


def test_unknown_silhouette_model_is_refused_with_the_allowed_ones() -> None:
    with pytest.raises(CameraModelError, match="'ellipse'.*|.*paper.*bounding"):
        image_radius(np.array([0.0, 5.0, 0.0]), D_R, "ellipse")  # type: ignore[arg-type]


# -- detectable range: three forms -------------------------------------------------------------


def test_explicit_range_and_the_poc_preset() -> None:
    rng = DetectableRange.explicit(10.0, 80.0)
    assert (rng.r_min_m, rng.r_max_m) == (10.0, 80.0)
    assert POC.detectable.r_min_m == 10.0 and POC.detectable.r_max_m == 80.0
    assert POC.intrinsics.width_px == 1920 and POC.intrinsics.height_px == 1080
    assert POC.intrinsics.hfov_deg == pytest.approx(70.0)
    assert POC.pose.height_m == 1.0
    assert POC.check((0.0, 20.0, 1.0), D_R)  # the PoC's two drones at 20 m
    assert not POC.check((0.0, 9.0, 1.0), D_R)
    assert not POC.check((0.0, 81.0, 1.0), D_R)


@pytest.mark.parametrize(
    ("f", "m", "half"), [(0.025, 1.0, 0.02), (0.05, 2.0, 0.01), (0.2, 0.5, 0.1)]
)
def test_lens_form_follows_the_papers_formulas(f: float, m: float, half: float) -> None:
    rng = DetectableRange.lens(f, m, half)
    r = (m + 1) / m * f  # eq. 3
    b = m * r  # M = b / r
    big_l = (m + 1) ** 2 / m * f  # eq. 5
    assert 1 / r + 1 / b == pytest.approx(1 / f)  # eq. 2: the thin lens
    assert big_l == pytest.approx(r + b)
    assert rng.r_min_m == pytest.approx(big_l - b - half)  # (L - b) - l <= r <= (L - b) + l
    assert rng.r_max_m == pytest.approx(big_l - b + half)
    assert "lens" in rng.origin


def test_lens_form_with_the_poc_values_focuses_at_5_cm() -> None:
    """MODEL.md: taken literally, f = 25 mm and M = 1 put the focus at 5 cm, not 10-80 m."""
    rng = DetectableRange.lens(0.025, 1.0, 0.01)
    assert (rng.r_min_m + rng.r_max_m) / 2 == pytest.approx(0.05)
    wide = DetectableRange.lens(0.025, 1.0, 1.0)  # the lower bound stops at the lens
    assert wide.r_min_m == 0.0 and wide.r_max_m == pytest.approx(1.05)


def test_physical_form_bounds_the_depth_by_the_detectors_minimum_size() -> None:
    intr = SIM.intrinsics
    rng = DetectableRange.physical(intr, D_R, min_diameter_px=10.0)
    y_max = intr.fx_px * 2 * D_R / 10.0
    assert rng.r_max_m == pytest.approx(y_max)
    cam = Camera(intrinsics=intr, detectable=rng)
    assert cam.check((0.0, 0.99 * y_max, 0.0), D_R)
    verdict = cam.check((0.0, 1.01 * y_max, 0.0), D_R)
    assert not verdict
    size_reason = [r for r in verdict.reasons if "too far for the detector" in r]
    assert size_reason, verdict.reasons
    assert "at least 10 px" in size_reason[0] and f"{y_max:.1f} m" in size_reason[0]


def test_physical_form_applies_the_size_bound_off_axis() -> None:
    """The pixel size depends on the depth y only, and r_max is the on-axis depth: an off-axis
    drone with y < y_max but r > r_max is large enough yet refused (conservatively) by the
    range. The reasons say which constraint failed."""
    intr = SIM.intrinsics
    rng = DetectableRange.physical(intr, D_R, min_diameter_px=10.0)
    cam = Camera(intrinsics=intr, detectable=rng)
    y = 0.9 * rng.r_max_m
    verdict = cam.check((0.6 * y, y, 0.0), D_R)  # r = 1.17 y > r_max
    assert not verdict
    assert any("outside the detectable range" in r for r in verdict.reasons)
    assert not any("too far for the detector" in r for r in verdict.reasons)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"r_min_m": 10.0, "r_max_m": 5.0}, "r_min < r_max"),
        ({"r_min_m": -1.0, "r_max_m": 5.0}, "0 <= r_min"),
        ({"r_min_m": 1.0, "r_max_m": math.inf}, "finite"),
        ({"r_min_m": math.nan, "r_max_m": 5.0}, "finite"),
    ],
)
def test_bad_explicit_range_is_refused(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(CameraModelError, match=name):
        DetectableRange.explicit(**kwargs)


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((0.0, 1.0, 0.1), "focal_m"),
        ((0.025, -1.0, 0.1), "magnification"),
        ((0.025, 1.0, math.nan), "half_width_m"),
    ],
)
def test_bad_lens_form_is_refused_with_the_name(
    args: tuple[float, float, float], name: str
) -> None:
    with pytest.raises(CameraModelError, match=name):
        DetectableRange.lens(*args)


def test_bad_physical_form_is_refused_with_the_name() -> None:
    with pytest.raises(CameraModelError, match="drone_radius_m"):
        DetectableRange.physical(SIM.intrinsics, 0.0, 10.0)
    with pytest.raises(CameraModelError, match="min_diameter_px"):
        DetectableRange.physical(SIM.intrinsics, D_R, -3.0)


# -- "is it detectable, and if not, why" -------------------------------------------------------


def test_the_users_example_destination_is_detectable_by_default_not_in_the_poc() -> None:
    assert SIM.check((3.0, 5.0, 4.0), D_R)
    verdict = POC.check((3.0, 5.0, 4.0), D_R)
    assert not verdict
    joined = " ".join(verdict.reasons)
    assert "7.07 m" in joined and "[10, 80] m" in joined
    assert "field of view" in joined


def test_behind_the_camera_names_y_and_the_rule() -> None:
    verdict = SIM.check((0.0, -5.0, 1.0), D_R, what="destination")
    assert not verdict
    assert verdict.reasons[0].startswith("destination (0, -5, 1) is behind the camera")
    assert "y = -5 m" in verdict.reasons[0] and "> 0" in verdict.reasons[0]


def test_on_the_camera_plane_is_behind_too() -> None:
    verdict = SIM.check((1.0, 0.0, 1.0), D_R)
    assert not verdict and "behind the camera" in verdict.reasons[0]


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_coordinates_are_named(bad: float) -> None:
    for p in ((bad, 5.0, 1.0), (0.0, bad, 1.0), (0.0, 5.0, bad)):
        verdict = SIM.check(p, D_R)
        assert not verdict
        assert "not finite" in verdict.reasons[0]
    assert not SIM.detectable_mask([[bad, 5.0, 1.0]], D_R)[0]


def test_wrong_number_of_coordinates() -> None:
    verdict = SIM.check((1.0, 5.0), D_R)
    assert not verdict and "3 coordinates" in verdict.reasons[0]


def test_outside_the_range_gives_the_distance_and_the_band() -> None:
    verdict = SIM.check((0.0, 45.0, 0.0), D_R)
    assert not verdict
    assert verdict.reasons == (
        "position (0, 45, 0) is 45.00 m from the camera, outside the detectable range "
        "[2, 40] m (explicit)",
    )


def test_outside_the_field_of_view_gives_the_pixel_and_the_limits() -> None:
    verdict = SIM.check((20.0, 10.0, 0.0), D_R)  # 63 degrees off the axis, the lens sees 60
    assert not verdict
    (reason,) = verdict.reasons
    assert "outside the field of view" in reason
    assert "1920x1080" in reason and "|x| <= 1.732 y" in reason


def test_a_drone_whose_disk_crosses_the_image_edge_is_not_detectable() -> None:
    u_hi = SIM.intrinsics.u_bounds[1]
    y = 5.0
    inside = (u_hi * y - 0.5, y, 0.0)
    touching = (u_hi * y - 0.01, y, 0.0)  # centre inside the image, disk not
    assert SIM.check(inside, D_R)
    assert not SIM.check(touching, D_R)


def test_below_ground_gives_the_height() -> None:
    verdict = SIM.check((0.0, 5.0, -1.5), D_R)
    assert not verdict and verdict.reasons == (
        "position (0, 5, -1.5) is -0.50 m above ground, must be above 0.12 m",
    )


def test_every_failed_constraint_is_listed() -> None:
    verdict = POC.check((100.0, 5.0, 4.0), D_R)
    assert len(verdict.reasons) == 2  # the range and the field of view


coords = st.tuples(
    st.one_of(st.floats(-60, 60), st.just(math.nan), st.just(math.inf)),
    st.floats(-5, 60),
    st.floats(-30, 30),
)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # inf and NaN inputs on purpose
@settings(max_examples=150, deadline=None)
@given(
    ps=st.lists(coords, min_size=1, max_size=8),
    cam=st.sampled_from([SIM, POC]),
    model=st.sampled_from(["paper", "bounding"]),
)
def test_vectorised_mask_agrees_with_the_check(
    ps: list[tuple[float, float, float]], cam: Camera, model: str
) -> None:
    mask = cam.detectable_mask(np.array(ps), D_R, model)  # type: ignore[arg-type]
    for p, ok in zip(ps, mask, strict=True):
        assert bool(cam.check(p, D_R, model)) == bool(ok)  # type: ignore[arg-type]


# -- bad camera parameters ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"width_px": 0}, "width_px"),
        ({"height_px": 10.5}, "height_px"),
        ({"fx_px": math.nan}, "fx_px"),
        ({"fx_px": -1.0}, "fx_px"),
        ({"fy_px": 0.0}, "fy_px"),
        ({"cx_px": 5000.0}, "cx_px"),
    ],
)
def test_bad_intrinsics_are_refused_with_the_name(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(CameraModelError, match=name):
        Intrinsics(**kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize("fov", [0.0, 180.0, math.nan, -10.0])
def test_bad_field_of_view_is_refused(fov: float) -> None:
    with pytest.raises(CameraModelError, match=r"hfov_deg must be in \(0, 180\)"):
        Intrinsics.from_fov(1920, 1080, fov)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"height_m": -1.0}, "height_m"),
        ({"yaw_deg": math.inf}, "yaw_deg"),
        ({"pitch_deg": 90.0}, "pitch_deg"),
    ],
)
def test_bad_pose_is_refused_with_the_name(kwargs: dict[str, float], name: str) -> None:
    with pytest.raises(CameraModelError, match=name):
        CameraPose(**kwargs)


@pytest.mark.parametrize("d_r", [0.0, -0.1, math.nan])
def test_non_positive_drone_radius_is_refused(d_r: float) -> None:
    """d_r <= 0 or NaN is refused, naming the value (it once passed as detectable, with a
    negative radius from project() and a misleading "outside the field of view" for NaN)."""
    with pytest.raises(CameraModelError, match="drone_radius_m"):
        SIM.check((0.0, 5.0, 1.0), d_r)
    with pytest.raises(CameraModelError, match="drone_radius_m"):
        SIM.project([[0.0, 5.0, 1.0]], d_r)
