"""The camera in the loop on the stand-in (issue 11): the vehicles' GNSS biased like a consumer
receiver (1 m horizontal, 0.5 m vertical, wandering over 60 s; their truth true), the camera's
measurements made from the stand-in's truth through the camera model (detectable drones only,
1 px of noise, 0.1 s latency, 5 % of frames missed) and published on the broker as the edge
server does, the runners fusing them with their GNSS. Judged on the truth.

Only the built-in backend: PX4's reported position cannot be biased this way, and against PX4
the harness records PX4's own estimate, not a truth the camera could film.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.flight_sitl._harness import CAMERA, CameraFeed, Field, modes_flown
from tests.flight_sitl._tolerances import AT_DESTINATION_M
from tests.mqtt_broker import MosquittoBroker

pytestmark = pytest.mark.slow

# The crossing along the nearer drone's line of sight that test_swarm.py flew until session 7
# (both runners started at once; docs/camera_loop.md's figures are of it): drone 1 from y = 4
# to 7 at 0.25 m/s, its image fixed, drone 2 across the whole image at y = 10 through it.
NEAR_START, NEAR_DEST = (0.0, 4.0, 0.5), (0.0, 7.0, 0.875)
FAR_START, FAR_DEST = (4.5, 10.0, 1.25), (-4.5, 10.0, 1.25)

FEEDBACK = ("--gnss-sigma", "1.0", "--camera-feedback")


def _image_px(p: np.ndarray | tuple[float, float, float]) -> np.ndarray:
    return np.asarray(CAMERA.to_pixels(CAMERA.normalised(np.asarray(p, dtype=float))))


async def test_crossing_with_biased_gnss_and_camera_feedback_has_no_overlap_on_the_truth(
    mosquitto: MosquittoBroker, tmp_path: Path
) -> None:
    # The crossing along the nearer drone's line of sight, where a depth error is largest and
    # a bearing error overlaps soonest.
    async with Field(mosquitto, tmp_path, [NEAR_START, FAR_START], gnss_bias_m=1.0) as field:
        assert field.swarm is not None
        async with CameraFeed(field) as feed:
            near = await field.start_runner(1, NEAR_DEST, "--hold-for", "1", "--speed", "0.25",
                                            *FEEDBACK)  # fmt: skip
            far = await field.start_runner(2, FAR_DEST, "--hold-for", "1", *FEEDBACK)
            assert await near.wait(150) == 0, near.output()
            assert await far.wait(150) == 0, far.output()
        # The stand-in's GNSS was off: each vehicle's estimate against its truth.
        offsets = [
            np.hypot(*(np.subtract(v.model.estimated_ned()[0].tup(), v.model.true_ned()[0].tup())
                       [:2]))
            for v in field.swarm.vehicles
        ]  # fmt: skip
    assert max(offsets) > 0.3, offsets
    assert feed.published > 100
    assert field.overlap_frames() == [], field.min_clearance_px()
    assert len(field.flying_samples()) > 40  # they did fly together
    assert "DETOUR" in modes_flown(near) or "WAIT" in modes_flown(far)
    for runner, dest in ((near, NEAR_DEST), (far, FAR_DEST)):
        summary = runner.summary()
        camera = summary["camera"]
        assert camera is not None
        fly = [t for t in runner.ticks() if t["phase"] == "fly"]
        corrected = [t for t in fly if t["source"] == "camera"]
        assert len(corrected) > 0.9 * len(fly), (len(corrected), len(fly))
        assert camera["measurements"]["dropped_malformed"] == 0
        # Arrived where the camera sees its destination: within the destination tolerance and
        # PX4's hover sway (AT_DESTINATION_M) across the line of sight, in the image; the depth
        # is GNSS's, so along the line of sight it may be a metre off.
        at_end = field.position(runner.drone_id)
        off_px = float(np.hypot(*(_image_px(at_end) - _image_px(dest))))
        allowed_px = AT_DESTINATION_M / dest[1] * CAMERA.intrinsics.fx_px
        assert off_px < allowed_px, (runner.drone_id, off_px, allowed_px, at_end)
