"""Video file input through OpenCV (its FFmpeg backend): frames as uint8 BGR.

Opening checks everything that can be checked before the first frame reaches the receiver:
the file exists, OpenCV can open the container, a first frame decodes (else the codec is not
one this OpenCV build can decode, and the message names its FourCC), and, if the caller knows
the camera, the frames have its size. Mid-stream, a frame that fails to decode is yielded as
``None`` (the receiver refuses and counts it, and fills its place for the symbol timing);
``max_failures`` failures in a row end the stream.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

BgrFrame = npt.NDArray[np.uint8]


class VideoError(RuntimeError):
    """A video that cannot be used, with the reason and what is allowed."""


def _fourcc_text(value: float) -> str:
    code = int(value)
    chars = "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))
    return chars if chars.isprintable() and chars.strip() else f"0x{code:08x}"


def _avi_codec(path: Path) -> str | None:
    """The video FourCC an AVI header declares (its ``strh`` of type ``vids``), if any.

    FFmpeg refuses such a file without saying which codec it lacked; the header does.
    """
    try:
        with path.open("rb") as f:
            head = f.read(65536)
    except OSError:
        return None
    if not head.startswith(b"RIFF") or head[8:12] != b"AVI ":
        return None
    at = head.find(b"vids")
    if at < 0 or at + 8 > len(head):
        return None
    code = head[at + 4 : at + 8]
    text = code.decode("latin-1")
    return text if text.isprintable() else code.hex()


class VideoSource:
    """Frames of a video file.

    Args:
        path: the file.
        expected_size: (width, height) the camera model needs; None accepts any size.
        max_failures: consecutive undecodable frames after which the stream ends.

    Raises:
        VideoError: missing file, a container or codec OpenCV cannot read, or frames of
            the wrong size.
    """

    def __init__(
        self,
        path: str | Path,
        expected_size: tuple[int, int] | None = None,
        max_failures: int = 8,
    ) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise VideoError(f"video {str(self.path)!r} not found")
        self._cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not self._cap.isOpened():
            codec = _avi_codec(self.path)
            if codec is not None:
                raise VideoError(
                    f"cannot open video {str(self.path)!r}: its codec {codec!r} is not one "
                    "this OpenCV build can decode (MJPG, H.264, MP4V... are)"
                )
            raise VideoError(
                f"cannot open video {str(self.path)!r}: not a container or codec OpenCV's "
                "FFmpeg backend can read (try an .avi with MJPG or an .mp4 with H.264)"
            )
        self.fourcc = _fourcc_text(self._cap.get(cv2.CAP_PROP_FOURCC))
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS)) or 0.0
        self.frame_count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        ok, first = self._cap.read()
        if not ok or first is None:
            self._cap.release()
            raise VideoError(
                f"video {str(self.path)!r} opened but no frame decodes: codec "
                f"{self.fourcc!r} is not one this OpenCV build can decode"
            )
        self._first: BgrFrame | None = np.asarray(first, dtype=np.uint8)
        self.size = (int(first.shape[1]), int(first.shape[0]))
        if expected_size is not None and self.size != tuple(expected_size):
            self._cap.release()
            w, h = self.size
            ew, eh = expected_size
            raise VideoError(
                f"video {str(self.path)!r} has {w}x{h} frames, the camera model expects "
                f"{ew}x{eh}: pass the video's size (--size {w}x{h}) to scale the camera"
            )
        self.max_failures = max_failures
        self.failed_frames = 0

    def frames(self) -> Iterator[tuple[int, BgrFrame | None]]:
        """(index, frame) in order; frame None where it did not decode."""
        index = 0
        if self._first is not None:
            first, self._first = self._first, None
            yield index, first
            index += 1
        failures = 0
        while True:
            ok, frame = self._cap.read()
            if ok and frame is not None:
                failures = 0
                yield index, np.asarray(frame, dtype=np.uint8)
            else:
                if 0 < self.frame_count <= index or failures >= self.max_failures:
                    break
                failures += 1
                self.failed_frames += 1
                yield index, None
            index += 1
        self._cap.release()

    def close(self) -> None:
        self._cap.release()
