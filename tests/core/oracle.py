"""A plain scalar reference for the no-entry constraint, written from the paper, not the code.

Everything here loops over pairs in Python with ``math`` on floats, in drone i's own plane
y = y_i, exactly as the paper's section "Overlap of drones" states it (with the misprints
corrected as MODEL.md reads them):

* drone j projected into i's plane: ``x'_j = y_i x_j / y_j``, ``z'_j = y_i z_j / y_j`` (eq. 6);
* its projected radius: ``d'_j = y_i d_r / y_j`` (eq. 7, corrected);
* the x-z distance in that plane: ``delta_ij = sqrt((x'_j - x_i)^2 + (z'_j - z_i)^2)``
  (eq. 8, corrected);
* no overlap while ``delta_ij > d_r + d'_j`` (eq. 9), widened by a margin given in pixels,
  which in i's plane is ``margin_px / fx * y_i`` metres.

The ``"bounding"`` silhouette (the disk that contains a sphere's exact off-axis image) replaces
``d_r`` of a drone at distance r and angle theta off the axis by ``d_r / cos(theta + alpha)``
with ``sin(alpha) = d_r / r``, in its own plane, and projects like any length.

The box test asks whether the axis-aligned squares around the two disks intersect.

``planner_conflicts`` is the scalar twin of the planner's look-ahead conflict test, used by the
planner tick benchmark and by a cross-check in ``test_planner.py``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

Point = tuple[float, float, float]


def effective_radius(p: Point, d_r: float, silhouette: str) -> float:
    """The radius (m, in the drone's own plane) of the disk its image is modelled by."""
    if silhouette == "paper":
        return d_r
    x, y, z = p
    r = math.sqrt(x * x + y * y + z * z)
    theta = math.acos(max(-1.0, min(1.0, y / r)))
    alpha = math.asin(max(0.0, min(1.0, d_r / r)))
    return d_r / math.cos(min(theta + alpha, math.pi / 2 - 1e-9))


def no_entry_area(
    p_i: Point,
    p_j: Point,
    d_r: float,
    margin_px: float = 0.0,
    fx_px: float = 1.0,
    silhouette: str = "paper",
) -> tuple[tuple[float, float], float]:
    """The no-entry area of drone i caused by drone j in i's x-z plane: (centre, radius)."""
    x_i, y_i, z_i = p_i
    x_j, y_j, z_j = p_j
    x_pj = y_i * x_j / y_j  # eq. 6
    z_pj = y_i * z_j / y_j
    d_pj = y_i * effective_radius(p_j, d_r, silhouette) / y_j  # eq. 7, corrected
    own = effective_radius(p_i, d_r, silhouette)
    margin_m = margin_px / fx_px * y_i
    return (x_pj, z_pj), own + d_pj + margin_m


def clearance(
    p_i: Point,
    p_j: Point,
    d_r: float,
    margin_px: float = 0.0,
    fx_px: float = 1.0,
    silhouette: str = "paper",
) -> float:
    """``delta_ij - (d_r + d'_j + margin)`` in metres in i's plane; <= 0 is overlap."""
    (cx, cz), radius = no_entry_area(p_i, p_j, d_r, margin_px, fx_px, silhouette)
    delta = math.sqrt((cx - p_i[0]) ** 2 + (cz - p_i[2]) ** 2)  # eq. 8, corrected
    return delta - radius


def overlaps(
    p_i: Point,
    p_j: Point,
    d_r: float,
    margin_px: float = 0.0,
    fx_px: float = 1.0,
    silhouette: str = "paper",
) -> bool:
    """The paper's constraint violated: not ``delta_ij > d_r + d'_j`` (eq. 9)."""
    return clearance(p_i, p_j, d_r, margin_px, fx_px, silhouette) <= 0.0


def box_clearance(
    p_i: Point,
    p_j: Point,
    d_r: float,
    margin_px: float = 0.0,
    fx_px: float = 1.0,
    fy_px: float | None = None,
    silhouette: str = "paper",
) -> float:
    """The larger per-axis gap between the squares around the two disks, in i's plane."""
    fy = fx_px if fy_px is None else fy_px
    x_i, y_i, z_i = p_i
    x_j, y_j, z_j = p_j
    x_pj, z_pj = y_i * x_j / y_j, y_i * z_j / y_j
    own = effective_radius(p_i, d_r, silhouette)
    half = own + y_i * effective_radius(p_j, d_r, silhouette) / y_j
    gap_x = abs(x_pj - x_i) - (half + margin_px / fx_px * y_i)
    gap_z = abs(z_pj - z_i) - (half + margin_px / fy * y_i)
    return max(gap_x, gap_z)


def overlap_pairs(
    points: Sequence[Point],
    d_r: float,
    margin_px: float = 0.0,
    fx_px: float = 1.0,
    silhouette: str = "paper",
    box: bool = False,
    fy_px: float | None = None,
) -> list[list[bool]]:
    """The full N x N overlap relation by a double loop over pairs (False on the diagonal)."""
    n = len(points)
    out = [[False] * n for _ in range(n)]
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            if box:
                c = box_clearance(points[i], points[j], d_r, margin_px, fx_px, fy_px, silhouette)
            else:
                c = clearance(points[i], points[j], d_r, margin_px, fx_px, silhouette)
            out[i][j] = c <= 0.0
    return out


# --------------------------------------------------------------------------------------------
# The planner's look-ahead conflict test, one drone and one peer at a time
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ScalarDrone:
    drone_id: int
    position: Point
    velocity: Point  # as reported (zero is used for a stationary peer)
    destination: Point
    stationary: bool = False
    age_s: float = 0.0


def _along(p: Point, v: Point, dest: Point, t: float) -> Point:
    """Straight motion at velocity v that stops at the destination."""
    speed = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    if speed == 0.0:
        return p
    remaining = math.sqrt(sum((dest[k] - p[k]) ** 2 for k in range(3)))
    tt = min(t, remaining / speed)
    return (p[0] + v[0] * tt, p[1] + v[1] * tt, p[2] + v[2] * tt)


def _image_gap(
    a: Point, b: Point, ra: float, rb: float, margin_norm: float, silhouette: str
) -> float:
    """Clearance between two image disks in normalised units (eq. 9 divided by y_a)."""
    ya, yb = max(a[1], 1e-6), max(b[1], 1e-6)
    du = a[0] / ya - b[0] / yb
    dv = a[2] / ya - b[2] / yb
    rho_a = effective_radius(a, ra, silhouette) / ya
    rho_b = effective_radius(b, rb, silhouette) / yb
    return math.sqrt(du * du + dv * dv) - (rho_a + rho_b + margin_norm)


def planner_conflicts(  # noqa: PLR0913 - the oracle takes the planner's parameters one by one, by design
    drones: Sequence[ScalarDrone],
    *,
    speed_mps: float,
    drone_radius_m: float,
    horizon_s: float,
    horizon_samples: int,
    margin_px: float,
    fx_px: float,
    control_period_s: float,
    stale_after_s: float,
    position_uncertainty_m: float = 0.0,
    silhouette: str = "bounding",
    planning: int | None = None,
) -> list[set[int]]:
    """For each drone, the ids of the peers its straight path conflicts with over the horizon.

    The rule the planner's module docstring states: the straight path, sampled at
    ``horizon_samples + 1`` instants over ``horizon_s``, against each peer's predicted motion
    under two hypotheses (it keeps its reported velocity until its destination; it stops where
    it is). A stale peer's radius grows by the distance it could have flown since. A drone that
    already overlaps a peer now counts that peer as a conflict too. ``planning`` limits the
    answer to the first that many drones (each still against all the others).
    """
    margin = margin_px / fx_px
    base_r = drone_radius_m + position_uncertainty_m
    times = [k * horizon_s / horizon_samples for k in range(horizon_samples + 1)]
    times.insert(1, control_period_s)  # the planner also looks one control period ahead
    out: list[set[int]] = []
    for me in drones[: len(drones) if planning is None else planning]:
        p, dest = me.position, me.destination
        to_go = tuple(dest[k] - p[k] for k in range(3))
        dist = math.sqrt(sum(c * c for c in to_go))
        found: set[int] = set()
        if dist > 0.0:
            speed = min(speed_mps, dist / control_period_s)
            k = speed / dist
            v_own: Point = (to_go[0] * k, to_go[1] * k, to_go[2] * k)
        else:
            v_own = (0.0, 0.0, 0.0)
        for peer in drones:
            if peer.drone_id == me.drone_id:
                continue
            r_peer = base_r
            if peer.age_s > stale_after_s:
                r_peer += min(peer.age_s - stale_after_s, 2.0) * speed_mps
            v_peer = (0.0, 0.0, 0.0) if peer.stationary else peer.velocity
            if _image_gap(p, peer.position, base_r, r_peer, margin, silhouette) <= 0.0:
                found.add(peer.drone_id)
                continue
            for t in times:
                mine = _along(p, v_own, dest, t)
                for theirs in (_along(peer.position, v_peer, peer.destination, t), peer.position):
                    if _image_gap(mine, theirs, base_r, r_peer, margin, silhouette) <= 0.0:
                        found.add(peer.drone_id)
                        break
                if peer.drone_id in found:
                    break
        out.append(found)
    return out
