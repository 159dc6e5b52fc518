"""No-entry areas and overlap in the camera image, for all pairs at once (pure numpy).

The paper's constraint (section "Overlap of drones", eqs. 6-8), corrected as MODEL.md reads it:
drone j projected into drone i's plane y = y_i sits at ``(y_i x_j / y_j, y_i z_j / y_j)``
(eq. 6) with radius ``d'_j = y_i d_r / y_j`` (eq. 7, corrected); with ``delta_ij`` the x-z
distance to drone i in that plane (eq. 8, corrected), the drones do not overlap while
``delta_ij > d_r + d'_j`` (eq. 9). Divided by ``y_i`` that is the symmetric test "the two image
disks do not touch" in normalised image coordinates, which is what this module computes. A
safety margin in pixels widens every test; a box test (axis-aligned squares around the disks,
as a detector crops them) is available where a detector-backed deployment needs it.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from flight.camera import Camera, FloatArray, SilhouetteModel, image_radius

OverlapShape = Literal["disk", "box"]
OVERLAP_SHAPES: tuple[OverlapShape, ...] = ("disk", "box")
BoolArray = npt.NDArray[np.bool_]


def image_disks(
    positions: npt.ArrayLike, drone_radius_m: float, model: SilhouetteModel = "bounding"
) -> tuple[FloatArray, FloatArray]:
    """Normalised image centres (N, 2) and radii (N,) of N drones at ``positions`` (N, 3).

    Raises ValueError for a position that is not finite or not in front of the camera: such a
    drone has no image, and calling it "clear" would be a lie.
    """
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"positions must be an (N, 3) array of x, y, z, got shape {p.shape}")
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        raise ValueError(f"drone {k} position {tuple(p[k])} is not finite (nan or inf)")
    behind = p[:, 1] <= 0
    if behind.any():
        k = int(np.argmax(behind))
        raise ValueError(f"drone {k} position {tuple(p[k])} is behind the camera (y must be > 0)")
    return p[:, [0, 2]] / p[:, 1:2], image_radius(p, drone_radius_m, model)


def margin_normalised(camera: Camera, margin_px: float) -> float:
    """A margin in (horizontal) pixels as a distance in normalised image units."""
    return float(margin_px) / camera.intrinsics.fx_px


def separation_matrix(
    positions: npt.ArrayLike,
    camera: Camera,
    drone_radius_m: float,
    margin_px: float = 0.0,
    model: SilhouetteModel = "bounding",
    shape: OverlapShape = "disk",
) -> FloatArray:
    """Clearance (N, N) between every pair's image shapes, normalised units; <= 0 is overlap.

    ``disk``: ``|w_i - w_j| - (rho_i + rho_j + m)``, eq. (9) over ``y_i``.
    ``box``: the larger of the per-axis gaps between the axis-aligned squares around the disks
    (each widened by the margin), negative when the boxes intersect.
    The diagonal is +inf (a drone does not overlap itself).
    """
    uv, rho = image_disks(positions, drone_radius_m, model)
    m = margin_normalised(camera, margin_px)
    d = uv[:, None, :] - uv[None, :, :]
    reach = rho[:, None] + rho[None, :] + m
    if shape == "disk":
        gap = np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2) - reach
    elif shape == "box":
        # Normalised units are isotropic, so the boxes are squares there; only the pixel margin
        # differs per axis when the pixels are not square.
        m_v = float(margin_px) / camera.intrinsics.fy
        gap_u = np.abs(d[..., 0]) - reach
        gap_v = np.abs(d[..., 1]) - (rho[:, None] + rho[None, :] + m_v)
        gap = np.maximum(gap_u, gap_v)
    else:
        raise ValueError(f"overlap shape must be one of {OVERLAP_SHAPES}, got {shape!r}")
    np.fill_diagonal(gap, np.inf)
    return gap


def overlap_matrix(
    positions: npt.ArrayLike,
    camera: Camera,
    drone_radius_m: float,
    margin_px: float = 0.0,
    model: SilhouetteModel = "bounding",
    shape: OverlapShape = "disk",
) -> BoolArray:
    """True at (i, j) where drones i and j overlap in the image (eq. 9 violated). Symmetric."""
    return separation_matrix(positions, camera, drone_radius_m, margin_px, model, shape) <= 0.0


def overlapping_pairs(
    positions: npt.ArrayLike,
    camera: Camera,
    drone_radius_m: float,
    margin_px: float = 0.0,
    model: SilhouetteModel = "bounding",
    shape: OverlapShape = "disk",
) -> list[tuple[int, int]]:
    """The pairs (i < j) that overlap, in index order."""
    m = overlap_matrix(positions, camera, drone_radius_m, margin_px, model, shape)
    i, j = np.nonzero(np.triu(m, k=1))
    return [(int(a), int(b)) for a, b in zip(i, j, strict=True)]


def no_entry_areas(
    positions: npt.ArrayLike,
    camera: Camera,
    drone_radius_m: float,
    margin_px: float = 0.0,
    model: SilhouetteModel = "bounding",
) -> tuple[FloatArray, FloatArray]:
    """The no-entry area of drone i caused by drone j, in i's x-z plane, for all pairs.

    Returns centres (N, N, 2) ``(y_i x_j / y_j, y_i z_j / y_j)`` (eq. 6) and radii (N, N)
    ``y_i (rho_i + rho_j + m)``, which with the paper's silhouette is ``d_r + d'_j`` (eqs. 7
    and 9, corrected) plus the margin. Drone i overlaps j exactly when its own (x_i, z_i) lies
    inside that disk. The area moves whenever i changes its depth y_i. Diagonal radii are 0.
    """
    p = np.asarray(positions, dtype=np.float64)
    uv, rho = image_disks(p, drone_radius_m, model)
    y = p[:, 1]
    m = margin_normalised(camera, margin_px)
    centres = y[:, None, None] * uv[None, :, :]
    radii = y[:, None] * (rho[:, None] + rho[None, :] + m)
    np.fill_diagonal(radii, 0.0)
    return centres, radii
