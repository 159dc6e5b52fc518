"""The ground camera: its frame, intrinsics, pose and detectable range (pure numpy).

The camera frame is the paper's (section "Coordinates of drones"): origin at the camera's optical
centre, +y along the optical axis, +x to the right in the image, +z up in the image. With the
camera level (pitch 0, the paper's PoC) +z is straight up, so a drone's z is its height above
ground minus the camera's height. Every other module takes positions in this frame.

Images are described in *normalised* coordinates ``(u, v) = (x / y, z / y)`` (the pinhole
projection onto the plane y = 1; ``v`` grows upwards) and converted to pixels with the focal
length. A drone is a sphere of radius ``d_r``; its image is modelled as a disk:

* ``"paper"``: radius ``d_r / y``, the paper's model (the corrected projected radius of
  MODEL.md, ``d'_j = y_i d_r / y_j`` divided by ``y_i``);
* ``"bounding"``: radius ``d_r / (y cos(theta + alpha))`` with ``theta`` the angle of the
  drone off the optical axis and ``sin(alpha) = d_r / r``. The exact silhouette of a sphere seen
  off-axis is an ellipse stretched radially; this disk, centred on the projected centre,
  contains it. It exceeds the paper's disk by the factor ``1 / cos(theta + alpha)``: 1.0 on the
  axis, 1.22 at 35 degrees off-axis (the PoC camera's horizontal edge), 2.0 at 60 degrees.
  That is the bound MODEL.md asks to state: the paper's disk is not a small approximation at
  the edge of a wide image, so the planner uses ``"bounding"`` unless told otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
SilhouetteModel = Literal["paper", "bounding"]
SILHOUETTE_MODELS: tuple[SilhouetteModel, ...] = ("paper", "bounding")


class CameraModelError(ValueError):
    """A camera, detectable range or position that cannot be used, with the reason."""


def _require_finite_positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise CameraModelError(f"{name} must be a finite number > 0, got {value!r}")


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Pinhole intrinsics: image size and focal length in pixels (square pixels by default)."""

    width_px: int = 1920
    height_px: int = 1080
    fx_px: float = 1371.0
    fy_px: float | None = None  # None: square pixels, fy = fx
    cx_px: float | None = None  # None: the image centre
    cy_px: float | None = None

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value > 0):
                raise CameraModelError(
                    f"{name} must be a whole number of pixels > 0, got {value!r}"
                )
        _require_finite_positive("fx_px", self.fx_px)
        if self.fy_px is not None:
            _require_finite_positive("fy_px", self.fy_px)
        for name, limit in (("cx_px", self.width_px), ("cy_px", self.height_px)):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and 0 < value < limit):
                raise CameraModelError(
                    f"{name} must lie inside the image (0, {limit}), got {value!r}"
                )

    @classmethod
    def from_fov(cls, width_px: int, height_px: int, hfov_deg: float) -> Intrinsics:
        """Square-pixel intrinsics from the horizontal field of view."""
        if not (math.isfinite(hfov_deg) and 0 < hfov_deg < 180):
            raise CameraModelError(f"hfov_deg must be in (0, 180) degrees, got {hfov_deg!r}")
        fx = (width_px / 2) / math.tan(math.radians(hfov_deg) / 2)
        return cls(width_px=width_px, height_px=height_px, fx_px=fx)

    @property
    def fy(self) -> float:
        return self.fx_px if self.fy_px is None else self.fy_px

    @property
    def cx(self) -> float:
        return self.width_px / 2 if self.cx_px is None else self.cx_px

    @property
    def cy(self) -> float:
        return self.height_px / 2 if self.cy_px is None else self.cy_px

    @property
    def u_bounds(self) -> tuple[float, float]:
        """The image's extent in normalised u (left edge, right edge)."""
        return (-self.cx / self.fx_px, (self.width_px - self.cx) / self.fx_px)

    @property
    def v_bounds(self) -> tuple[float, float]:
        """The image's extent in normalised v (bottom edge, top edge); v grows upwards."""
        return (-(self.height_px - self.cy) / self.fy, self.cy / self.fy)

    @property
    def hfov_deg(self) -> float:
        lo, hi = self.u_bounds
        return math.degrees(math.atan(hi) - math.atan(lo))

    @property
    def vfov_deg(self) -> float:
        lo, hi = self.v_bounds
        return math.degrees(math.atan(hi) - math.atan(lo))

    def scaled(self, width_px: int, height_px: int) -> Intrinsics:
        """The same camera with its frames resized (the paper's detector works on 640x360)."""
        sx, sy = width_px / self.width_px, height_px / self.height_px
        return Intrinsics(
            width_px=width_px,
            height_px=height_px,
            fx_px=self.fx_px * sx,
            fy_px=None if self.fy_px is None and sx == sy else self.fy * sy,
            cx_px=None if self.cx_px is None else self.cx_px * sx,
            cy_px=None if self.cy_px is None else self.cy_px * sy,
        )


@dataclass(frozen=True, slots=True)
class CameraPose:
    """Where the camera stands: height of its optical centre above ground, yaw and pitch.

    ``yaw_deg`` is the heading of the optical axis in a local site frame (degrees clockwise
    from the site's +y, i.e. from north when the site frame is ENU); ``pitch_deg`` tilts the
    optical axis up. Both only matter where camera-frame positions meet the world: height above
    ground (:meth:`Camera.height_above_ground`) and geodetic conversion (``flight.frames``).
    """

    height_m: float = 1.0  # the paper's PoC camera stands 1.0 m above ground
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.height_m) and self.height_m >= 0):
            raise CameraModelError(
                f"camera height_m must be finite and >= 0, got {self.height_m!r}"
            )
        if not math.isfinite(self.yaw_deg):
            raise CameraModelError(f"camera yaw_deg must be finite, got {self.yaw_deg!r}")
        if not (math.isfinite(self.pitch_deg) and -90 < self.pitch_deg < 90):
            raise CameraModelError(f"camera pitch_deg must be in (-90, 90), got {self.pitch_deg!r}")


@dataclass(frozen=True, slots=True)
class DetectableRange:
    """The distances r from the camera at which the edge server can detect a drone.

    One type for the three forms of MODEL.md; build it with :meth:`explicit`, :meth:`lens` or
    :meth:`physical`. ``min_diameter_px`` (physical form) also requires the drone's image to
    span at least that many pixels, a bound on the depth y; ``origin`` says which form made it.
    """

    r_min_m: float
    r_max_m: float
    min_diameter_px: float | None = None
    origin: str = "explicit"

    def __post_init__(self) -> None:
        if not (math.isfinite(self.r_min_m) and math.isfinite(self.r_max_m)):
            raise CameraModelError(
                f"detectable range bounds must be finite, got [{self.r_min_m!r}, {self.r_max_m!r}]"
            )
        if not (0 <= self.r_min_m < self.r_max_m):
            raise CameraModelError(
                "detectable range must satisfy 0 <= r_min < r_max, got "
                f"[{self.r_min_m!r}, {self.r_max_m!r}] m ({self.origin})"
            )
        if self.min_diameter_px is not None:
            _require_finite_positive("min_diameter_px", self.min_diameter_px)

    @classmethod
    def explicit(cls, r_min_m: float, r_max_m: float) -> DetectableRange:
        """Measured bounds, e.g. the PoC's 10 m to 80 m (Table "Recognition rate")."""
        return cls(r_min_m=r_min_m, r_max_m=r_max_m, origin="explicit")

    @classmethod
    def lens(cls, focal_m: float, magnification: float, half_width_m: float) -> DetectableRange:
        """The paper's lens form, eqs. (2)-(5): ``(L - b) - l <= r <= (L - b) + l``.

        Thin lens ``1/r + 1/b = 1/f`` with ``M = b / r`` gives the in-focus distance
        ``r = (M + 1) / M * f`` (eq. 3) and ``L = (M + 1)^2 / M * f`` (eq. 5), so
        ``L - b = r``. Kept for fidelity: with the PoC's f = 25 mm, M = 1 it yields a 5 cm
        focus distance, which only makes sense if M is read as a zoom setting (MODEL.md).
        """
        _require_finite_positive("focal_m", focal_m)
        _require_finite_positive("magnification", magnification)
        _require_finite_positive("half_width_m", half_width_m)
        r_focus = (magnification + 1) / magnification * focal_m
        b = magnification * r_focus
        big_l = (magnification + 1) ** 2 / magnification * focal_m
        centre = big_l - b  # equals r_focus: the in-focus object distance
        origin = f"lens(f={focal_m} m, M={magnification}, l={half_width_m} m)"
        return cls(
            r_min_m=max(0.0, centre - half_width_m), r_max_m=centre + half_width_m, origin=origin
        )

    @classmethod
    def physical(
        cls,
        intrinsics: Intrinsics,
        drone_radius_m: float,
        min_diameter_px: float,
        r_min_m: float = 0.5,
    ) -> DetectableRange:
        """The detector needs the drone to span ``min_diameter_px``: ``fx 2 d_r / y >= e_min``.

        That bounds the depth ``y <= fx 2 d_r / e_min``; ``r_max`` is that depth on the optical
        axis, and :meth:`Camera.check` applies the exact depth bound off-axis too. ``r_min`` is
        the closest distance the lens can focus on.
        """
        _require_finite_positive("drone_radius_m", drone_radius_m)
        _require_finite_positive("min_diameter_px", min_diameter_px)
        y_max = intrinsics.fx_px * 2 * drone_radius_m / min_diameter_px
        return cls(
            r_min_m=r_min_m,
            r_max_m=y_max,
            min_diameter_px=min_diameter_px,
            origin=f"physical(min {min_diameter_px} px, fx {intrinsics.fx_px:.1f} px)",
        )


@dataclass(frozen=True, slots=True)
class Detectability:
    """The answer to "is this position detectable, and if not, why"."""

    ok: bool
    reasons: tuple[str, ...] = ()

    def __bool__(self) -> bool:
        return self.ok


@dataclass(frozen=True, slots=True)
class Camera:
    """A camera: intrinsics, pose and detectable range. Presets: :meth:`simulation`, :meth:`poc`."""

    intrinsics: Intrinsics = field(default_factory=lambda: Intrinsics.from_fov(1920, 1080, 120.0))
    pose: CameraPose = field(default_factory=CameraPose)
    detectable: DetectableRange = field(default_factory=lambda: DetectableRange.explicit(2.0, 40.0))
    name: str = "simulation"

    @classmethod
    def simulation(cls) -> Camera:
        """The default: a level wide-angle camera (120 degrees horizontal, 1920x1080) 1 m up.

        The paper's simulation states no camera; it needs one that sees its whole area (a 6 m
        square, drones 3 m to 7 m high) from close by, and the user's example destination
        (3, 5, 4) lies 39 degrees above the axis, beyond a 70-degree lens's 21.5 degree half
        height. Detectable from 2 m to 40 m (the drone still spans 6.6 px at 40 m).
        """
        return cls()

    @classmethod
    def poc(cls) -> Camera:
        """The paper's PoC: 1920x1080 at 60 fps, about 70 degrees wide, 1 m up, 10 m to 80 m."""
        return cls(
            intrinsics=Intrinsics.from_fov(1920, 1080, 70.0),
            pose=CameraPose(height_m=1.0),
            detectable=DetectableRange.explicit(10.0, 80.0),
            name="poc",
        )

    # -- projection -------------------------------------------------------------------------

    def normalised(self, positions: npt.ArrayLike) -> FloatArray:
        """``(u, v) = (x / y, z / y)`` for positions (..., 3) with y > 0: the central projection
        of eq. (6) onto the plane y = 1."""
        p = np.asarray(positions, dtype=np.float64)
        return p[..., [0, 2]] / p[..., 1:2]

    def image_radius(
        self, positions: npt.ArrayLike, drone_radius_m: float, model: SilhouetteModel = "bounding"
    ) -> FloatArray:
        """Normalised radius of each drone's image disk (see the module docstring)."""
        p = np.asarray(positions, dtype=np.float64)
        return image_radius(p, drone_radius_m, model)

    def to_pixels(self, uv: npt.ArrayLike) -> FloatArray:
        """Normalised (u, v) to pixel (column, row); rows grow downwards."""
        w = np.asarray(uv, dtype=np.float64)
        cols = self.intrinsics.cx + self.intrinsics.fx_px * w[..., 0]
        rows = self.intrinsics.cy - self.intrinsics.fy * w[..., 1]
        return np.stack([cols, rows], axis=-1)

    def project(
        self, positions: npt.ArrayLike, drone_radius_m: float, model: SilhouetteModel = "bounding"
    ) -> tuple[FloatArray, FloatArray]:
        """Drone spheres to the image: pixel centres (..., 2) and disk radii in pixels (...).

        With non-square pixels the radius is given in horizontal pixels.
        """
        p = np.asarray(positions, dtype=np.float64)
        centres = self.to_pixels(self.normalised(p))
        return centres, self.intrinsics.fx_px * image_radius(p, drone_radius_m, model)

    def height_above_ground(self, positions: npt.ArrayLike) -> FloatArray:
        """Height above ground (m) of camera-frame positions, taking the camera's pitch."""
        p = np.asarray(positions, dtype=np.float64)
        pitch = math.radians(self.pose.pitch_deg)
        return self.pose.height_m + p[..., 1] * math.sin(pitch) + p[..., 2] * math.cos(pitch)

    # -- constraints ------------------------------------------------------------------------

    def detectable_mask(
        self, positions: npt.ArrayLike, drone_radius_m: float, model: SilhouetteModel = "bounding"
    ) -> npt.NDArray[np.bool_]:
        """Vectorised :meth:`check`: True where a position satisfies every constraint."""
        p = np.asarray(positions, dtype=np.float64)
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        rng = self.detectable
        # The planner asks this for every candidate path near the edge of the range, so it
        # works on the components directly; values of positions already refused (not finite,
        # behind the camera, out of range) are computed but never count.
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            r = np.sqrt(x * x + y * y + z * z)  # np.linalg.norm, summed in its order
            # A coordinate that is not finite makes r NaN or inf, which no finite r_max admits.
            ok = (y > 0) & (r >= rng.r_min_m) & (r <= rng.r_max_m)
            if not math.isfinite(rng.r_max_m):
                ok &= np.isfinite(p).all(axis=-1)
            rho = image_radius(p, drone_radius_m, model)
            u, v = x / y, z / y
            (u_lo, u_hi), (v_lo, v_hi) = self.intrinsics.u_bounds, self.intrinsics.v_bounds
            ok &= (u - rho >= u_lo) & (u + rho <= u_hi)
            ok &= (v - rho >= v_lo) & (v + rho <= v_hi)
            if rng.min_diameter_px is not None:
                ok &= 2 * self.intrinsics.fx_px * drone_radius_m / y >= rng.min_diameter_px
            ok &= self.height_above_ground(p) > drone_radius_m
        return np.asarray(ok, dtype=np.bool_)

    def check(
        self,
        position: npt.ArrayLike,
        drone_radius_m: float,
        model: SilhouetteModel = "bounding",
        what: str = "position",
    ) -> Detectability:
        """Is a drone at ``position`` detectable, and if not, why (every reason, with numbers).

        The constraints of the paper's section "Constraints for drone positioning" (detectable
        range, eq. 9) plus what the paper leaves implicit: in front of the camera (y > 0), the
        whole image disk inside the image, the minimum size in pixels of the physical form,
        and above the ground.
        """
        check_drone_radius(drone_radius_m)
        p = np.asarray(position, dtype=np.float64).reshape(-1)
        shown = ", ".join(f"{c:g}" for c in p)
        if p.shape != (3,):
            return Detectability(False, (f"{what} must have 3 coordinates x,y,z, got ({shown})",))
        if not np.isfinite(p).all():
            return Detectability(False, (f"{what} ({shown}) has a coordinate that is not finite",))
        x, y, z = (float(c) for c in p)
        reasons: list[str] = []
        if y <= 0:
            reasons.append(
                f"{what} ({shown}) is behind the camera: y = {y:g} m, must be > 0 (y is the "
                "distance along the optical axis)"
            )
            return Detectability(False, tuple(reasons))
        r = math.sqrt(x * x + y * y + z * z)
        rng = self.detectable
        if not (rng.r_min_m <= r <= rng.r_max_m):
            reasons.append(
                f"{what} ({shown}) is {r:.2f} m from the camera, outside the detectable range "
                f"[{rng.r_min_m:g}, {rng.r_max_m:g}] m ({rng.origin})"
            )
        u, v = x / y, z / y
        rho = float(image_radius(p, drone_radius_m, model))
        (u_lo, u_hi), (v_lo, v_hi) = self.intrinsics.u_bounds, self.intrinsics.v_bounds
        if not (u_lo <= u - rho and u + rho <= u_hi and v_lo <= v - rho and v + rho <= v_hi):
            col, row = self.to_pixels(np.array([u, v]))
            reasons.append(
                f"{what} ({shown}) is outside the field of view: its image at pixel "
                f"({col:.0f}, {row:.0f}) with radius {rho * self.intrinsics.fx_px:.1f} px "
                "must lie "
                f"inside the {self.intrinsics.width_px}x{self.intrinsics.height_px} image "
                f"(|x| <= {u_hi:.3f} y and {v_lo:.3f} y <= z <= {v_hi:.3f} y, "
                "less the drone's size)"
            )
        if rng.min_diameter_px is not None:
            diameter = 2 * self.intrinsics.fx_px * drone_radius_m / y
            y_max = 2 * self.intrinsics.fx_px * drone_radius_m / rng.min_diameter_px
            if diameter < rng.min_diameter_px:
                reasons.append(
                    f"{what} ({shown}) is too far for the detector: the drone spans "
                    f"{diameter:.1f} px, at least {rng.min_diameter_px:g} px needed "
                    f"(y <= {y_max:.1f} m)"
                )
        height = float(self.height_above_ground(p))
        if height <= drone_radius_m:
            reasons.append(
                f"{what} ({shown}) is {height:.2f} m above ground, "
                f"must be above {drone_radius_m:g} m"
            )
        return Detectability(not reasons, tuple(reasons))


def check_drone_radius(drone_radius_m: float) -> float:
    """d_r must be a finite number > 0 (the drone's sphere radius in metres)."""
    if isinstance(drone_radius_m, bool) or not (
        isinstance(drone_radius_m, int | float)
        and math.isfinite(drone_radius_m)
        and drone_radius_m > 0
    ):
        raise CameraModelError(
            f"drone_radius_m (d_r) must be a finite number of metres > 0, got {drone_radius_m!r}"
        )
    return float(drone_radius_m)


def image_radius(
    positions: FloatArray, drone_radius_m: float, model: SilhouetteModel = "bounding"
) -> FloatArray:
    """Normalised image radius of drone spheres at ``positions`` (..., 3), y > 0.

    ``"paper"``: ``d_r / y`` (the corrected ``d'_j`` of MODEL.md over ``y_i``).
    ``"bounding"``: ``d_r / (y cos(theta + alpha))``, the smallest disk centred on the projected
    centre that contains the sphere's exact silhouette (see the module docstring).
    """
    check_drone_radius(drone_radius_m)
    y = positions[..., 1]
    if model == "paper":
        return np.asarray(drone_radius_m / y, dtype=np.float64)
    if model != "bounding":
        raise CameraModelError(
            f"silhouette model must be one of {SILHOUETTE_MODELS}, got {model!r}"
        )
    return np.asarray(drone_radius_m / (y * _cos_edge(positions, drone_radius_m)), dtype=np.float64)


def _cos_edge(positions: FloatArray, drone_radius_m: float | FloatArray) -> FloatArray:
    """``cos(theta + alpha)`` by algebra (no trigonometry: exact square roots, and fast):
    ``cos(theta) = y / r``, ``sin(theta) = |(x, z)| / r``, ``sin(alpha) = d_r / r``."""
    x, y, z = positions[..., 0], positions[..., 1], positions[..., 2]
    lateral2 = x * x + z * z
    r2 = lateral2 + y * y
    sin_a2 = np.minimum(np.asarray(drone_radius_m) ** 2 / r2, 1.0)
    cos_edge = (y * np.sqrt(1.0 - sin_a2) - np.sqrt(lateral2) * np.sqrt(sin_a2)) / np.sqrt(r2)
    return np.asarray(np.maximum(cos_edge, 1e-9), dtype=np.float64)
