"""A synthetic ground camera: drones with their LED panels over a sky, trees and street lights.

Frames are numpy ``(height, width, 3)`` uint8 **BGR** (OpenCV's order); LED grids stay in
led_tx's **RGB**. Projection is :class:`flight.camera.Camera`'s pinhole model in the camera
frame (+y optical axis, +x right, +z up).

What is modelled, and why it matters to the receiver:

* the drone body, a dark disk of the drone's radius ``d_r`` (the paper's sphere), with the
  panel array (``PanelLayout.width_m`` x ``height_m``) facing the camera at its centre;
* each LED as an emitting square (``led_fill`` of the pitch) integrated exactly over every
  pixel it covers (separable box overlap, so a 1.7 px panel at 80 m still gets its light);
* exposure: a global shutter open ``exposure_s`` from the frame's start; a symbol change
  inside the exposure blends the two grids by the time each was shown, and ``led_gain``
  (LED radiance over full scale) makes lit LEDs saturate, as they do on a real sensor;
* lens blur (Gaussian) and motion blur along the drone's image velocity during the exposure;
* sensor noise (Gaussian, from a bank of precomputed fields: drawing 6 million normals per
  1080p frame would cost more than the receiver under test);
* a cached background: sky gradient, a tree line with a smooth texture, grass, and street
  lights (warm white lamps with glow, on dark poles) that are bright but are not drones.

Not modelled: rolling shutter, lens distortion, Bayer demosaicing, compression (a video file
written with OpenCV adds the latter for real; see ``edge decode``).
Only the crops around drones are drawn per frame, on a copy of the cached background.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import numpy.typing as npt

from edge._transmit import PanelTransmitter
from flight.camera import Camera, Intrinsics
from led_tx import PanelLayout

BgrFrame = npt.NDArray[np.uint8]
FloatArray = npt.NDArray[np.float64]

DEFAULT_DRONE_RADIUS_M = 0.12  # the planner's default d_r (flight.planner.PlannerParams)


@dataclass(frozen=True)
class RenderSettings:
    """Exposure, optics, noise and scenery of the synthetic camera."""

    fps: float = 60.0
    exposure_s: float = 0.004
    led_gain: float = 8.0
    led_fill: float = 0.6  # emitting side over LED pitch (a 5 mm emitter on an 8 mm pitch)
    lens_blur_px: float = 0.6
    motion_blur: bool = True
    noise_sigma: float = 2.0
    street_lights: int = 4
    seed: int = 0
    drone_radius_m: float = DEFAULT_DRONE_RADIUS_M
    body_bgr: tuple[int, int, int] = (28, 28, 32)
    board_bgr: tuple[int, int, int] = (14, 14, 14)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"fps must be > 0, got {self.fps!r}")
        if not 0 < self.exposure_s <= 1 / self.fps:
            raise ValueError(
                f"exposure_s must be in (0, 1/fps = {1 / self.fps:.4f}] s, got {self.exposure_s!r}"
            )
        for name in ("led_gain", "led_fill", "drone_radius_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.led_fill > 1:
            raise ValueError(f"led_fill must be in (0, 1], got {self.led_fill!r}")
        for name in ("lens_blur_px", "noise_sigma"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.street_lights < 0:
            raise ValueError(f"street_lights must be >= 0, got {self.street_lights!r}")


@dataclass(frozen=True)
class StreetLight:
    """A distractor: lamp centre and radius in pixels (on a pole down to the ground)."""

    col: float
    row: float
    radius_px: float


@dataclass(frozen=True)
class DroneTruth:
    """Ground truth of one drone in one frame (pixels: column, row; boxes x0, y0, x1, y1)."""

    drone_id: int
    centre_px: tuple[float, float]
    body_radius_px: float
    box: tuple[float, float, float, float]
    panel_box: tuple[float, float, float, float]
    distance_m: float
    leds: npt.NDArray[np.uint8]  # (rows, cols, 3) RGB shown at mid-exposure
    in_view: bool  # in front of the camera and the whole body inside the image


@dataclass
class RenderedFrame:
    """A frame and its ground truth."""

    index: int
    time_s: float
    image: BgrFrame
    drones: tuple[DroneTruth, ...]
    street_lights: tuple[StreetLight, ...] = field(default_factory=tuple)


def camera_at(camera: Camera, width_px: int, height_px: int) -> Camera:
    """The same camera delivering frames of another size (e.g. the detector's 640x360)."""
    return replace(camera, intrinsics=camera.intrinsics.scaled(width_px, height_px))


def _overlap(a0: FloatArray, a1: FloatArray, b0: FloatArray, b1: FloatArray) -> FloatArray:
    """Length of the overlap of intervals [a0, a1] and [b0, b1] (broadcast)."""
    return np.asarray(np.clip(np.minimum(a1, b1) - np.maximum(a0, b0), 0.0, None))


class Renderer:
    """Draws drones with their panels into frames of ``camera``.

    Args:
        camera: intrinsics and pose (only the intrinsics and the level horizon are used).
        layout: the drones' panel layout (physical size from ``led_pitch_m``, ``panel_gap_m``).
        settings: exposure, optics, noise and scenery.
    """

    def __init__(
        self,
        camera: Camera,
        layout: PanelLayout | None = None,
        settings: RenderSettings | None = None,
    ) -> None:
        self.camera = camera
        self.layout = layout if layout is not None else PanelLayout()
        self.settings = settings if settings is not None else RenderSettings()
        intr: Intrinsics = camera.intrinsics
        self.width, self.height = intr.width_px, intr.height_px
        rng = np.random.default_rng(self.settings.seed)
        self.street_lights: tuple[StreetLight, ...] = ()
        self._background = self._make_background(rng)
        self._noise = self._make_noise(rng)
        self._rng = rng
        lay = self.layout
        n = lay.panel_size
        cols = np.arange(lay.cols)
        rows = np.arange(lay.rows)
        pitch, step = lay.led_pitch_m, lay.panel_width_m + lay.panel_gap_m
        # LED centres in metres from the array's top-left corner.
        self._led_x = (cols // n) * step + (cols % n + 0.5) * pitch
        self._led_y = (rows // n) * step + (rows % n + 0.5) * pitch

    @property
    def background(self) -> BgrFrame:
        """The cached scenery (read-only)."""
        return self._background

    # -- scenery ----------------------------------------------------------------------------

    def _make_background(self, rng: np.random.Generator) -> BgrFrame:
        h, w = self.height, self.width
        intr = self.camera.intrinsics
        horizon = int(round(intr.cy))
        rows = np.arange(h, dtype=np.float64)[:, None]
        top, low = np.array([235.0, 190.0, 140.0]), np.array([245.0, 228.0, 208.0])
        frac = np.clip(rows / max(horizon, 1), 0, 1)[..., None]
        sky = (top * (1 - frac) + low * frac) * np.ones((1, w, 1))
        # Tree line: a smooth random skyline 2 %..6 % of the focal length above the horizon
        # (trees 8 m tall some 150 m away), textured at low frequency.
        xs = np.linspace(0, 1, w)
        profile = np.zeros(w)
        for k in range(1, 7):
            profile += rng.uniform(0.3, 1.0) / k * np.sin(2 * np.pi * (k * 2 * xs + rng.uniform()))
        profile = (profile - profile.min()) / max(float(np.ptp(profile)), 1e-9)
        tops = horizon - intr.fy * (0.02 + 0.04 * profile)
        small = rng.normal(0, 1, (max(h // 24, 2), max(w // 24, 2), 3))
        texture = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
        trees = np.array([70.0, 112.0, 78.0]) + 14.0 * texture
        grass = np.array([62.0, 128.0, 96.0]) + 8.0 * texture
        img = sky
        tree_mask = (rows >= tops[None, :]) & (rows < horizon)
        img = np.where(tree_mask[..., None], trees, img)
        img = np.where((rows >= horizon)[..., None] * np.ones((1, w, 1), bool), grass, img)
        lights = []
        for _ in range(self.settings.street_lights):
            dist = rng.uniform(30.0, 100.0)
            col = rng.uniform(0.05, 0.95) * w
            row = horizon - intr.fy * 5.0 / dist  # a 6 m lamp seen from 1 m up
            radius = max(1.5, intr.fx_px * 0.25 / dist)
            ground = horizon + intr.fy * 1.0 / dist
            pole = max(1.0, intr.fx_px * 0.12 / dist)
            c0, c1 = int(max(col - pole / 2, 0)), int(min(col + pole / 2 + 1, w))
            img[int(max(row, 0)) : int(min(ground, h)), c0:c1] = (40.0, 42.0, 45.0)
            m = int(6 * radius + 4)
            y0, y1 = int(max(row - m, 0)), int(min(row + m, h))
            x0, x1 = int(max(col - m, 0)), int(min(col + m, w))
            yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float64) + 0.5
            d = np.hypot(xx - col, yy - row)
            core = np.clip(radius + 0.5 - d, 0, 1)[..., None]
            glow = 120.0 * np.exp(-((d / (2.5 * radius)) ** 2))[..., None]
            lamp = np.array([200.0, 238.0, 255.0]) * 1.5
            patch = img[y0:y1, x0:x1]
            img[y0:y1, x0:x1] = patch * (1 - core) + lamp * core + glow * (1 - core)
            lights.append(StreetLight(col, row, radius))
        self.street_lights = tuple(lights)
        out = np.clip(img, 0, 255).astype(np.uint8)
        out.setflags(write=False)
        return out

    def _make_noise(self, rng: np.random.Generator) -> list[tuple[BgrFrame, BgrFrame]]:
        sigma = self.settings.noise_sigma
        if sigma == 0:
            return []
        bank = []
        for _ in range(2):
            n = rng.normal(0, sigma, (self.height + 16, self.width + 16, 3))
            pos = np.clip(np.round(n), 0, 255).astype(np.uint8)
            neg = np.clip(np.round(-n), 0, 255).astype(np.uint8)
            bank.append((pos, neg))
        return bank

    # -- frames -----------------------------------------------------------------------------

    def render(
        self,
        index: int,
        positions: npt.ArrayLike,
        transmitters: Sequence[PanelTransmitter | None],
        drone_ids: Sequence[int] | None = None,
        velocities_mps: npt.ArrayLike | None = None,
    ) -> RenderedFrame:
        """Frame ``index`` (time ``index / fps``) with drones at ``positions`` (N, 3) m.

        ``transmitters[i]`` decides what drone i's panel shows (None: dark panel);
        ``velocities_mps`` (N, 3) drives the motion blur.
        """
        s = self.settings
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        n = len(p)
        if len(transmitters) != n:
            raise ValueError(f"{n} positions but {len(transmitters)} transmitters")
        ids = list(drone_ids) if drone_ids is not None else list(range(1, n + 1))
        vel = (
            np.zeros_like(p)
            if velocities_mps is None
            else np.asarray(velocities_mps, dtype=np.float64).reshape(-1, 3)
        )
        t0 = index / s.fps
        t1 = t0 + s.exposure_s
        img = self._background.copy()
        intr = self.camera.intrinsics
        lay = self.layout
        truths: list[DroneTruth] = []
        order = np.argsort(-p[:, 1])  # far first: nearer drones cover farther ones
        for i in order.tolist():
            pos = p[i]
            tx = transmitters[i]
            rows_cols = (lay.rows, lay.cols, 3)
            shown = tx.grid_at(0.5 * (t0 + t1)) if tx is not None else np.zeros(rows_cols, np.uint8)
            y = float(pos[1])
            if y <= 1e-6:
                continue
            cx = intr.cx + intr.fx_px * pos[0] / y
            cy = intr.cy - intr.fy * pos[2] / y
            rb = intr.fx_px * s.drone_radius_m / y
            pw, ph = intr.fx_px * lay.width_m / y, intr.fy * lay.height_m / y
            box = (cx - rb, cy - rb, cx + rb, cy + rb)
            in_view = box[0] >= 0 and box[1] >= 0 and box[2] <= self.width and box[3] <= self.height
            truths.append(
                DroneTruth(
                    drone_id=ids[i],
                    centre_px=(cx, cy),
                    body_radius_px=rb,
                    box=box,
                    panel_box=(cx - pw / 2, cy - ph / 2, cx + pw / 2, cy + ph / 2),
                    distance_m=float(np.linalg.norm(pos)),
                    leds=shown,
                    in_view=bool(in_view),
                )
            )
            grid = tx.exposed(t0, t1) if tx is not None else np.zeros(rows_cols, dtype=np.float64)
            # Image velocity (px/s) of the centre: derivative of the pinhole projection.
            vx = intr.fx_px * (vel[i, 0] * y - pos[0] * vel[i, 1]) / (y * y)
            vy = -intr.fy * (vel[i, 2] * y - pos[2] * vel[i, 1]) / (y * y)
            self._draw(img, cx, cy, rb, y, grid, (vx * s.exposure_s, vy * s.exposure_s))
        truths.sort(key=lambda d: d.drone_id)
        if self._noise:
            pos_n, neg_n = self._noise[index % len(self._noise)]
            oy, ox = (int(v) for v in self._rng.integers(0, 16, 2))
            h, w = self.height, self.width
            cv2.add(img, pos_n[oy : oy + h, ox : ox + w], dst=img)
            cv2.subtract(img, neg_n[oy : oy + h, ox : ox + w], dst=img)
        return RenderedFrame(index, t0, img, tuple(truths), self.street_lights)

    def _draw(
        self,
        img: BgrFrame,
        cx: float,
        cy: float,
        rb: float,
        depth: float,
        grid_rgb: FloatArray,
        smear_px: tuple[float, float],
    ) -> None:
        s, lay, intr = self.settings, self.layout, self.camera.intrinsics
        smear = math.hypot(*smear_px) if s.motion_blur else 0.0
        margin = rb + 3 + 3 * s.lens_blur_px + smear
        x0, x1 = max(int(math.floor(cx - margin)), 0), min(int(math.ceil(cx + margin)), self.width)
        y0, y1 = max(int(math.floor(cy - margin)), 0), min(int(math.ceil(cy + margin)), self.height)
        if x1 <= x0 or y1 <= y0:
            return
        xs = np.arange(x0, x1, dtype=np.float64)
        ys = np.arange(y0, y1, dtype=np.float64)
        d = np.hypot(xs[None, :] + 0.5 - cx, ys[:, None] + 0.5 - cy)
        cov_body = np.clip(rb + 0.5 - d, 0.0, 1.0)
        sx, sy = intr.fx_px / depth, intr.fy / depth  # px per metre
        left, top = cx - sx * lay.width_m / 2, cy - sy * lay.height_m / 2
        ox = _overlap(xs, xs + 1, np.array(left), np.array(left + sx * lay.width_m))
        oy = _overlap(ys, ys + 1, np.array(top), np.array(top + sy * lay.height_m))
        cov_panel = oy[:, None] * ox[None, :]
        half = 0.5 * s.led_fill * lay.led_pitch_m
        ex0, ex1 = left + sx * (self._led_x - half), left + sx * (self._led_x + half)
        ey0, ey1 = top + sy * (self._led_y - half), top + sy * (self._led_y + half)
        wx = _overlap(ex0[:, None], ex1[:, None], xs[None, :], xs[None, :] + 1)  # (cols, w)
        wy = _overlap(ey0[:, None], ey1[:, None], ys[None, :], ys[None, :] + 1)  # (rows, h)
        gain = s.led_gain
        emit = np.empty((y1 - y0, x1 - x0, 3), dtype=np.float64)
        for c_bgr, c_rgb in ((0, 2), (1, 1), (2, 0)):
            emit[..., c_bgr] = gain * (wy.T @ grid_rgb[..., c_rgb] @ wx)
        body = np.asarray(s.body_bgr, dtype=np.float64)
        board = np.asarray(s.board_bgr, dtype=np.float64)
        alpha = np.maximum(cov_body, cov_panel)
        layer = (cov_body * (1 - cov_panel))[..., None] * body + cov_panel[..., None] * board + emit
        if s.lens_blur_px > 0:
            layer = np.asarray(cv2.GaussianBlur(layer, (0, 0), s.lens_blur_px), dtype=np.float64)
            alpha = np.asarray(cv2.GaussianBlur(alpha, (0, 0), s.lens_blur_px), dtype=np.float64)
        if smear > 0.5:
            kernel = _line_kernel(*smear_px)
            layer = np.asarray(cv2.filter2D(layer, -1, kernel), dtype=np.float64)
            alpha = np.asarray(cv2.filter2D(alpha, -1, kernel), dtype=np.float64)
        bg = img[y0:y1, x0:x1].astype(np.float64)
        out = bg * (1 - alpha[..., None]) + layer
        img[y0:y1, x0:x1] = np.clip(out, 0, 255).astype(np.uint8)


def _line_kernel(dx: float, dy: float) -> FloatArray:
    """A normalised kernel smearing along the segment (dx, dy) px centred on the origin."""
    half = int(math.ceil(max(abs(dx), abs(dy)) / 2)) + 1
    k = np.zeros((2 * half + 1, 2 * half + 1))
    steps = max(2, int(math.ceil(2 * math.hypot(dx, dy))))
    for t in np.linspace(-0.5, 0.5, steps):
        k[int(round(half + t * dy)), int(round(half + t * dx))] += 1.0
    return np.asarray(k / k.sum())
