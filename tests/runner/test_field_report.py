"""``flight report`` on a field flight made by hand: runner logs and an ``edge serve`` record."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flight.cli import main
from flight.field_report import (
    CameraSample,
    ReportError,
    camera_overlap,
    read_camera_record,
    write_field_report,
)


def _runner_log(path: Path, drone: int, start: tuple[float, float, float], dx: float) -> None:
    """A runner that takes off, flies 1 m along x in 2 s at 20 Hz, detours for 0.5 s, holds."""
    lines = []
    for k in range(60):
        t = 1000.0 + k * 0.05
        phase = "takeoff" if k < 5 else ("fly" if k < 45 else "hold")
        mode = (
            "DETOUR"
            if 20 <= k < 30 and drone == 1
            else ("ARRIVED" if phase == "hold" else "CRUISE")
        )
        x = start[0] + dx * min(max(k - 5, 0), 40) / 40
        own = {"seq": k, "pos": [x, start[1], start[2]], "vel": [0, 0, 0]}
        lines.append({"t": t, "mono": t, "drone": drone, "phase": phase, "mode": mode, "own": own})
    lines.append({"kind": "summary", "t": 1003.0, "drone": drone, "arrived": True})
    text = "\n".join(json.dumps(r) for r in lines) + "\nnot json\n"
    path.write_text(text, encoding="utf-8")


def _record(path: Path) -> None:
    """Two drones measured in 3 frames; in frame 11 their bodies touch (a real overlap the
    drones' believed positions did not show)."""
    rows = [
        (1, 10, (100.0, 200.0), 10.0), (2, 10, (300.0, 200.0), 10.0),
        (1, 11, (100.0, 200.0), 10.0), (2, 11, (115.0, 200.0), 10.0),
        (1, 12, (100.0, 200.0), 10.0),
    ]  # fmt: skip
    lines = [
        json.dumps({"kind": "measurement", "id": i, "track": i, "frame": f, "stamp": 1000.0 + f,
                    "px": list(c), "size": [2 * r, 2 * r], "sigma_px": 0.8})
        for i, f, c, r in rows
    ]  # fmt: skip
    lines.append(json.dumps({"kind": "link", "drone_id": 1}))
    lines.append('{"kind": "measurement", "id": 1}')
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def test_camera_overlap_is_judged_on_the_measured_bodies() -> None:
    a = CameraSample(1, 5, 0.0, (0.0, 0.0), 4.0)
    touching = CameraSample(2, 5, 0.0, (7.9, 0.0), 4.0)
    apart = CameraSample(2, 6, 0.0, (8.1, 0.0), 4.0)
    result = camera_overlap([a, touching, CameraSample(1, 6, 0.0, (0.0, 0.0), 4.0), apart])
    assert (result.frames, result.frames_two_or_more, result.overlap_frames) == (2, 2, 1)
    assert result.pairs == {"1-2": 1}


def test_flight_report_gives_the_table_with_both_overlap_judgements(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    logs = [tmp_path / "drone1.jsonl", tmp_path / "drone2.jsonl"]
    _runner_log(logs[0], 1, (0.0, 10.0, 2.0), 1.0)
    _runner_log(logs[1], 2, (3.0, 12.0, 2.0), 0.0)
    record = tmp_path / "edge.jsonl"
    _record(record)
    samples, bad = read_camera_record(record)
    assert len(samples) == 5 and bad == 1
    out = tmp_path / "report"
    code = main(["report", "--logs", *map(str, logs), "--camera-record", str(record),
                 "--out", str(out)])  # fmt: skip
    assert code == 0
    printed = capsys.readouterr().out
    assert "overlap frames on the drones' believed positions: 0" in printed
    assert "overlap frames on the camera's measurements: 1 of 3 frames" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["camera_overlap_frames"] == 1 and metrics["believed_overlap_frames"] == 0
    assert metrics["malformed_log_lines"] == 2
    assert metrics["detoured_fraction"] == 0.5  # drone 1 detoured, from its log
    assert (out / "added_distance.png").is_file() and (out / "wait_time.png").is_file()


def test_logs_of_different_flights_are_refused(tmp_path: Path) -> None:
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    _runner_log(a, 1, (0.0, 10.0, 2.0), 1.0)
    _runner_log(b, 2, (3.0, 12.0, 2.0), 0.0)
    b.write_text(b.read_text().replace('"t": 10', '"t": 90'))  # 8000 s later
    with pytest.raises(ReportError, match="do not overlap in time"):
        write_field_report([a, b], tmp_path / "out")
