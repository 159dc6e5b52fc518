"""No-entry areas and overlap: the vectorised code against the scalar oracle of the paper."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight.camera import Camera, Intrinsics
from flight.overlap import (
    no_entry_areas,
    overlap_matrix,
    overlapping_pairs,
    separation_matrix,
)
from tests.core import oracle

SIM = Camera.simulation()
# Non-square pixels and an off-centre principal point, so the box margin differs per axis.
ODD = Camera(
    intrinsics=Intrinsics(
        width_px=1280, height_px=960, fx_px=700.0, fy_px=560.0, cx_px=600.0, cy_px=500.0
    )
)
PROPS = settings(max_examples=80, deadline=None)
BOUNDARY = 1e-9  # clearances this close to zero (normalised units) may round either way


@st.composite
def swarms(draw: st.DrawFn, min_size: int = 2, max_size: int = 8) -> np.ndarray:
    """Drones in front of the camera, within +-60 degrees of the axis, some close together."""
    n = draw(st.integers(min_size, max_size))
    pts = []
    for _ in range(n):
        y = draw(st.floats(1.0, 40.0))
        u = draw(st.floats(-1.5, 1.5))
        v = draw(st.floats(-1.0, 1.0))
        pts.append((u * y, y, v * y))
    if draw(st.booleans()) and n >= 2:
        # Put one drone near another's image so that overlaps and near misses are common.
        k = draw(st.floats(0.3, 3.0))
        jx, jz = draw(st.tuples(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6)))
        x, y, z = pts[0]
        k = max(k, 1.0 / y)  # stay 1 m or more away: the camera is never inside a drone
        pts[1] = (k * x + jx, k * y, k * z + jz)  # metres off the ray: near d_r in the image
    return np.array(pts, dtype=np.float64)


radii = st.floats(0.02, 0.5)
margins = st.sampled_from([0.0, 0.0, 1.0, 2.0, 7.5])
silhouettes = st.sampled_from(["paper", "bounding"])


def _as_points(p: np.ndarray) -> list[oracle.Point]:
    return [(float(a), float(b), float(c)) for a, b, c in p]


@PROPS
@given(p=swarms(), d_r=radii, margin=margins, model=silhouettes, cam=st.sampled_from([SIM, ODD]))
def test_vectorised_disk_test_equals_the_scalar_oracle(
    p: np.ndarray, d_r: float, margin: float, model: str, cam: Camera
) -> None:
    gap = separation_matrix(p, cam, d_r, margin, model)  # type: ignore[arg-type]
    over = overlap_matrix(p, cam, d_r, margin, model)  # type: ignore[arg-type]
    pts = _as_points(p)
    fx = cam.intrinsics.fx_px
    for i in range(len(pts)):
        assert not over[i, i]
        for j in range(len(pts)):
            if i == j:
                continue
            # The oracle's clearance is in metres in i's plane; the code's is that over y_i.
            c = oracle.clearance(pts[i], pts[j], d_r, margin, fx, model) / pts[i][1]
            assert gap[i, j] == pytest.approx(c, rel=1e-7, abs=1e-10)
            if abs(c) > BOUNDARY:
                assert bool(over[i, j]) == oracle.overlaps(pts[i], pts[j], d_r, margin, fx, model)


@PROPS
@given(p=swarms(), d_r=radii, margin=margins, model=silhouettes, cam=st.sampled_from([SIM, ODD]))
def test_vectorised_box_test_equals_the_scalar_oracle(
    p: np.ndarray, d_r: float, margin: float, model: str, cam: Camera
) -> None:
    gap = separation_matrix(p, cam, d_r, margin, model, shape="box")  # type: ignore[arg-type]
    pts = _as_points(p)
    fx, fy = cam.intrinsics.fx_px, cam.intrinsics.fy
    for i in range(len(pts)):
        for j in range(len(pts)):
            if i != j:
                c = oracle.box_clearance(pts[i], pts[j], d_r, margin, fx, fy, model) / pts[i][1]
                assert gap[i, j] == pytest.approx(c, rel=1e-7, abs=1e-10)


@PROPS
@given(
    p=swarms(), d_r=radii, margin=margins, model=silhouettes, shape=st.sampled_from(["disk", "box"])
)
def test_overlap_is_symmetric(
    p: np.ndarray, d_r: float, margin: float, model: str, shape: str
) -> None:
    over = overlap_matrix(p, ODD, d_r, margin, model, shape)  # type: ignore[arg-type]
    assert (over == over.T).all()
    pairs = overlapping_pairs(p, ODD, d_r, margin, model, shape)  # type: ignore[arg-type]
    assert pairs == sorted((i, j) for i, j in zip(*np.nonzero(over), strict=True) if i < j)


@PROPS
@given(
    p=swarms(),
    d_r=radii,
    model=silhouettes,
    scale=st.floats(0.05, 50.0),
    shape=st.sampled_from(["disk", "box"]),
)
def test_overlap_is_invariant_to_scaling_positions_and_radius(
    p: np.ndarray, d_r: float, model: str, scale: float, shape: str
) -> None:
    gap = separation_matrix(p, SIM, d_r, 2.0, model, shape)  # type: ignore[arg-type]
    gap_s = separation_matrix(p * scale, SIM, d_r * scale, 2.0, model, shape)  # type: ignore[arg-type]
    np.testing.assert_allclose(gap_s, gap, rtol=1e-9, atol=1e-12)
    clear = np.abs(gap) > BOUNDARY
    over = overlap_matrix(p, SIM, d_r, 2.0, model, shape)  # type: ignore[arg-type]
    over_s = overlap_matrix(p * scale, SIM, d_r * scale, 2.0, model, shape)  # type: ignore[arg-type]
    assert (over[clear] == over_s[clear]).all()


@PROPS
@given(
    y=st.floats(1.0, 40.0),
    u=st.floats(-1.2, 1.2),
    v=st.floats(-0.8, 0.8),
    d_r=radii,
    offset=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)),
    frac=st.floats(0.0, 0.999),
    margin=margins,
    shape=st.sampled_from(["disk", "box"]),
)
def test_spheres_intersecting_in_3d_always_overlap_in_the_image(
    y: float,
    u: float,
    v: float,
    d_r: float,
    offset: tuple[float, float, float],
    frac: float,
    margin: float,
    shape: str,
) -> None:
    """With the bounding silhouette (the planner's default): a point common to both spheres
    lies on one ray, so the exact outlines, and the disks holding them, intersect."""
    model = "bounding"
    a = np.array([u * y, y, v * y])
    w = np.array(offset)
    norm = float(np.linalg.norm(w))
    if norm < 1e-6:
        w, norm = np.array([1.0, 0.0, 0.0]), 1.0
    b = a + w / norm * (2 * d_r * frac)  # centres closer than 2 d_r: the spheres intersect
    over = overlap_matrix(np.stack([a, b]), SIM, d_r, margin, model, shape)  # type: ignore[arg-type]
    assert over[0, 1] and over[1, 0]


def test_the_paper_disk_can_miss_intersecting_spheres_off_axis() -> None:
    """Why the planner defaults to "bounding": d_r / y is smaller than a sphere's outline, so
    two spheres that touch in 3-D can have separate paper disks (found by the test above)."""
    d_r = 0.125
    a = np.array([0.0, 1.0, 0.75])
    b = a + np.array([0.0, 1.0, -1.0]) / math.sqrt(2) * (2 * d_r * 0.875)
    assert np.linalg.norm(b - a) < 2 * d_r
    assert not overlap_matrix(np.stack([a, b]), SIM, d_r, 0.0, "paper")[0, 1]
    assert overlap_matrix(np.stack([a, b]), SIM, d_r, 0.0, "bounding")[0, 1]


@PROPS
@given(
    y=st.floats(1.0, 10.0),
    u=st.floats(-1.0, 1.0),
    v=st.floats(-0.7, 0.7),
    k=st.floats(1.01, 20.0),
    model=silhouettes,
)
def test_drones_on_one_ray_overlap_at_any_distance(
    y: float, u: float, v: float, k: float, model: str
) -> None:
    """The converse does not hold: separated in 3-D, yet one hides the other."""
    a = np.array([u * y, y, v * y])
    over = overlap_matrix(np.stack([a, k * a]), SIM, 0.12, 0.0, model)  # type: ignore[arg-type]
    assert over[0, 1]


@PROPS
@given(p=swarms(), d_r=radii, margin=margins, model=silhouettes)
def test_no_entry_areas_match_the_oracle(
    p: np.ndarray, d_r: float, margin: float, model: str
) -> None:
    centres, rad = no_entry_areas(p, ODD, d_r, margin, model)  # type: ignore[arg-type]
    pts = _as_points(p)
    fx = ODD.intrinsics.fx_px
    for i in range(len(pts)):
        assert rad[i, i] == 0.0
        for j in range(len(pts)):
            if i == j:
                continue
            (cx, cz), r = oracle.no_entry_area(pts[i], pts[j], d_r, margin, fx, model)
            assert centres[i, j] == pytest.approx([cx, cz], rel=1e-9, abs=1e-12)
            assert rad[i, j] == pytest.approx(r, rel=1e-7)


@PROPS
@given(p=swarms(), d_r=radii, margin=margins, model=silhouettes)
def test_inside_the_no_entry_disk_iff_overlap(
    p: np.ndarray, d_r: float, margin: float, model: str
) -> None:
    centres, rad = no_entry_areas(p, SIM, d_r, margin, model)  # type: ignore[arg-type]
    over = overlap_matrix(p, SIM, d_r, margin, model)  # type: ignore[arg-type]
    for i in range(len(p)):
        for j in range(len(p)):
            if i == j:
                continue
            dist = math.hypot(p[i, 0] - centres[i, j, 0], p[i, 2] - centres[i, j, 1])
            if abs(dist - rad[i, j]) > BOUNDARY * p[i, 1]:
                assert (dist <= rad[i, j]) == bool(over[i, j])


def test_paper_no_entry_radius_is_d_r_plus_projected_radius() -> None:
    """With the paper's silhouette the radius is d_r + d'_j = d_r + y_i d_r / y_j (eq. 9)."""
    p = np.array([[0.5, 8.0, 2.0], [1.0, 12.0, 3.0]])
    centres, rad = no_entry_areas(p, SIM, 0.12, 0.0, "paper")
    assert centres[0, 1] == pytest.approx([8.0 * 1.0 / 12.0, 8.0 * 3.0 / 12.0])
    assert rad[0, 1] == pytest.approx(0.12 + 8.0 * 0.12 / 12.0)
    assert rad[1, 0] == pytest.approx(0.12 + 12.0 * 0.12 / 8.0)


def test_the_margin_is_in_pixels() -> None:
    """Two disks 10 px apart overlap with a 10.5 px margin and not with a 9.5 px margin."""
    d_r, y = 0.12, 10.0
    fx = SIM.intrinsics.fx_px
    r_px = fx * d_r / y
    gap_px = 10.0
    dx = (2 * r_px + gap_px) / fx * y  # centres this far apart in the plane y
    p = np.array([[0.0, y, 0.0], [dx, y, 0.0]])
    centres, radius_px = SIM.project(p, d_r, "paper")
    assert centres[1, 0] - centres[0, 0] - radius_px.sum() == pytest.approx(gap_px)
    assert not overlap_matrix(p, SIM, d_r, 9.5, "paper")[0, 1]
    assert overlap_matrix(p, SIM, d_r, 10.5, "paper")[0, 1]


def test_boxes_catch_diagonal_neighbours_that_disks_miss() -> None:
    """Disks apart along the diagonal while the detector's square crops intersect."""
    d_r, y = 0.12, 10.0
    s = 2 * d_r * 0.8  # per-axis offset: diagonal distance 2.26 d_r > 2 d_r, boxes overlap
    p = np.array([[0.0, y, 0.0], [s, y, s]])
    assert not overlap_matrix(p, SIM, d_r, 0.0, "paper", "disk")[0, 1]
    assert overlap_matrix(p, SIM, d_r, 0.0, "paper", "box")[0, 1]


@PROPS
@given(p=swarms(), d_r=radii, margin=margins, model=silhouettes)
def test_disk_overlap_implies_box_overlap(
    p: np.ndarray, d_r: float, margin: float, model: str
) -> None:
    disk = overlap_matrix(p, SIM, d_r, margin, model, "disk")  # type: ignore[arg-type]
    box = overlap_matrix(p, SIM, d_r, margin, model, "box")  # type: ignore[arg-type]
    assert not (disk & ~box).any()


def test_unknown_shape_is_refused_with_the_allowed_ones() -> None:
    with pytest.raises(ValueError, match="'ellipse'"):
        overlap_matrix(np.array([[0.0, 5.0, 0.0], [1.0, 5.0, 0.0]]), SIM, 0.12, shape="ellipse")  # type: ignore[arg-type]


def test_a_non_finite_position_is_refused_not_called_clear() -> None:
    """A NaN clearance compares False with 0, so unchecked it would read "no overlap"."""
    p = np.array([[0.0, 5.0, 1.0], [math.nan, 5.0, 1.0]])
    with pytest.raises(ValueError, match="nan"):
        overlap_matrix(p, SIM, 0.12)
