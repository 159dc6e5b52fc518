"""Tracks drones across frames with stable ids (pure: detections in, tracks out).

Association is greedy nearest-neighbour on the constant-velocity prediction, gated by the
body's size: the drones of the paper fly a few metres per second, a fraction of their own
image per frame at 60 fps. A track is *confirmed* once it has been detected ``confirm_hits``
times and its panel was lit at least once: a dark round blob that never shows an LED (a hole
in the trees) never becomes a drone. A track not detected for ``max_missed`` frames has lost
its drone: it ends, and :attr:`Tracker.lost` says which track, when and where.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

from edge._detect import Detection


@dataclass
class Track:
    """One drone followed across frames (pixels of the frame)."""

    track_id: int
    centre_px: tuple[float, float]
    radius_px: float
    velocity_px: tuple[float, float] = (0.0, 0.0)  # per frame
    first_frame: int = 0
    last_seen: int = 0
    hits: int = 1
    lit_hits: int = 0
    missed: int = 0
    confirmed: bool = False
    detected: bool = True  # detected in the latest frame (else predicted)

    def predicted(self, frames: int = 1) -> tuple[float, float]:
        return (
            self.centre_px[0] + frames * self.velocity_px[0],
            self.centre_px[1] + frames * self.velocity_px[1],
        )


@dataclass(frozen=True)
class TrackLost:
    """A track that lost its drone: not detected for ``missed`` frames."""

    track_id: int
    frame: int
    last_seen: int
    centre_px: tuple[float, float]
    confirmed: bool

    def __str__(self) -> str:
        return (
            f"track {self.track_id} lost its drone at frame {self.frame}: not detected since "
            f"frame {self.last_seen} (last at pixel {self.centre_px[0]:.0f}, "
            f"{self.centre_px[1]:.0f})"
        )


@dataclass
class Tracker:
    """Greedy nearest-neighbour tracker; see the module docstring."""

    max_missed: int = 12
    confirm_hits: int = 2
    gate: float = 1.5  # in body radii, plus the track's speed and 2 px
    smoothing: float = 0.5
    lost: list[TrackLost] = field(default_factory=list)
    _tracks: list[Track] = field(default_factory=list)
    _ids: itertools.count[int] = field(default_factory=lambda: itertools.count(1))

    def __post_init__(self) -> None:
        if self.max_missed < 0 or self.confirm_hits < 1:
            raise ValueError(
                f"need max_missed >= 0 and confirm_hits >= 1, got {self.max_missed!r}, "
                f"{self.confirm_hits!r}"
            )

    @property
    def tracks(self) -> list[Track]:
        """Live tracks, confirmed or not."""
        return list(self._tracks)

    def update(self, detections: list[Detection], frame: int) -> list[Track]:
        """Associate one frame's detections; returns the live confirmed tracks."""
        pairs = []
        for ti, tr in enumerate(self._tracks):
            gap = max(frame - tr.last_seen, 1)
            px, py = tr.predicted(gap)
            speed = math.hypot(*tr.velocity_px) * gap
            limit = self.gate * tr.radius_px + speed + 2.0
            for di, det in enumerate(detections):
                d = math.dist((px, py), det.centre_px)
                size_ok = 0.5 <= det.radius_px / max(tr.radius_px, 1e-6) <= 2.0
                if d <= limit and size_ok:
                    pairs.append((d, ti, di))
        pairs.sort()
        used_t: set[int] = set()
        used_d: set[int] = set()
        for _, ti, di in pairs:
            if ti in used_t or di in used_d:
                continue
            used_t.add(ti)
            used_d.add(di)
            self._hit(self._tracks[ti], detections[di], frame)
        keep: list[Track] = []
        for ti, tr in enumerate(self._tracks):
            if ti not in used_t:
                tr.missed = frame - tr.last_seen
                tr.detected = False
                if tr.missed > self.max_missed:
                    self.lost.append(
                        TrackLost(tr.track_id, frame, tr.last_seen, tr.centre_px, tr.confirmed)
                    )
                    continue
            keep.append(tr)
        for di, det in enumerate(detections):
            if di not in used_d:
                tr = Track(
                    next(self._ids),
                    det.centre_px,
                    det.radius_px,
                    first_frame=frame,
                    last_seen=frame,
                    lit_hits=int(det.lit),
                )
                tr.confirmed = tr.hits >= self.confirm_hits and tr.lit_hits > 0
                keep.append(tr)
        self._tracks = keep
        return [t for t in self._tracks if t.confirmed]

    def _hit(self, tr: Track, det: Detection, frame: int) -> None:
        gap = max(frame - tr.last_seen, 1)
        a = self.smoothing
        vx = (det.centre_px[0] - tr.centre_px[0]) / gap
        vy = (det.centre_px[1] - tr.centre_px[1]) / gap
        tr.velocity_px = (
            a * vx + (1 - a) * tr.velocity_px[0],
            a * vy + (1 - a) * tr.velocity_px[1],
        )
        tr.centre_px = det.centre_px
        tr.radius_px = a * det.radius_px + (1 - a) * tr.radius_px
        tr.last_seen = frame
        tr.hits += 1
        tr.lit_hits += int(det.lit)
        tr.missed = 0
        tr.detected = True
        if tr.hits >= self.confirm_hits and tr.lit_hits > 0:
            tr.confirmed = True
