"""``flight demo``'s judge and its PX4 ground-station recorder, on inputs made by hand."""

from __future__ import annotations

import json
import socket
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from flight._demo import Truth, _GcsRecorder, evaluate_flight, read_truth
from flight.camera import Camera
from flight.frames import CameraFrame
from flight.scenario import DEFAULT_GEODETIC, DroneSpec
from sitl import FlightMode, encode_custom_mode


def _truth(positions: list[list[tuple[float, float, float]]], modes: list[list[str]]) -> Truth:
    t = np.arange(len(positions)) * 0.05
    return Truth(t, 1000.0 + t, np.array(positions, dtype=float), modes,
                 np.ones((len(positions), len(positions[0])), dtype=bool))  # fmt: skip


DRONES = [
    DroneSpec(1, (0.0, 6.0, 2.0), (1.0, 6.0, 2.0)),
    DroneSpec(2, (3.0, 8.0, 2.0), (3.0, 8.0, 2.0)),
]


def _log(t0: float, t1: float, modes: list[str]) -> list[dict[str, object]]:
    ts = np.linspace(t0, t1, len(modes))
    return [{"t": float(t), "phase": "fly", "mode": m} for t, m in zip(ts, modes, strict=True)] + [
        {"t": t1 + 0.05, "phase": "hold", "mode": "ARRIVED"}
    ]


def test_overlap_is_judged_only_once_all_are_done_taking_off() -> None:
    together = [(1.0, 6.0, 2.0), (1.0, 6.0, 2.0)]  # the same place: overlapping images
    apart = [(0.0, 6.0, 2.0), (3.0, 8.0, 2.0)]
    truth = _truth([together, apart, together, apart],
                   [["TAKEOFF", "OFFBOARD"], ["OFFBOARD"] * 2, ["OFFBOARD"] * 2,
                    ["OFFBOARD"] * 2])  # fmt: skip
    logs = [_log(1000.0, 1000.15, ["CRUISE", "DETOUR"]), _log(1000.0, 1000.15, ["WAIT", "WAIT"])]
    run = evaluate_flight(truth, DRONES, Camera.simulation(), logs, seed=0, rate_hz=20.0)
    assert run.overlap_frames == 1  # the sample during take-off is excused
    assert run.detoured.tolist() == [True, False]
    assert run.wait_s.tolist() == [0.0, 0.1]


def test_arrival_needs_the_runner_and_the_vehicle_to_agree() -> None:
    truth = _truth([[(0.0, 6.0, 2.0), (3.0, 8.0, 2.0)], [(-0.2, 6.0, 2.0), (3.4, 8.5, 2.0)]],
                   [["OFFBOARD"] * 2] * 2)  # fmt: skip
    logs = [_log(1000.0, 1000.05, ["CRUISE", "CRUISE"]), _log(1000.0, 1000.05, ["HOLD", "HOLD"])]
    run = evaluate_flight(truth, DRONES, Camera.simulation(), logs, seed=0, rate_hz=20.0)
    # Drone 1's runner reached "hold" but its vehicle is 1.2 m short; drone 2 is there, within
    # the arrival tolerance plus PX4's hover sway (0.64 m off).
    assert run.arrived.tolist() == [False, True]
    assert run.deadlock


def test_gcs_recorder_writes_what_px4_reports_in_the_truth_format(tmp_path: Path) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    path = tmp_path / "gcs.jsonl"
    recorder = _GcsRecorder(path, 1, port=port)
    recorder.start()
    time.sleep(0.2)
    frame = CameraFrame(DEFAULT_GEODETIC)
    lat, lon, alt = frame.to_geodetic((1.0, 6.0, 2.0))
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    messages = [
        mav.heartbeat_encode(2, 12, 128 | 1, encode_custom_mode(FlightMode.OFFBOARD), 4),
        mav.global_position_int_encode(0, int(lat * 1e7), int(lon * 1e7), int(alt * 1e3),
                                       2000, 0, 0, 0, 0),
        mav.extended_sys_state_encode(0, 2),
    ]  # fmt: skip
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for _ in range(5):
            for m in messages:
                tx.sendto(m.pack(mav), ("127.0.0.1", port))
            time.sleep(0.06)
    # A reader following the flight sees each record as it is written, not when a buffer
    # fills or the recorder stops.
    live = path.read_text().splitlines()
    latest = recorder.latest()
    recorder.stop()
    assert live and latest is not None
    assert json.loads(live[-1])["t"] <= latest["t"]
    assert latest["vehicles"][0]["mode"] == "OFFBOARD"
    lines = path.read_text().splitlines()
    assert lines
    sample = json.loads(lines[-1])
    (v,) = sample["vehicles"]
    assert v["mode"] == "OFFBOARD" and v["armed"] and v["landed_state"] == "IN_AIR"
    truth = read_truth(path, frame, 1)
    assert np.allclose(truth.positions[-1, 0], (1.0, 6.0, 2.0), atol=0.02)
