"""The whole-frame search in a worker process, off the receiver's frame path.

A thread is not enough: the search's candidate checks are Python and hold the GIL, and on
this 2-core machine a search thread doubled the region frames' own time (measured: p50 10 ms
to 21 ms at 4K) instead of using the other core. A process has its own interpreter: the frame
is copied once into memory both share (a few milliseconds at 4K, once per search), the
detections (a few numbers each) come back through a pipe.

A raw stream's frame (:class:`edge._yuv.I420Frame`) crosses as it came, half the bytes of its
BGR image, and the worker converts it there, on its own core.

At most one search is in flight; :meth:`SearchWorker.submit` refuses a second, so nothing
queues. A failed search comes back as its error's text and is raised by :meth:`result`.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import time
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from edge._detect import Detection, Detector
from edge._yuv import Frame, I420Frame

BgrFrame = npt.NDArray[np.uint8]
_READY = "ready"
_I420 = "i420"  # the buffer's first bytes hold an I420 frame, not a BGR one


def _search_main(detector: Detector, buffer: Any, shape: tuple[int, ...], conn: Any) -> None:
    # The worker is there to put the search on the core the frame path leaves free; OpenCV's
    # own thread pool in it would take both and spin against the frame path and the grabber
    # (edge serve at 4K: p99 latency 58-60 ms with it, 48-50 ms without, BENCHMARKS.md).
    cv2.setNumThreads(1)
    frame: BgrFrame = np.frombuffer(buffer, dtype=np.uint8).reshape(shape)
    h, w = shape[0], shape[1]
    even = h % 2 == 0 and w % 2 == 0  # I420 frames only come in even sizes
    planar = np.frombuffer(buffer, np.uint8, w * h * 3 // 2).reshape(-1, w) if even else None
    converted: BgrFrame = np.empty(shape, dtype=np.uint8)  # touched only by I420 frames
    conn.send(_READY)
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        try:
            if msg == _I420 and planar is not None:
                cv2.cvtColor(planar, cv2.COLOR_YUV2BGR_I420, dst=converted)
                conn.send(detector.detect(converted))
                continue
            conn.send(detector.detect(frame))
        except Exception as e:  # the receiver counts it; the worker goes on
            conn.send(f"{type(e).__name__}: {e}")


class SearchWorker:
    """One worker process running ``detector.detect`` on frames of ``shape``.

    The detector must be picklable (:class:`edge.BlobDetector` is); it is copied into the
    worker once.
    """

    def __init__(self, detector: Detector, shape: tuple[int, int, int]) -> None:
        ctx = mp.get_context("spawn")  # fork would copy the caller's threads' locks
        self.shape = shape
        self._buffer = ctx.RawArray("B", int(np.prod(shape)))
        self._frame: BgrFrame = np.frombuffer(self._buffer, dtype=np.uint8).reshape(shape)
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_search_main,
            args=(detector, self._buffer, shape, child),
            name="edge-search",
            daemon=True,
        )
        self._proc.start()
        child.close()
        self._busy = False
        self._ready = False

    def wait_ready(self, timeout_s: float) -> bool:
        """Block until the worker has started (imports done) or ``timeout_s``; True once it
        has. A worker is usable before: a search submitted early starts when it is."""
        if not self._ready and self._conn.poll(timeout_s):
            self._take_ready()
        return self._ready

    def _take_ready(self) -> None:
        msg = self._conn.recv()
        if msg != _READY:
            raise RuntimeError(f"the search worker started with {msg!r}, not {_READY!r}")
        self._ready = True

    @property
    def busy(self) -> bool:
        """A search is in flight (its result not taken yet)."""
        return self._busy

    def submit(self, frame: Frame) -> None:
        """Start a search of ``frame`` (copied: the caller may reuse it at once)."""
        if self._busy:
            raise RuntimeError("a search is already in flight: take its result first")
        if frame.shape != self.shape:
            raise ValueError(f"frame of shape {frame.shape}, the worker's is {self.shape}")
        if not self._proc.is_alive():
            raise RuntimeError(f"the search worker has ended (exit code {self._proc.exitcode})")
        if isinstance(frame, I420Frame):
            np.copyto(self._frame.reshape(-1)[: frame.data.size], frame.data)
            self._conn.send(_I420)
        else:
            np.copyto(self._frame, frame)
            self._conn.send(True)
        self._busy = True

    def wait_done(self, timeout_s: float) -> bool:
        """Block until the search in flight has finished or ``timeout_s``; True if none is in
        flight or it has finished."""
        deadline = time.monotonic() + timeout_s
        while self._busy and not self.done():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self._conn.poll(min(left, 0.5))
        return True

    def done(self) -> bool:
        """The search in flight has finished (or the worker died: :meth:`result` says)."""
        if not self._ready and self._conn.poll():
            self._take_ready()
        return self._busy and (self._conn.poll() or not self._proc.is_alive())

    def result(self) -> list[Detection]:
        """The finished search's detections; raises RuntimeError for a failed one."""
        self._busy = False
        try:
            if not self._ready and self._conn.poll():
                self._take_ready()
            msg = self._conn.recv() if self._conn.poll() else None
        except (EOFError, OSError):
            msg = None
        if msg is None:
            raise RuntimeError(f"the search worker has ended (exit code {self._proc.exitcode})")
        if isinstance(msg, str):
            raise RuntimeError(f"the whole-frame search failed: {msg}")
        assert isinstance(msg, list)
        return msg

    def close(self, timeout_s: float = 2.0) -> None:
        """End the worker (after the search in flight); idempotent."""
        if self._proc.is_alive():
            with contextlib.suppress(BrokenPipeError, OSError):
                self._conn.send(None)
            self._proc.join(timeout_s)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout_s)
        self._conn.close()
