"""A camera frame kept as the camera sent it, planar YUV 4:2:0 (I420), converted to BGR only
where it is read.

A raw 4K stream (a capture card's, a raw USB3 or GigE camera's) carries I420. Converting every
frame to BGR cost about 5 ms of CPU per 4K frame, and FFmpeg's converter in OpenCV's reader
another fresh 25 MB image to fault in; the receiver reads only the tracks' regions of most frames
(the whole-frame search runs on one frame in several, in its worker). So ``edge serve`` takes
such a stream's frames as they are and converts the regions the receiver reads, and the whole
frame only for a search.

Every conversion is OpenCV's ``COLOR_YUV2BGR_I420`` (BT.601, each chroma sample shared by a
2x2 block of pixels), done on whole 2x2 blocks, so a region is bit for bit what the whole
frame's conversion holds there (``tests/edge/test_yuv.py``).
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

BgrFrame = npt.NDArray[np.uint8]

#: Converted blocks an :class:`I420Frame` keeps for later regions inside them: a frame's
#: drones (8 and more) each have one crop, and everything else read of a drone lies in it.
_KEEP_BLOCKS = 32


class I420Frame:
    """One ``width`` x ``height`` frame of planar YUV 4:2:0: ``data`` holds its Y plane, then
    its U and V planes at half the width and height (``width * height * 3 // 2`` bytes).

    Raises:
        ValueError: an odd width or height, or ``data`` of another size.
    """

    __slots__ = ("_bgr", "_blocks", "_u", "_v", "_y", "data", "height", "width")

    def __init__(self, data: npt.NDArray[np.uint8], width: int, height: int) -> None:
        if width < 2 or height < 2 or width % 2 or height % 2:
            raise ValueError(f"an I420 frame needs an even width and height, got {width}x{height}")
        need = width * height * 3 // 2
        if data.dtype != np.uint8 or data.size != need:
            raise ValueError(
                f"an I420 frame of {width}x{height} holds {need} bytes, got {data.size} "
                f"of {data.dtype}"
            )
        flat = data.reshape(-1)
        self.data = flat
        self.width, self.height = width, height
        q = (width // 2) * (height // 2)
        self._y = flat[: width * height].reshape(height, width)
        self._u = flat[width * height : width * height + q].reshape(height // 2, width // 2)
        self._v = flat[width * height + q :].reshape(height // 2, width // 2)
        self._bgr: BgrFrame | None = None
        # Blocks converted so far, (y0, y1, x0, x1, bgr) in whole 2x2 blocks: the receiver
        # reads a drone's crop, then its panel and its LEDs inside that crop.
        self._blocks: list[tuple[int, int, int, int, BgrFrame]] = []

    @property
    def shape(self) -> tuple[int, int, int]:
        """The shape of its BGR image, as a BGR frame's ``shape``."""
        return (self.height, self.width, 3)

    @property
    def planar(self) -> npt.NDArray[np.uint8]:
        """The frame's bytes as OpenCV's I420 image: ``(height * 3 // 2, width)``."""
        return self.data.reshape(self.height * 3 // 2, self.width)

    def bgr(self) -> BgrFrame:
        """The whole frame in BGR (converted once, then kept)."""
        if self._bgr is None:
            self._bgr = np.asarray(
                cv2.cvtColor(self.planar, cv2.COLOR_YUV2BGR_I420), dtype=np.uint8
            )
        return self._bgr

    def region(self, y0: int, y1: int, x0: int, x1: int) -> BgrFrame:
        """Rows ``y0:y1`` and columns ``x0:x1`` in BGR, clipped to the frame like a numpy
        slice of non-negative bounds (an empty region is an empty (0, 0, 3) image)."""
        h, w = self.height, self.width
        y0, y1 = max(0, min(y0, h)), max(0, min(y1, h))
        x0, x1 = max(0, min(x0, w)), max(0, min(x1, w))
        if y1 <= y0 or x1 <= x0:
            return np.zeros((max(y1 - y0, 0), max(x1 - x0, 0), 3), dtype=np.uint8)
        if self._bgr is not None:
            return self._bgr[y0:y1, x0:x1]
        for cy0, cy1, cx0, cx1, done in reversed(self._blocks):
            if cy0 <= y0 and y1 <= cy1 and cx0 <= x0 and x1 <= cx1:
                # A block's pixels are the whole frame's (below): a slice of it is the region.
                return done[y0 - cy0 : y1 - cy0, x0 - cx0 : x1 - cx0]
        # Whole 2x2 blocks: each pixel's chroma is then the one the whole frame gives it.
        by0, bx0 = y0 & ~1, x0 & ~1
        by1, bx1 = min(h, y1 + (y1 & 1)), min(w, x1 + (x1 & 1))
        bh, bw = by1 - by0, bx1 - bx0
        block = np.empty(bh * bw * 3 // 2, dtype=np.uint8)
        n, q = bh * bw, (bh // 2) * (bw // 2)
        block[:n].reshape(bh, bw)[:] = self._y[by0:by1, bx0:bx1]
        rows, cols = slice(by0 // 2, by1 // 2), slice(bx0 // 2, bx1 // 2)
        block[n : n + q].reshape(bh // 2, bw // 2)[:] = self._u[rows, cols]
        block[n + q :].reshape(bh // 2, bw // 2)[:] = self._v[rows, cols]
        out = np.asarray(
            cv2.cvtColor(block.reshape(bh * 3 // 2, bw), cv2.COLOR_YUV2BGR_I420), dtype=np.uint8
        )
        out.flags.writeable = False  # handed out in slices, again and again
        if len(self._blocks) >= _KEEP_BLOCKS:
            del self._blocks[0]
        self._blocks.append((by0, by1, bx0, bx1, out))
        return out[y0 - by0 : y1 - by0, x0 - bx0 : x1 - bx0]


Frame = BgrFrame | I420Frame


def region(frame: Frame, y0: int, y1: int, x0: int, x1: int) -> BgrFrame:
    """Rows ``y0:y1`` and columns ``x0:x1`` (non-negative) of a BGR or an I420 frame, in BGR."""
    if isinstance(frame, I420Frame):
        return frame.region(y0, y1, x0, x1)
    return frame[y0:y1, x0:x1]


def to_bgr(frame: Frame) -> BgrFrame:
    """The whole frame in BGR."""
    return frame.bgr() if isinstance(frame, I420Frame) else frame
