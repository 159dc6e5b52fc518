"""The closed loop of issues 11 and 12: runners fly with GNSS biased like a consumer receiver
(the stand-in's reported positions off by about 1 m, wandering; the truth true), the synthetic
camera films the vehicles' truth, Debian's ffmpeg streams it to loopback UDP, ``edge serve``
reads the stream, identifies the drones by their LEDs' telemetry and publishes measurements on
the flight's broker, and the runners fuse them with their GNSS (``flight run --camera-feedback``);
judged on the truth, and ``flight report`` turns the runners' logs and the edge record into the
paper's table.

Until the camera has identified a drone, its own GNSS alone is too uncertain for its position
(1 m at 4 to 9 m from the camera), so it hovers; it flies once the server's measurements of it
arrive.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.flight_sitl._camera_loop import SCENARIO, SIZE, LiveCamera, Measurement
from tests.flight_sitl._harness import CAMERA, REPO, Field
from tests.mqtt_broker import MosquittoBroker

pytestmark = pytest.mark.slow

# Drone 1 (nearer) flies slowly along its line of sight (about 27 s); drone 2 (farther)
# crosses the image through drone 1's image (about 30 s). Each hovers until the server has
# identified it (its panels send its id alone until then, about 5 s of video a message; on a
# loaded machine the video runs slower than the wall clock), so both are filmed flying for
# tens of seconds after. Which ends first depends on when each was identified; the one that
# ended holds on its own GNSS, and the other passes it.
FEEDBACK = ("--gnss-sigma", "1.0", "--camera-feedback")
WIRE_PER_FRAME_PX = CAMERA.intrinsics.width_px / SIZE[0]  # measurements are in CAMERA's pixels
NEAR_START, NEAR_DEST = (0.0, 4.0, 1.5), (0.0, 6.0, 2.25)
FAR_START, FAR_DEST = (4.0, 9.0, 3.4), (-2.0, 9.0, 3.4)


async def test_edge_serve_on_the_streamed_truth_identifies_the_flying_drones_and_measures_them(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    # On PX4 the runners add the bias to PX4's fixes (--inject-gnss-error), PX4 SIH has none.
    async with Field(
        mosquitto, tmp_path, [NEAR_START, FAR_START], backend=backend, gnss_bias_m=1.0
    ) as field:
        camera = LiveCamera(field, [1, 2])
        await asyncio.to_thread(camera.start)
        try:
            near = await field.start_runner(
                1, NEAR_DEST, "--hold-for", "2", "--speed", "0.08", *FEEDBACK
            )
            far = await field.start_runner(
                2, FAR_DEST, "--hold-for", "2", "--speed", "0.2", *FEEDBACK
            )
            assert await near.wait(240) == 0, near.output()
            assert await far.wait(240) == 0, far.output()
        finally:
            summary = await asyncio.to_thread(camera.stop)
        # Judged while a runner still flew: once both had ended, their vehicles hold in the
        # autopilot's own HOLD and nobody keeps their images apart (on PX4 SIH a vehicle
        # lurched 0.9 m within 3 s of its runner's end, and two ended drones touched;
        # docs/camera_loop.md, "Once every runner has ended").
        last_runner = max(near.ticks()[-1]["mono"], far.ticks()[-1]["mono"])
        overlap = field.overlap_frames(until=last_runner)
        assert overlap == [], field.min_clearance_px(until=last_runner)
        assert len(field.flying_samples()) > 200  # they flew together for 10 s and more
        # The runners flew on the server's measurements: from the server's first measurement
        # of it on, each shared camera-corrected positions for most of its flight, not once.
        # (When that first measurement comes is the server's. With telemetry and the id by
        # turns from the start, the farther drone was identified 34 to 120 s into the flight;
        # with the id alone until the camera has named a drone, both were at about 6 to 7 s.)
        for runner in (near, far):
            flying = [t for t in runner.ticks() if t["phase"] == "fly"]
            first = next((k for k, t in enumerate(flying) if t.get("source") == "camera"), None)
            assert first is not None, f"drone {runner.drone_id} never flew on the camera"
            after = flying[first:]
            on_camera = [t for t in after if t.get("source") == "camera"]
            assert len(after) > 200, (runner.drone_id, len(after))  # 10 s and more
            assert len(on_camera) > 0.8 * len(after), (len(on_camera), len(after))
        # Once drone 1's runner had ended (its vehicle holding on its own GNSS, which wanders),
        # drone 2 placed it where the camera saw it on most of its ticks, not by its last state
        # (docs/camera_loop.md, "Peers that stopped talking").
        ended_at = near.ticks()[-1]["mono"]
        later = [t for t in far.ticks() if t["phase"] == "fly" and t["mono"] > ended_at + 1.0]
        if later:
            placed = [t for t in later if 1 in t.get("camera_placed", [])]
            assert len(placed) > 0.5 * len(later), (len(placed), len(later))

    assert summary, camera.server_output()[-3000:]
    assert camera.frames_rendered > 600, camera.frames_rendered
    # Both drones identified by the telemetry their own panels sent, and no other id.
    measured = camera.measurements()
    ids = {m.drone_id for m in measured}
    assert ids == {1, 2}, (ids, json.dumps(summary)[:2000])
    # Every measurement is of the drone it names: near where that drone truly was in the frame
    # it names (the server numbers frames by the stream's timestamps, so its frame n is the
    # camera's frame n + offset), and nearer to it than to the other. Judged by frame, not by
    # wall clock: on a loaded machine a frame reached the server more than a second after it
    # was rendered, and a hovering PX4 vehicle moves 14 px in that time.
    centres = camera.truth_centres()
    offset = camera.frame_offset(measured, centres)

    def nearest(m: Measurement, drone_id: int) -> float:
        k = m.frame + offset
        frames = centres[drone_id][max(k - 1, 0) : k + 2]  # a frame either side: rounding
        d = np.hypot(*(frames - np.asarray(m.centre_px)).T)
        return float(np.nanmin(d)) if np.isfinite(d).any() else math.inf

    wrong = []
    errors = []
    for m in measured:
        own, other = nearest(m, m.drone_id), nearest(m, 3 - m.drone_id)
        errors.append(own)
        if not (own <= 3 * m.sigma_px + 2.0 * WIRE_PER_FRAME_PX and own < other):
            wrong.append((m, own, other))
    assert len(measured) > 300  # measured through much of the flight, not once
    latencies = sorted(x for m in measured if (x := camera.latency_s(m, offset)) is not None)
    errors.sort()
    print(f"frame offset {offset}; error to the frame's truth p50 {errors[len(errors) // 2]:.1f}"
          f" px, max {errors[-1]:.1f} px; render to server p50 "
          f"{latencies[len(latencies) // 2]:.3f} s, max {latencies[-1]:.3f} s")  # fmt: skip
    assert not wrong, (offset, wrong[:5])

    # flight report: the paper's table from the runners' logs and the edge record.
    out = tmp_path / "report"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run(
        [sys.executable, "-m", "flight.cli", "report", "--logs", str(near.log), str(far.log)]
        + ["--camera-record", str(camera.record), "--scenario", str(SCENARIO)]
        + ["--out", str(out)],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["drones"] == 2
    assert metrics["camera_overlap_frames"] == 0
    assert metrics["camera"]["frames_two_or_more"] > 0  # both filmed together, apart
    assert "overlap frames on the drones' believed positions: 0" in proc.stdout, proc.stdout
