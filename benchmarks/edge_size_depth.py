"""How well the edge server's measured image size could fix a drone's depth (issue 11).

The camera fixes a drone's bearing; its depth stays GNSS's (about 1 m off), which is what costs
the camera-fed planner its detours (BENCHMARKS.md). The measurement also carries the size of
the drone's image; this compares it with the true size, from a closed-loop flight's own files:

    .venv/bin/python -m pytest tests/flight_sitl/test_camera_loop.py -k builtin --basetemp DIR
    .venv/bin/python benchmarks/edge_size_depth.py DIR/test_edge_serve_on_the_streame0

Per drone: the measured size over the true diameter of its sphere in the image (the truth
sampled nearest the frame's stamp), and the depth the size gives once scaled by that ratio's
median (a calibration a real drone would need), against the true depth. Prints the figures and,
with ``--json``, writes them.
"""

from __future__ import annotations

import argparse
import bisect
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tests.flight_sitl._harness import CAMERA, DRONE_RADIUS_M  # noqa: E402


def _lines(path: Path) -> list[dict[str, Any]]:
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def analyse(run: Path) -> dict[str, dict[str, float]]:
    truth = _lines(run / "truth.jsonl")
    ticks = [r for r in _lines(run / "drone1.jsonl") if "mono" in r and "t" in r]
    # The truth is stamped by the monotonic clock, the measurements by the wall clock: the
    # runner's ticks carry both.
    offset = float(np.median([float(r["t"]) - float(r["mono"]) for r in ticks]))
    stamps = [float(s["mono"]) + offset for s in truth]
    rows: dict[int, list[tuple[float, float, float]]] = {}
    for m in _lines(run / "edge_record.jsonl"):
        if m.get("kind") != "measurement":
            continue
        k = bisect.bisect_left(stamps, float(m["stamp"]))
        if not 0 < k < len(stamps):
            continue
        drone = int(m["id"])
        p = np.asarray(truth[k]["pos"], dtype=float)[drone - 1]
        _, radius_px = CAMERA.project(p, DRONE_RADIUS_M)
        size = float(m["size"][0])
        rows.setdefault(drone, []).append((size, 2.0 * float(radius_px), float(p[1])))
    out: dict[str, dict[str, float]] = {}
    for drone, vals in sorted(rows.items()):
        a = np.asarray(vals)
        ratio = a[:, 0] / a[:, 1]
        scale = float(np.median(ratio))
        depth_from_size = a[:, 2] * scale / ratio
        err = np.abs(depth_from_size - a[:, 2])
        out[str(drone)] = {
            "measurements": float(len(a)),
            "size_ratio_median": scale,
            "size_ratio_p10": float(np.percentile(ratio, 10)),
            "size_ratio_p90": float(np.percentile(ratio, 90)),
            "depth_min_m": float(a[:, 2].min()),
            "depth_max_m": float(a[:, 2].max()),
            "depth_error_median_m": float(np.median(err)),
            "depth_error_p90_m": float(np.percentile(err, 90)),
        }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a closed-loop test's directory")
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args()
    figures = analyse(args.run)
    for drone, f in figures.items():
        print(
            f"drone {drone}: {f['measurements']:.0f} measurements at {f['depth_min_m']:.1f} to "
            f"{f['depth_max_m']:.1f} m; measured size / true {f['size_ratio_median']:.3f} "
            f"(p10 {f['size_ratio_p10']:.3f}, p90 {f['size_ratio_p90']:.3f}); depth from the "
            f"size, so scaled: error median {f['depth_error_median_m']:.2f} m, "
            f"p90 {f['depth_error_p90_m']:.2f} m"
        )
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1) + "\n")


if __name__ == "__main__":
    main()
