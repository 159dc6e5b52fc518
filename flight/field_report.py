"""``flight report``: the paper's table and figures for a field flight, from what was recorded.

A field flight has no simulator truth. What it has: each runner's ``--log`` (JSON lines,
docs/runner.md: per tick the phase, the planner's mode and the drone's own position as it
believed it) and what ``edge serve --record FILE`` wrote (per identified drone and frame its
measured image centre and size). The report judges:

* added distance, wait times, detours, arrivals and the trajectories on the positions the
  drones believed (the runners' logs), with :func:`flight._demo.evaluate_flight`, the code
  ``flight demo``'s report uses on its truth, and the same table and figures
  (:mod:`flight.report`);
* image overlap twice: on those believed positions (what the planner knew), and on the
  camera's own measurements, the one truth a field flight has: two drones overlap in a frame
  when their measured bodies touch (centres closer than the sum of the measured radii).
  Without a camera record only the first is given.

Pure reading and arithmetic here; :func:`write_field_report` writes the files.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flight.camera import Camera
from flight.errors import UsageError
from flight.scenario import DroneSpec, load_scenario

FLYING_PHASES = ("fly", "hold")


class ReportError(ValueError):
    """A log or record that cannot be used, naming the file and what is wrong."""


def read_runner_logs(paths: Sequence[Path]) -> tuple[dict[int, list[dict[str, Any]]], int]:
    """Records per drone id from ``flight run --log`` files, and the count of malformed lines
    skipped (not JSON, not an object, no integer ``drone``)."""
    logs: dict[int, list[dict[str, Any]]] = {}
    bad = 0
    for path in paths:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as e:
            raise ReportError(f"cannot read runner log {str(path)!r}: {e.strerror}") from None
        for line in text.splitlines():
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                bad += 1
                continue
            if not isinstance(rec, dict) or not isinstance(rec.get("drone"), int):
                bad += 1
                continue
            logs.setdefault(rec["drone"], []).append(rec)
    if not logs:
        raise ReportError(f"no runner records in {[str(p) for p in paths]} ({bad} malformed)")
    return logs, bad


@dataclass(frozen=True)
class CameraSample:
    drone_id: int
    frame: int
    stamp: float
    centre_px: tuple[float, float]
    radius_px: float


def read_camera_record(path: Path) -> tuple[list[CameraSample], int]:
    """The measurements ``edge serve --record`` wrote, and the count of malformed lines."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as e:
        raise ReportError(f"cannot read camera record {str(path)!r}: {e.strerror}") from None
    out: list[CameraSample] = []
    bad = 0
    for line in text.splitlines():
        try:
            rec = json.loads(line)
            if rec.get("kind") != "measurement":
                continue
            px = [float(v) for v in rec["px"]]
            size = [float(v) for v in rec["size"]]
            sample = CameraSample(
                int(rec["id"]), int(rec["frame"]), float(rec["stamp"]), (px[0], px[1]),
                (size[0] + size[1]) / 4,
            )  # fmt: skip
            if not all(map(math.isfinite, (*sample.centre_px, sample.radius_px, sample.stamp))):
                raise ValueError
        except (ValueError, KeyError, TypeError, AttributeError, IndexError):
            bad += 1
            continue
        out.append(sample)
    return out, bad


@dataclass
class CameraOverlap:
    """Overlap judged on the camera's measurements."""

    frames: int = 0  # frames with at least one measurement
    frames_two_or_more: int = 0  # frames with two or more drones measured
    overlap_frames: int = 0  # frames in which two measured bodies touch
    pairs: dict[str, int] = field(default_factory=dict)  # "i-j" -> frames

    def as_dict(self) -> dict[str, object]:
        return {
            "frames": self.frames,
            "frames_two_or_more": self.frames_two_or_more,
            "overlap_frames": self.overlap_frames,
            "pairs": dict(self.pairs),
        }


def camera_overlap(samples: Sequence[CameraSample], margin_px: float = 0.0) -> CameraOverlap:
    """Frames in which two measured bodies touch (centres closer than the radii plus
    ``margin_px``)."""
    by_frame: dict[int, list[CameraSample]] = {}
    for s in samples:
        by_frame.setdefault(s.frame, []).append(s)
    result = CameraOverlap(frames=len(by_frame))
    for frame in sorted(by_frame):
        seen = by_frame[frame]
        if len(seen) >= 2:
            result.frames_two_or_more += 1
        hit = False
        for i, a in enumerate(seen):
            for b in seen[i + 1 :]:
                if math.dist(a.centre_px, b.centre_px) < a.radius_px + b.radius_px + margin_px:
                    key = f"{min(a.drone_id, b.drone_id)}-{max(a.drone_id, b.drone_id)}"
                    result.pairs[key] = result.pairs.get(key, 0) + 1
                    hit = True
        result.overlap_frames += int(hit)
    return result


def believed_truth(logs: dict[int, list[dict[str, Any]]], rate_hz: float = 20.0) -> Any:
    """The drones' believed positions (``own.pos``) on one wall-clock grid, as a
    :class:`flight._demo.Truth` (in the air in the fly and hold phases; TAKEOFF as the mode
    while taking off, so that climbs are excused as in ``flight demo``)."""
    from flight._demo import Truth

    ids = sorted(logs)
    series = {}
    for i in ids:
        ticks = [r for r in logs[i] if "phase" in r and r.get("own") and "t" in r]
        if not ticks:
            raise ReportError(f"drone {i}'s log has no tick with a position")
        series[i] = ticks
    t0 = max(min(float(r["t"]) for r in series[i]) for i in ids)
    t1 = min(max(float(r["t"]) for r in series[i]) for i in ids)
    if not t1 > t0:
        raise ReportError("the runners' logs do not overlap in time: not one flight")
    grid = np.arange(t0, t1 + 1e-9, 1.0 / rate_hz)
    positions = np.empty((grid.size, len(ids), 3))
    in_air = np.zeros((grid.size, len(ids)), dtype=bool)
    modes = [["" for _ in ids] for _ in grid]
    for j, i in enumerate(ids):
        tt = np.array([float(r["t"]) for r in series[i]])
        pp = np.array([[float(v) for v in r["own"]["pos"]] for r in series[i]])
        for c in range(3):
            positions[:, j, c] = np.interp(grid, tt, pp[:, c])
        at = np.clip(np.searchsorted(tt, grid, side="right") - 1, 0, tt.size - 1)
        for k, a in enumerate(at.tolist()):
            phase = series[i][a]["phase"]
            in_air[k, j] = phase in FLYING_PHASES
            modes[k][j] = "TAKEOFF" if phase == "takeoff" else str(phase).upper()
    return Truth(grid - t0, grid, positions, modes, in_air)


def _vec(p: Any) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


def field_evaluation(
    logs: dict[int, list[dict[str, Any]]],
    camera: Camera,
    drones: Sequence[DroneSpec] | None,
    rate_hz: float,
) -> Any:
    """A :class:`flight.sim.RunResult` of the flight as the drones believed it. Destinations
    come from ``drones`` (the scenario flown), else each drone's last believed position."""
    from flight._demo import evaluate_flight

    truth = believed_truth(logs)
    ids = sorted(logs)
    if drones is None:
        specs = [
            DroneSpec(i, _vec(truth.positions[0, j]), _vec(truth.positions[-1, j]))
            for j, i in enumerate(ids)
        ]
    else:
        by_id = {d.drone_id: d for d in drones}
        missing = [i for i in ids if i not in by_id]
        if missing:
            raise ReportError(f"drones {missing} flew but are not in the scenario")
        specs = [by_id[i] for i in ids]
    records = [logs[i] for i in ids]
    return evaluate_flight(truth, specs, camera, records, seed=0, rate_hz=rate_hz)


def write_field_report(
    log_paths: Sequence[Path],
    out: Path,
    *,
    camera_record: Path | None = None,
    scenario: Path | None = None,
    rate_hz: float = 20.0,
) -> dict[str, Any]:
    """Read, judge, and write ``metrics.json`` and the figures into ``out``; returns the
    metrics (the table is :func:`flight.report.comparison_table` of them)."""
    from flight.report import write_plots
    from flight.sim import Evaluation

    sc = load_scenario(scenario) if scenario else None
    camera = sc.camera if sc else Camera.poc()
    logs, bad = read_runner_logs(log_paths)
    run = field_evaluation(logs, camera, sc.drones if sc and sc.drones else None, rate_hz)
    evaluation = Evaluation([run], "paper", 0)
    summary: dict[str, Any] = evaluation.summary()
    summary["judged_from"] = "the drones' believed positions (runner logs)"
    summary["malformed_log_lines"] = bad
    summary["believed_overlap_frames"] = summary["overlap_frames"]
    if camera_record is not None:
        samples, bad_cam = read_camera_record(camera_record)
        cam = camera_overlap(samples)
        summary["camera"] = cam.as_dict()
        summary["camera"]["malformed_lines"] = bad_cam
        summary["camera_overlap_frames"] = cam.overlap_frames
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    write_plots(evaluation, out, camera, None, run)
    return summary


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "report",
        help="the paper's table and figures for a field flight (runner logs, edge serve record)",
    )
    p.add_argument("--logs", type=Path, nargs="+", required=True, help="flight run --log files")
    p.add_argument("--camera-record", type=Path, default=None, help="edge serve --record file")
    p.add_argument(
        "--scenario", type=Path, default=None, help="the scenario flown (camera, drones)"
    )
    p.add_argument("--rate", type=float, default=20.0, help="the runners' control rate (20 Hz)")
    p.add_argument("--out", type=Path, default=Path("out/report"), help="report folder")


def cmd_report(args: argparse.Namespace) -> int:
    from flight.report import comparison_table

    try:
        summary = write_field_report(
            args.logs, args.out, camera_record=args.camera_record, scenario=args.scenario,
            rate_hz=args.rate,
        )  # fmt: skip
    except ReportError as e:
        raise UsageError(str(e)) from None
    print(comparison_table(summary, None))
    print(f"overlap frames on the drones' believed positions: {summary['believed_overlap_frames']}")
    if "camera" in summary:
        c = summary["camera"]
        print(
            f"overlap frames on the camera's measurements: {c['overlap_frames']} of {c['frames']} "
            f"frames ({c['frames_two_or_more']} with two or more drones measured); pairs "
            f"{c['pairs'] or 'none'}"
        )
    print(f"metrics and figures in {args.out}/")
    return 0
