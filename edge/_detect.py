"""Drone detectors: the :class:`Detector` interface, a weight-free blob detector, an ONNX hook.

Frames are ``(height, width, 3)`` uint8 BGR. A :class:`Detection` gives the drone body's
centre and radius in that frame's pixels (columns, rows; continuous coordinates, pixel ``i``
spans ``[i, i + 1)``) and whether its panel is lit.

:class:`BlobDetector` needs no trained weights. It looks, on a frame shrunk to about the
paper's 640x360, for small dark blobs (the drone body against sky or trees: a morphological
black-hat on a min-pooled grey image, so a 4 px body at 80 m survives the shrink) and small
bright blobs (lit LEDs: a top-hat on the max-pooled brightest channel). Each candidate is then
checked at full resolution: a round dark body (filled area over its enclosing circle), darker
than its surroundings by ``dark_contrast``, of a plausible size; the panel square then sits at
its centre with the size the physical layout gives (``panel width / body diameter``), and
``lit`` says whether any LED in it shines. A street light is bright but has no dark round body
around it (its pole is a thin line), so it is refused.

:class:`OnnxDetector` is the way to plug in a trained model, such as the paper's YOLOv3 (we do
not have its 8000 training pictures): a YOLO exported to ONNX, run by onnxruntime.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from edge._render import DEFAULT_DRONE_RADIUS_M
from edge._yuv import Frame, region, to_bgr
from led_tx import PanelLayout

BgrFrame = npt.NDArray[np.uint8]


class DetectorError(RuntimeError):
    """A detector that cannot run (missing package or model file), with what to do."""


@dataclass(frozen=True)
class Detection:
    """One drone found in a frame (pixels of that frame)."""

    centre_px: tuple[float, float]
    radius_px: float
    lit: bool
    score: float

    @property
    def box(self) -> tuple[float, float, float, float]:
        """The body's box (x0, y0, x1, y1)."""
        (c, r), rad = self.centre_px, self.radius_px
        return (c - rad, r - rad, c + rad, r + rad)


class Detector(ABC):
    """Finds drones in one frame. Implementations must not keep state between frames."""

    reads_i420: bool = False
    """It takes :class:`edge._yuv.I420Frame` frames as well as BGR ones. A detector that
    leaves this False is given BGR frames only (the receiver converts an I420 frame whole)."""

    @abstractmethod
    def detect(self, frame: Frame) -> list[Detection]:
        """Drones in ``frame`` ((H, W, 3) uint8 BGR, or an I420 frame if :attr:`reads_i420`);
        an empty list when there are none."""

    def detect_regions(
        self, frame: Frame, boxes: list[tuple[int, int, int, int]]
    ) -> list[Detection] | None:
        """Drones whose centres lie in ``boxes`` ((x0, y0, x1, y1) pixels), looked for there
        only; None when this detector can only look at the whole frame (the default)."""
        return None


@dataclass(frozen=True)
class BlobParams:
    """Tuning of :class:`BlobDetector` (pixels of the full-resolution frame)."""

    detect_width: int = 640
    candidate_contrast: float = 100.0
    dark_contrast: float = 40.0
    bright_contrast: float = 60.0
    min_radius_px: float = 1.0
    max_radius_px: float = 64.0
    min_fill: float = 0.5
    max_candidates: int = 64

    def __post_init__(self) -> None:
        if self.detect_width < 32:
            raise ValueError(f"detect_width must be >= 32 px, got {self.detect_width!r}")
        if not 0 < self.min_radius_px < self.max_radius_px:
            raise ValueError(
                "need 0 < min_radius_px < max_radius_px, got "
                f"{self.min_radius_px!r}, {self.max_radius_px!r}"
            )
        if not 0 < self.min_fill <= 1:
            raise ValueError(f"min_fill must be in (0, 1], got {self.min_fill!r}")


def panel_ratio(layout: PanelLayout, drone_radius_m: float) -> tuple[float, float]:
    """Panel width and height over the body's diameter (the drone is a sphere of ``d_r``)."""
    if not drone_radius_m > 0:
        raise ValueError(f"drone_radius_m must be > 0, got {drone_radius_m!r}")
    return layout.width_m / (2 * drone_radius_m), layout.height_m / (2 * drone_radius_m)


class BlobDetector(Detector):
    """Dark round bodies with (or, while the panel is dark, without) lit LEDs; no weights."""

    def __init__(
        self,
        layout: PanelLayout | None = None,
        drone_radius_m: float = DEFAULT_DRONE_RADIUS_M,
        params: BlobParams | None = None,
    ) -> None:
        self.layout = layout if layout is not None else PanelLayout()
        self.params = params if params is not None else BlobParams()
        self.panel_ratio = panel_ratio(self.layout, drone_radius_m)

    reads_i420 = True

    def detect(self, frame: Frame) -> list[Detection]:
        frame = to_bgr(frame)
        p = self.params
        h, w = frame.shape[:2]
        f = max(1, math.ceil(w / p.detect_width))
        gray: BgrFrame = np.asarray(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY), dtype=np.uint8)
        if f > 1:
            # Min- and max-pooling before the shrink keep a 4 px drone at 80 m.
            pool = np.ones((f, f), np.uint8)
            size = (w // f, h // f)
            small_dark = cv2.resize(cv2.erode(gray, pool), size, interpolation=cv2.INTER_NEAREST)
            small_rgb = cv2.resize(cv2.dilate(frame, pool), size, interpolation=cv2.INTER_NEAREST)
        else:
            small_dark, small_rgb = gray, frame
        b, g, r = cv2.split(small_rgb)
        small_lit = cv2.max(cv2.max(b, g), r)
        k = 2 * math.ceil(p.max_radius_px / f) + 3
        kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
        dark = cv2.morphologyEx(small_dark, cv2.MORPH_BLACKHAT, kernel)
        lit = cv2.morphologyEx(small_lit, cv2.MORPH_TOPHAT, kernel)
        # Only bodies against the sky pass the high candidate contrast: a tree line thinner than
        # the kernel is a dark feature too (sky minus trees, about 115 here). Against trees a
        # drone is found by its lit LEDs.
        lit_mask = (lit > p.bright_contrast).astype(np.uint8)
        nl, lit_labels, lit_stats, _ = cv2.connectedComponentsWithStats(lit_mask, connectivity=8)
        # Lit blobs larger than any panel are sky between trees and lamps, not LEDs.
        panel_max = 2 * max(self.panel_ratio) * p.max_radius_px / f + 2
        small_lit_blob = np.zeros(nl, dtype=bool)
        small_lit_blob[1:] = lit_stats[1:, 2:4].max(axis=1) <= panel_max
        mask = ((dark > p.candidate_contrast) | small_lit_blob[lit_labels]).astype(np.uint8)
        mask = np.asarray(cv2.dilate(mask, np.ones((3, 3), np.uint8)), dtype=np.uint8)
        n, _, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        found: list[Detection] = []
        order = np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1
        for j in order[: p.max_candidates].tolist():
            x, y, bw, bh = (int(v) for v in stats[j, :4])
            if max(bw, bh) * f > 4 * p.max_radius_px + 4 * f or max(bw, bh) > 3 * min(bw, bh) + 2:
                # Larger than a few drones, or a line: poles, tree edges. Two or three drones
                # close together in the image shrink to one candidate; they are split below.
                continue
            found.extend(self._verify(frame, gray, x * f, y * f, (x + bw) * f, (y + bh) * f))
        return _suppress(found)

    def detect_regions(
        self, frame: Frame, boxes: list[tuple[int, int, int, int]]
    ) -> list[Detection]:
        """The full-resolution check of :meth:`detect` run on each box alone (the region a
        tracker predicts a drone in), without the shrunk whole-frame search: a body found in
        a box is the one :meth:`detect` finds from a candidate of that box. Boxes are clipped
        to the frame; an empty one finds nothing."""
        h, w = frame.shape[:2]
        found: list[Detection] = []
        for x0, y0, x1, y1 in boxes:
            x0, y0, x1, y1 = max(int(x0), 0), max(int(y0), 0), min(int(x1), w), min(int(y1), h)
            if x1 > x0 and y1 > y0:
                found.extend(self._verify(frame, None, x0, y0, x1, y1))
        return _suppress(found)

    def _verify(
        self, frame: Frame, gray: BgrFrame | None, x0: int, y0: int, x1: int, y1: int
    ) -> list[Detection]:
        """Bodies whose centres lie in the box; ``gray`` is the frame's grey image, or None to
        convert only the crop (the same pixels: the conversion is per pixel)."""
        p = self.params
        h, w = frame.shape[:2]
        pad = max(4, (max(x1 - x0, y1 - y0)) // 2 + 2)
        cx0, cy0 = max(x0 - pad, 0), max(y0 - pad, 0)
        cx1, cy1 = min(x1 + pad, w), min(y1 + pad, h)
        crop = region(frame, cy0, cy1, cx0, cx1)
        if gray is None:
            g = np.asarray(cv2.cvtColor(crop, cv2.COLOR_BGR2GRAY), dtype=np.uint8)
        else:
            g = gray[cy0:cy1, cx0:cx1]
        if g.size < 9:
            return []
        border = np.concatenate([g[0], g[-1], g[:, 0], g[:, -1]])
        bg = float(_median(border))
        ring = np.concatenate([crop[0], crop[-1], crop[:, 0], crop[:, -1]])
        sky = _median(ring)  # per channel, what surrounds the drone
        body = float(g.min())
        if bg - body < p.dark_contrast:
            return []
        # Cut near the body's level, not half-way to the sky: trees stay outside the body.
        dark = (g < min(0.5 * (bg + body), body + 50.0)).astype(np.uint8)
        n, labels, stats, cents = cv2.connectedComponentsWithStats(dark, connectivity=8)
        out: list[Detection] = []
        # Every dark body whose centre lies in the candidate's box: a candidate may hold
        # several drones close together; bodies of neighbours reaching into the crop belong
        # to their own candidates.
        for j in range(1, min(n, 1 + p.max_candidates)):
            cx, cy = cents[j]
            if not (x0 - cx0 - 1 <= cx <= x1 - cx0 + 1 and y0 - cy0 - 1 <= cy <= y1 - cy0 + 1):
                continue
            if stats[j, cv2.CC_STAT_AREA] < 2:
                continue
            # The component's own box and a pixel of background round it, not the whole
            # crop: a near drone's crop is ten times its body, and every array below with it.
            bx, by, bw, bh = (int(v) for v in stats[j, :4])
            sx0, sy0 = max(bx - 1, 0), max(by - 1, 0)
            sub = labels[sy0 : by + bh + 1, sx0 : bx + bw + 1] == j
            det = self._body(frame, sub, (sx0, sy0), cx0, cy0, bg, body, sky)
            if det is not None:
                out.append(det)
        return out

    def _body(
        self,
        frame: Frame,
        component: npt.NDArray[np.bool_],
        at: tuple[int, int],
        ox: int,
        oy: int,
        bg: float,
        body: float,
        sky: npt.NDArray[np.float64],
    ) -> Detection | None:
        """The detection of one dark component, given as a window of the crop at ``at`` (x, y)
        holding it and background round it; the crop lies at ``ox``, ``oy`` in the frame."""
        p = self.params
        comp = component.astype(np.uint8)
        sx, sy = at
        # The contour in crop coordinates (offset), so that it, its enclosing circle and its
        # box are exactly those of the whole crop's component.
        contours, _ = cv2.findContours(
            comp, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE, offset=(sx, sy)
        )
        if not contours:
            return None
        contour = max(contours, key=len)
        filled = np.zeros_like(comp)
        cv2.drawContours(filled, [contour], -1, 1, thickness=-1, offset=(-sx, -sy))
        area = float(filled.sum())
        (_, _), r_enc = cv2.minEnclosingCircle(contour)
        radius = math.sqrt(area / math.pi)
        if not p.min_radius_px <= radius <= p.max_radius_px:
            return None
        fill = area / (math.pi * (r_enc + 0.5) ** 2)
        bx, by, bw, bh = cv2.boundingRect(contour)
        if fill < p.min_fill or max(bw, bh) > 1.8 * min(bw, bh) + 1:
            return None
        m = cv2.moments(filled, binaryImage=True)
        # First moments back in crop coordinates: sums of whole pixel coordinates, exact in
        # float64, so the centre is the whole crop's to the bit.
        m00 = m["m00"]
        col = ox + (m["m10"] + sx * m00) / m00 + 0.5
        row = oy + (m["m01"] + sy * m00) / m00 + 0.5
        rw, rh = self.panel_ratio
        half_w, half_h = max(rw * radius, 0.5), max(rh * radius, 0.5)
        hgt, wid = frame.shape[:2]
        px0, px1 = max(int(col - half_w), 0), min(int(math.ceil(col + half_w)), wid)
        py0, py1 = max(int(row - half_h), 0), min(int(math.ceil(row + half_h)), hgt)
        lit = False
        if px1 > px0 and py1 > py0:
            # Each colour's brightest pixel (rows reduced first: the view's fast axis order).
            panel = region(frame, py0, py1, px0, px1)
            brightest = panel.max(axis=0).max(axis=0).astype(np.float64)
            # Brighter than the body and, in some colour, than the surroundings: a sky pixel
            # caught in the panel square of a tiny body is not a lit LED.
            lit = bool(
                (brightest.max() - body > p.bright_contrast)
                and (brightest - sky > p.bright_contrast / 2).any()
            )
        score = fill * min(1.0, (bg - body) / 100.0)
        return Detection((col, row), radius, lit, score)


def _median(values: npt.NDArray[np.uint8]) -> npt.NDArray[np.float64]:
    """``np.median(values, axis=0)`` to the bit, for the small uint8 arrays of every frame's
    every drone without its wrapper's cost (a third of the call)."""
    s = np.sort(values, axis=0)
    k = s.shape[0] // 2
    if s.shape[0] % 2:
        return np.asarray(s[k], dtype=np.float64)
    return np.asarray((s[k - 1].astype(np.float64) + s[k]) / 2, dtype=np.float64)


def _suppress(found: list[Detection]) -> list[Detection]:
    """Keep the best of detections whose centres lie inside one another's body."""
    kept: list[Detection] = []
    for det in sorted(found, key=lambda d: -d.score):
        if all(
            math.dist(det.centre_px, k.centre_px) > max(det.radius_px, k.radius_px) for k in kept
        ):
            kept.append(det)
    return kept


class OnnxDetector(Detector):
    """A trained YOLO-style detector exported to ONNX, run on the CPU by onnxruntime.

    The model takes one ``(1, 3, S, S)`` float32 RGB image in 0..1 (letterboxed; ``S`` from the
    model's input shape, 640 by default) and returns either YOLOv3/v5 rows ``(1, N, 5 + C)``
    (cx, cy, w, h, objectness, class scores) or YOLOv8 columns ``(1, 4 + C, N)``. Boxes of
    class ``drone_class`` above ``confidence`` become detections (after non-maximum
    suppression); the body radius is half the box's mean side. ``lit`` is True: a trained
    model does not say, and the tracker then trusts its boxes.

    Not exercised here beyond its errors: no model ships with the project and none is
    downloaded (the paper's YOLOv3 weights are not public).

    Raises:
        DetectorError: the model file is missing, or onnxruntime is not installed.
    """

    def __init__(
        self,
        model_path: str | Path,
        confidence: float = 0.25,
        drone_class: int = 0,
        nms_iou: float = 0.45,
    ) -> None:
        path = Path(model_path)
        if not path.is_file():
            raise DetectorError(
                f"ONNX model {str(path)!r} not found: export a trained YOLO to ONNX (e.g. "
                "`yolo export format=onnx`) and pass its path"
            )
        try:
            import onnxruntime  # type: ignore[import-not-found,unused-ignore]
        except ImportError:
            raise DetectorError(
                "OnnxDetector needs onnxruntime, which is not installed: "
                "`pip install onnxruntime` (or use BlobDetector, which needs no weights)"
            ) from None
        if not 0 < confidence < 1:
            raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
        self.session: Any = onnxruntime.InferenceSession(
            str(path), providers=["CPUExecutionProvider"]
        )
        inp = self.session.get_inputs()[0]
        self.input_name: str = inp.name
        side = inp.shape[-1]
        self.size = side if isinstance(side, int) else 640
        self.confidence = confidence
        self.drone_class = drone_class
        self.nms_iou = nms_iou

    def detect(self, frame: Frame) -> list[Detection]:
        frame = to_bgr(frame)
        h, w = frame.shape[:2]
        scale = self.size / max(h, w)
        nw, nh = round(w * scale), round(h * scale)
        canvas = np.full((self.size, self.size, 3), 114, dtype=np.uint8)
        canvas[:nh, :nw] = cv2.resize(frame, (nw, nh), interpolation=cv2.INTER_AREA)
        blob = cv2.cvtColor(canvas, cv2.COLOR_BGR2RGB).transpose(2, 0, 1)[None]
        out = np.asarray(
            self.session.run(None, {self.input_name: blob.astype(np.float32) / 255})[0]
        )
        rows = out[0]
        if rows.shape[0] < rows.shape[1] and rows.shape[0] <= 84:  # YOLOv8: (4 + C, N)
            rows = rows.T
            scores = rows[:, 4:]
        else:  # YOLOv3/v5: objectness times class score
            scores = rows[:, 5:] * rows[:, 4:5]
        if scores.shape[1] <= self.drone_class:
            raise DetectorError(
                f"model gives {scores.shape[1]} classes, drone_class {self.drone_class} is not one"
            )
        conf = scores[:, self.drone_class]
        keep = conf >= self.confidence
        boxes = rows[keep, :4] / scale
        conf = conf[keep]
        rects = [
            [float(cx - bw / 2), float(cy - bh / 2), float(bw), float(bh)]
            for cx, cy, bw, bh in boxes
        ]
        idx = cv2.dnn.NMSBoxes(rects, conf.tolist(), self.confidence, self.nms_iou)
        found = []
        for i in np.asarray(idx).reshape(-1).tolist():
            cx, cy, bw, bh = (float(v) for v in boxes[i])
            found.append(Detection((cx, cy), (bw + bh) / 4, True, float(conf[i])))
        return found
