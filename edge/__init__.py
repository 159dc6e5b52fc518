"""The edge-server receiver: find each drone in the camera's frames, crop it, read its LEDs.

Frames are numpy ``(height, width, 3)`` uint8 **BGR** (OpenCV's order); LED grids are led_tx's
``(rows, cols, 3)`` uint8 **RGB**. Pure core: :class:`Renderer` (a synthetic camera with ground
truth), :class:`Detector` (:class:`BlobDetector`, no weights; :class:`OnnxDetector`, a trained
YOLO), :class:`Tracker`, :class:`Receiver` (crop, pilots, sampling, symbol alignment, led_tx
decoding). I/O: :class:`VideoSource` (a video file through OpenCV). Entry point: ``edge``.
"""

from edge._detect import BlobDetector, BlobParams, Detection, Detector, DetectorError, OnnxDetector
from edge._pipeline import FrameResult, Receiver, ReceiverStats, TrackReport
from edge._render import DroneTruth, RenderedFrame, Renderer, RenderSettings, StreetLight, camera_at
from edge._track import Track, Tracker, TrackLost
from edge._transmit import PanelTransmitter, SentMessage
from edge._video import VideoError, VideoSource

__all__ = [
    "BlobDetector",
    "BlobParams",
    "Detection",
    "Detector",
    "DetectorError",
    "DroneTruth",
    "FrameResult",
    "OnnxDetector",
    "PanelTransmitter",
    "Receiver",
    "ReceiverStats",
    "RenderSettings",
    "RenderedFrame",
    "Renderer",
    "SentMessage",
    "StreetLight",
    "Track",
    "TrackLost",
    "TrackReport",
    "Tracker",
    "VideoError",
    "VideoSource",
    "camera_at",
]
