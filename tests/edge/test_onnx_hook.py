"""The ONNX hook for a trained detector: its clear errors (no model ships with the project)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from edge import Detector, DetectorError, OnnxDetector


def test_missing_model_file_is_named(tmp_path: Path) -> None:
    missing = tmp_path / "yolo_drone.onnx"
    with pytest.raises(DetectorError, match=r"ONNX model '.*yolo_drone\.onnx' not found"):
        OnnxDetector(missing)


def test_missing_onnxruntime_says_how_to_get_it(tmp_path: Path) -> None:
    if importlib.util.find_spec("onnxruntime") is not None:
        pytest.skip("onnxruntime is installed, so its absence cannot be shown")
    model = tmp_path / "model.onnx"
    model.write_bytes(b"\x08\x07")  # a file is there; the runtime is not
    with pytest.raises(DetectorError, match=r"needs onnxruntime.*pip install onnxruntime"):
        OnnxDetector(model)


def test_onnx_detector_is_a_detector() -> None:
    assert issubclass(OnnxDetector, Detector)
