"""The edge-server receiver: detect, track, crop, sample the LEDs, decode (pure: frames in).

Per camera frame (``(H, W, 3)`` uint8 BGR, from a file or the synthetic camera):

1. check the frame (type, dtype, shape, the stream's size); a bad one is refused, counted in
   :attr:`ReceiverStats.refused` by reason, and never reaches the decoders;
2. detect the drones (:class:`edge.Detector`) and track them (:class:`edge.Tracker`), so each
   drone keeps one decoder across frames. Detection is track-guided: the whole frame is
   searched every ``full_detect_every`` frames (and on the first); in between, only the
   region each live track predicts its drone in (its box grown by its speed and the frames
   it has been missed) is checked at full resolution, which at 4K is a few percent of the
   pixels. A drone entering the picture is therefore found within ``full_detect_every``
   frames; a detector that cannot look at regions (:meth:`edge.Detector.detect_regions`
   None, e.g. :class:`edge.OnnxDetector`) searches every frame. With ``background_search``
   the whole-frame search runs in a worker process (:mod:`edge._search`: the other core),
   so no frame waits for it (but the stream's first, which has no track to publish): its
   detections, of the frame it was given, join a later frame as extra regions to check
   there, and at most one search is in flight (a search falling due while the worker is
   busy waits for it, counted, never queued);
3. for each confirmed track, crop its panel: a square at the body's centre whose size is the
   physical ``panel width / body diameter`` ratio times the body's measured diameter;
4. sample the cells at the finest grid the crop resolves (LEDs, panels, or the whole array),
   a cell being on per colour channel above the threshold its pilots give (on pilot and off
   pilot of the multi-cell layouts), or ``contrast`` above the body's black level;
5. align symbols: with the pilot modulation, a frame missing from the stream (refused, or a
   gap in the indices) is filled with the track's previous sample so the WHOLE layout's run
   lengths keep their timing, and the multi-cell layouts align by the symbol counter in their
   pilots (the led_tx Demodulator drops repeats and counts misses); with the NRZ modulation
   the missing frames are fed as None and the decoder recovers the symbol timing itself;
6. decode with the track's demodulator (:class:`led_tx.Demodulator` or
   :class:`led_tx.NrzDemodulator`), which returns only messages whose CRC-32 is good and
   counts everything it drops.

The panels are taken as seen upright (a level camera, panels mounted facing it); a receiver
for rotated mounts would run :func:`led_tx.find_orientation` on a track's first samples.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from edge._detect import BlobDetector, Detection, Detector, panel_ratio
from edge._render import DEFAULT_DRONE_RADIUS_M
from edge._search import SearchWorker
from edge._track import Track, Tracker, TrackLost
from edge._yuv import Frame, I420Frame, region
from led_tx import CellLayout, Keying, Modulation, PanelLayout, cells_to_grid, make_demodulator
from led_tx.modulations import AnyDemodulator
from led_tx.pilot import DemodStats, symbol_map

BgrFrame = npt.NDArray[np.uint8]
Grid = npt.NDArray[np.uint8]


@dataclass
class ReceiverStats:
    """What the receiver saw; every refused frame is counted by reason."""

    frames: int = 0
    refused: Counter[str] = field(default_factory=Counter)
    empty_frames: int = 0  # accepted frames with no confirmed drone (not an error)
    detections: int = 0
    full_detections: int = 0  # frames searched whole (the others: the tracks' regions only)
    # Background search only: frames at which a whole-frame search was due while the worker
    # was still busy with the previous one (the machine is behind), searches that raised,
    # and how many frames later the latest search's result joined the tracks.
    full_detect_overdue: int = 0
    full_detect_failures: int = 0
    full_detect_lag_frames: int = 0
    filled_frames: int = 0  # samples repeated for frames missing from the stream
    messages: int = 0

    @property
    def refused_frames(self) -> int:
        return sum(self.refused.values())


@dataclass
class TrackReport:
    """One drone track: the messages it received and its decoder's statistics."""

    track_id: int
    first_frame: int
    last_frame: int
    messages: list[tuple[int, bytes]] = field(default_factory=list)  # (frame, payload)
    demod: DemodStats = field(default_factory=DemodStats)
    samples: int = 0
    lost: TrackLost | None = None

    @property
    def good_bits(self) -> int:
        return 8 * sum(len(p) for _, p in self.messages)


@dataclass(frozen=True)
class FrameResult:
    """The outcome of one frame: refused or not, drones followed, messages completed."""

    index: int
    refused: str | None
    detections: tuple[Detection, ...] = ()
    tracks: tuple[Track, ...] = ()
    messages: tuple[tuple[int, bytes], ...] = ()  # (track id, payload)
    grids: dict[int, Grid] = field(default_factory=dict)  # track id -> sampled LED grid


_CENTRE: npt.NDArray[np.float64] = np.array([0.5])
_MAX_FILL = 32


DEFAULT_FULL_DETECT_EVERY = 6
"""Frames between whole-frame searches of a track-guided :class:`Receiver` (0.1 s at 60 fps;
the tracker keeps a missed track 12 frames)."""

_MAX_GAP_NRZ = 256  # frames of a gap the NRZ decoder is told about one by one


@dataclass
class _TrackState:
    report: TrackReport
    demod: AnyDemodulator
    last_index: int
    last_grid: Grid


class Receiver:
    """Decodes every drone's panel in a stream of frames; see the module docstring.

    Args:
        frame_size: (width, height) the frames must have; None: the first accepted frame
            fixes it.
        detector: finds drones per frame (default :class:`BlobDetector`).
        tracker: follows them (default :class:`Tracker`).
        layout: the drones' panel layout.
        keying: the keying the transmitters use (led_tx configuration shared with them).
        samples_per_symbol: camera frames per symbol (60 fps / 30 symbols/s = 2).
        drone_radius_m: the drone's radius ``d_r`` (fixes the panel's size in the body).
        contrast: grey levels above the body's black level for a channel to be on, where no
            pilot gives a threshold (always, with the NRZ modulation: it has no pilots).
        modulation: the transmitters' modulation (led_tx configuration shared with them):
            ``PILOT`` (pilots and counter) or ``NRZ`` (timing recovered from transitions).
        record_symbols: keep ``(track id, frame index, grid)`` of every symbol the NRZ
            decoders read in :attr:`symbol_log` (for bit error rates); drain it as you go.
        full_detect_every: search the whole frame every this many frames, only the tracks'
            regions in between (1: the whole frame every frame, as before track guidance).
        background_search: run the whole-frame search in a worker process off the frame
            path (see the module docstring; a detector without regions searches inline
            anyway; the detector must be picklable). :meth:`close` ends the worker.
    """

    def __init__(  # noqa: PLR0913 - the receiver's settings, each with a default (the CLI's options)
        self,
        frame_size: tuple[int, int] | None = None,
        detector: Detector | None = None,
        tracker: Tracker | None = None,
        layout: PanelLayout | None = None,
        keying: Keying = Keying.OOK,
        samples_per_symbol: float = 2.0,
        drone_radius_m: float = DEFAULT_DRONE_RADIUS_M,
        contrast: float = 60.0,
        modulation: Modulation = Modulation.PILOT,
        record_symbols: bool = False,
        full_detect_every: int = DEFAULT_FULL_DETECT_EVERY,
        background_search: bool = False,
    ) -> None:
        if frame_size is not None and not (
            len(frame_size) == 2 and all(isinstance(v, int) and v > 0 for v in frame_size)
        ):
            raise ValueError(
                f"frame_size must be (width, height) in pixels > 0, got {frame_size!r}"
            )
        if isinstance(full_detect_every, bool) or not (
            isinstance(full_detect_every, int) and 1 <= full_detect_every <= 1000
        ):
            raise ValueError(
                f"full_detect_every must be an integer from 1 to 1000 frames, got "
                f"{full_detect_every!r}"
            )
        self.full_detect_every = full_detect_every
        self._last_full: int | None = None
        self.background_search = bool(background_search)
        self._worker: SearchWorker | None = None
        self._pending_index = 0
        self.frame_size = frame_size
        self.layout = layout if layout is not None else PanelLayout()
        self.detector = (
            detector if detector is not None else BlobDetector(self.layout, drone_radius_m)
        )
        self.tracker = tracker if tracker is not None else Tracker()
        self.keying = Keying(keying)
        self.samples_per_symbol = samples_per_symbol
        self.contrast = float(contrast)
        self.modulation = Modulation(modulation)
        self.record_symbols = record_symbols
        self.symbol_log: list[tuple[int, int, Grid]] = []
        self.stats = ReceiverStats()
        self._ratio = panel_ratio(self.layout, drone_radius_m)
        self._states: dict[int, _TrackState] = {}
        self._ended: list[TrackReport] = []
        self._next_index = 0
        self._lost_seen = 0
        lay = self.layout
        self._panel_map = symbol_map(CellLayout.PANELS, lay)
        self._led_map = symbol_map(CellLayout.LEDS, lay)
        n = lay.panel_size
        step = lay.panel_width_m + lay.panel_gap_m
        cols, rows = np.arange(lay.cols), np.arange(lay.rows)
        # LED and panel centres as fractions of the array's width and height.
        self._led_u: npt.NDArray[np.float64] = (
            np.asarray((cols // n) * step + (cols % n + 0.5) * lay.led_pitch_m) / lay.width_m
        )
        self._led_v: npt.NDArray[np.float64] = (
            np.asarray((rows // n) * step + (rows % n + 0.5) * lay.led_pitch_m) / lay.height_m
        )
        self._panel_u: npt.NDArray[np.float64] = (
            np.asarray(np.arange(lay.panel_cols) * step + lay.panel_width_m / 2) / lay.width_m
        )
        self._panel_v: npt.NDArray[np.float64] = (
            np.asarray(np.arange(lay.panel_rows) * step + lay.panel_width_m / 2) / lay.height_m
        )
        if self.background_search and (
            self.detector.detect_regions(np.zeros((16, 16, 3), np.uint8), []) is None
        ):
            self.background_search = False  # it searches every frame whole anyway
        if self.background_search and frame_size is not None:
            self._start_worker(frame_size)

    # -- frames -----------------------------------------------------------------------------

    def _check(self, frame: object, index: int) -> tuple[str, str] | None:
        """(reason counted in stats.refused, message) for a frame to refuse, else None."""
        if isinstance(frame, I420Frame):
            return self._check_size(frame.width, frame.height, index)
        if not isinstance(frame, np.ndarray):
            return "not an image", f"frame {index} is a {type(frame).__name__}, not a numpy image"
        if frame.dtype != np.uint8:
            return (
                "not uint8",
                f"frame {index} has dtype {frame.dtype}, a uint8 BGR image is needed",
            )
        if frame.ndim != 3 or frame.shape[2] != 3:
            return (
                "not (height, width, 3)",
                f"frame {index} has shape {frame.shape}, (height, width, 3) BGR is needed",
            )
        return self._check_size(frame.shape[1], frame.shape[0], index)

    def _check_size(self, w: int, h: int, index: int) -> tuple[str, str] | None:
        if h < 16 or w < 16:
            return "smaller than 16x16", f"frame {index} is {w}x{h}, at least 16x16 is needed"
        if self.frame_size is not None and (w, h) != self.frame_size:
            fw, fh = self.frame_size
            return (
                f"{w}x{h}, not {fw}x{fh}",
                f"frame {index} is {w}x{h}, the stream's frames are {fw}x{fh}",
            )
        return None

    def process(self, frame: object, index: int | None = None) -> FrameResult:
        """Run one frame; ``index`` is its frame number (default: the next one).

        Never raises on a bad frame: it is refused and counted (see :attr:`stats`).
        """
        idx = self._next_index if index is None else int(index)
        self._next_index = idx + 1
        self.stats.frames += 1
        refused = self._check(frame, idx)
        if refused is not None:
            self.stats.refused[refused[0]] += 1
            return FrameResult(idx, refused[1])
        img: Frame
        if isinstance(frame, I420Frame):
            # Converted where it is read (edge._yuv), unless the detector reads BGR only.
            img = frame if self.detector.reads_i420 else frame.bgr()
        else:
            assert isinstance(frame, np.ndarray)
            img = np.ascontiguousarray(frame)  # OpenCV refuses strided views
        if self.frame_size is None:
            self.frame_size = (img.shape[1], img.shape[0])
        try:
            detections = self._detect(img, idx)
        except Exception as e:
            # A plugged-in detector (an ONNX model) failing on one frame costs that frame only.
            self.stats.refused["detector failed"] += 1
            return FrameResult(idx, f"frame {idx}: the detector failed: {e}")
        self.stats.detections += len(detections)
        tracks = self.tracker.update(detections, idx)
        self._end_lost()
        if not tracks:
            self.stats.empty_frames += 1
        messages: list[tuple[int, bytes]] = []
        grids: dict[int, Grid] = {}
        for tr in tracks:
            centre = tr.centre_px if tr.detected else tr.predicted(idx - tr.last_seen)
            grid = self.sample(img, centre, tr.radius_px)
            grids[tr.track_id] = grid
            st = self._states.get(tr.track_id)
            if st is None:
                demod = self._demodulator(tr.track_id, idx)
                st = _TrackState(
                    TrackReport(tr.track_id, idx, idx, demod=demod.stats), demod, idx, grid
                )
                self._states[tr.track_id] = st
            elif idx - st.last_index > 1 and self.modulation is Modulation.NRZ:
                # The NRZ decoder keeps its timing through frames it is told are missing.
                gap = min(idx - st.last_index - 1, _MAX_GAP_NRZ)
                self.stats.filled_frames += gap
                self._feed(st, [None] * gap, idx, messages, tr.track_id)
            elif idx - st.last_index > 1:
                # Past _MAX_FILL frames the WHOLE decoder has gone idle anyway (8 symbols).
                gap = min(idx - st.last_index - 1, _MAX_FILL)
                self.stats.filled_frames += gap
                self._feed(st, [st.last_grid] * gap, idx, messages, tr.track_id)
            self._feed(st, [grid], idx, messages, tr.track_id)
            st.last_index, st.last_grid = idx, grid
            st.report.last_frame = idx
        return FrameResult(idx, None, tuple(detections), tuple(tracks), tuple(messages), grids)

    def _detect(self, img: Frame, idx: int) -> list[Detection]:
        """The whole frame's detections, or only those in the live tracks' regions."""
        last = self._last_full
        due = last is None or idx - last >= self.full_detect_every or idx < last
        if self.background_search and last is not None:
            # The stream's first frame is searched here: no track exists yet, so nothing waits
            # to be published, and the drones become tracks at once instead of a search later.
            found = self._detect_background(img, idx, due)
            if found is not None:
                return found
        elif not due:
            found = self.detector.detect_regions(img, self.regions(idx))
            if found is not None:
                return found
        self._last_full = idx
        self.stats.full_detections += 1
        return self.detector.detect(img)

    def _detect_background(self, img: Frame, idx: int, due: bool) -> list[Detection] | None:
        """The tracks' regions and those of the latest finished background search, checked in
        this frame; the next search handed to the worker when one is due and it is free. None
        for a detector that cannot look at regions (it searches this frame inline)."""
        extra: list[tuple[int, int, int, int]] = []
        worker = self._worker
        if worker is not None and worker.done():
            lag = idx - self._pending_index
            self.stats.full_detect_lag_frames = lag
            try:
                extra = self._joining_regions(worker.result(), lag, idx)
            except Exception:
                # A failed search costs that search only: the next one falls due at once.
                self.stats.full_detect_failures += 1
                self._last_full = None
                due = True
        found = self.detector.detect_regions(img, self.regions(idx) + extra)
        if found is None:
            return None
        if due:
            if self._worker is None:
                self._worker = self._start_worker((img.shape[1], img.shape[0]))
            if not self._worker.busy:
                try:
                    self._worker.submit(img)
                except RuntimeError:
                    # The worker died (killed, out of memory): search inline from now on.
                    self.stats.full_detect_failures += 1
                    self.close()
                    self.background_search = False
                    return None
                self._pending_index = idx
                self._last_full = idx
                self.stats.full_detections += 1
            else:
                self.stats.full_detect_overdue += 1
        return found

    def _joining_regions(
        self, detections: list[Detection], lag: int, idx: int
    ) -> list[tuple[int, int, int, int]]:
        """Boxes at frame ``idx`` for a search's detections made ``lag`` frames earlier that no
        live track's region holds: each body may have moved the tracker's gate (1.5 radii and
        2 px) per frame since, so a new drone becomes a track in this frame's own pixels."""
        covered = self.regions(idx)
        gate = self.tracker.gate
        out = []
        for det in detections:
            cx, cy = det.centre_px
            if any(x0 <= cx < x1 and y0 <= cy < y1 for x0, y0, x1, y1 in covered):
                continue
            reach = gate * det.radius_px + 2.0
            half = reach + max(lag, 0) * reach + 1.0
            out.append(_square(cx, cy, half))
        return out

    def _start_worker(self, frame_size: tuple[int, int]) -> SearchWorker:
        self._worker = SearchWorker(self.detector, (frame_size[1], frame_size[0], 3))
        return self._worker

    def wait_ready(self, timeout_s: float = 30.0) -> bool:
        """Block until the background search's worker has started (True), or ``timeout_s``
        (False); True at once without one. Until then frames see the tracks' regions only."""
        return self._worker is None or self._worker.wait_ready(timeout_s)

    def wait_search(self, timeout_s: float = 30.0) -> bool:
        """Block until the background search in flight has finished (its result joins the
        next frame), or ``timeout_s`` (False); for runs that must not depend on timing."""
        return self._worker is None or self._worker.wait_done(timeout_s)

    def close(self) -> None:
        """End the background search's worker (after the search in flight); idempotent."""
        worker, self._worker = self._worker, None
        if worker is not None:
            worker.close()

    def regions(self, idx: int) -> list[tuple[int, int, int, int]]:
        """The box (x0, y0, x1, y1) each live track predicts its drone in at frame ``idx``:
        every centre the tracker's gate accepts (1.5 radii, the track's speed times the frames
        since it was seen, and 2 px) and 1 px more; the detector pads it with the body's
        surroundings."""
        out = []
        gate = self.tracker.gate
        for tr in self.tracker.tracks:
            gap = max(idx - tr.last_seen, 1)
            cx, cy = tr.predicted(gap)
            half = gate * tr.radius_px + math.hypot(*tr.velocity_px) * gap + 3.0
            out.append(_square(cx, cy, half))
        return out

    def _demodulator(self, track_id: int, first_frame: int) -> AnyDemodulator:
        if self.modulation is Modulation.PILOT:
            return make_demodulator(
                self.modulation, self.layout, self.keying, self.samples_per_symbol
            )
        log = self.symbol_log

        def record(sample: int, grid: Grid) -> None:
            if self.record_symbols:
                log.append((track_id, first_frame + sample, grid))

        return make_demodulator(
            self.modulation, self.layout, self.keying, self.samples_per_symbol, on_symbol=record
        )

    def _feed(
        self,
        st: _TrackState,
        grids: list[Grid | None],
        idx: int,
        out: list[tuple[int, bytes]],
        track_id: int,
    ) -> None:
        st.report.samples += len(grids)
        for payload in st.demod.feed(grids):  # type: ignore[arg-type]
            st.report.messages.append((idx, payload))
            out.append((track_id, payload))
            self.stats.messages += 1

    def _end_lost(self) -> None:
        for lost in self.tracker.lost[self._lost_seen :]:
            st = self._states.pop(lost.track_id, None)
            if st is not None:
                st.report.lost = lost
                self._ended.append(st.report)
        self._lost_seen = len(self.tracker.lost)

    def reports(self) -> list[TrackReport]:
        """Every track that decoded something or was sampled: ended ones first, then live."""
        return self._ended + [st.report for st in self._states.values()]

    # -- sampling ---------------------------------------------------------------------------

    def sample(self, frame: Frame, centre: tuple[float, float], radius_px: float) -> Grid:
        """The LED grid (rows, cols, 3) uint8 RGB, 0 or 255 per channel, of the panel of a
        drone whose body is centred at ``centre`` with ``radius_px``."""
        lay = self.layout
        h, w = frame.shape[:2]
        cx, cy = centre
        pw, ph = 2 * radius_px * self._ratio[0], 2 * radius_px * self._ratio[1]
        x0, y0 = cx - pw / 2, cy - ph / 2
        r = max(radius_px, 1.0)
        bx0, bx1 = max(int(cx - r), 0), min(int(math.ceil(cx + r)), w)
        by0, by1 = max(int(cy - r), 0), min(int(math.ceil(cy + r)), h)
        if bx1 <= bx0 or by1 <= by0:
            return np.zeros((lay.rows, lay.cols, 3), dtype=np.uint8)
        led_px = pw * lay.led_pitch_m / lay.width_m
        panel_px = pw * lay.panel_width_m / lay.width_m
        if led_px >= 2.5:
            us, vs, win, smap = self._led_u, self._led_v, 0.3 * led_px, self._led_map
        elif panel_px >= 2.0:
            us, vs, win, smap = self._panel_u, self._panel_v, 0.3 * panel_px, self._panel_map
        else:
            us, vs, win, smap = _CENTRE, _CENTRE, 0.5 * max(pw, 1.0), None
        rows = [_window(y0 + v * ph, win, h) for v in vs.tolist()]
        cols = [_window(x0 + u * pw, win, w) for u in us.tolist()]
        # One region holds the body and every LED's window: an I420 frame converts it once.
        oy = min([by0] + [r0 for r0, r1 in rows if r1 > r0])
        oy1 = max([by1] + [r1 for r0, r1 in rows if r1 > r0])
        ox = min([bx0] + [c0 for c0, c1 in cols if c1 > c0])
        ox1 = max([bx1] + [c1 for c0, c1 in cols if c1 > c0])
        near = region(frame, oy, oy1, ox, ox1)
        # Rows first, then columns: numpy reduces the view's outer axis as whole rows, where a
        # reshape would copy a near drone's whole box first and a reduction over both axes at
        # once runs pixel by pixel (40 times slower for a 200 px box).
        box = near[by0 - oy : by1 - oy, bx0 - ox : bx1 - ox]
        black = box.min(axis=0).min(axis=0).astype(np.float64)
        if smap is None:
            (r0, r1), (c0, c1) = rows[0], cols[0]
            values = np.empty((1, 1, 3), dtype=np.float64)
            if r1 <= r0 or c1 <= c0:
                values[0, 0] = black
            else:
                values[0, 0] = near[r0 - oy : r1 - oy, c0 - ox : c1 - ox].max(axis=0).max(axis=0)
        else:
            values = _window_means(near, rows, cols, oy, ox, black)
        thr = black + self.contrast
        if smap is not None and self.modulation is Modulation.PILOT:
            on = values[smap.pilots_on[0]]
            off = values[smap.pilots_off[0]]
            clear = on - off >= self.contrast
            thr = np.where(clear, 0.5 * (on + off), thr)
        cells = np.where(values > thr, 255, 0).astype(np.uint8)[..., ::-1]  # BGR to RGB
        return cells_to_grid(np.ascontiguousarray(cells), lay)


def _square(cx: float, cy: float, half: float) -> tuple[int, int, int, int]:
    """The whole-pixel box (x0, y0, x1, y1) holding the square of ``half`` around a centre."""
    return (
        math.floor(cx - half),
        math.floor(cy - half),
        math.ceil(cx + half),
        math.ceil(cy + half),
    )


def _window_means(
    near: npt.NDArray[np.uint8],
    rows: list[tuple[int, int]],
    cols: list[tuple[int, int]],
    oy: int,
    ox: int,
    empty: npt.NDArray[np.float64],
) -> npt.NDArray[np.float64]:
    """The mean colour of every window ``rows[i] x cols[j]`` (frame pixels; ``near`` holds
    them from ``(oy, ox)``), ``empty`` where a window holds no pixel; (rows, cols, 3).

    From one summed-area table instead of a slice per LED: sums of uint8 are exact in it, so
    each mean is the bit that np.mean of the window gives (sum over count, in float64).
    """
    h, w = near.shape[:2]
    table = cv2.integral(np.ascontiguousarray(near))  # (h + 1, w + 1, 3) int32
    r = np.asarray(rows, dtype=np.int64).reshape(-1, 2) - oy
    c = np.asarray(cols, dtype=np.int64).reshape(-1, 2) - ox
    r0, r1 = np.minimum(np.maximum(r[:, 0], 0), h), np.minimum(np.maximum(r[:, 1], 0), h)
    c0, c1 = np.minimum(np.maximum(c[:, 0], 0), w), np.minimum(np.maximum(c[:, 1], 0), w)
    sums = (
        table[r1[:, None], c1[None, :]]
        - table[r0[:, None], c1[None, :]]
        - table[r1[:, None], c0[None, :]]
        + table[r0[:, None], c0[None, :]]
    )
    count = np.outer(np.maximum(r1 - r0, 0), np.maximum(c1 - c0, 0))
    means = sums / np.maximum(count, 1)[..., None]
    return np.where((count > 0)[..., None], means, empty)


def _window(centre: float, half: float, size: int) -> tuple[int, int]:
    """Pixels whose centres lie within ``half`` of ``centre``, at least the nearest one.

    Pixel ``i`` spans ``[i, i + 1)``: a window wider than the panel would take in the sky
    around a distant drone and read it as a lit LED.
    """
    lo = math.ceil(centre - half - 0.5)
    hi = math.floor(centre + half - 0.5) + 1
    if hi <= lo:
        lo = math.floor(centre)
        hi = lo + 1
    return max(lo, 0), min(hi, size)
