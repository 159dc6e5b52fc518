"""Several ``flight run`` processes sharing one broker: crossing paths, a broker outage, a runner
killed mid-flight, and malformed MQTT traffic. Overlap is judged from the vehicles' ground
truth (true drone radius, no margin), never from what the runners believe.
"""

from __future__ import annotations

import asyncio
import signal
from pathlib import Path

import aiomqtt
import numpy as np
import pytest

from tests.flight_sitl._harness import Field, distance, modes_flown
from tests.flight_sitl._tolerances import AT_DESTINATION_M, STILL_HOVERING_M
from tests.mqtt_broker import MosquittoBroker

pytestmark = pytest.mark.slow

# Drone 1 (nearer) flies slowly along its own line of sight, from y = 3 to y = 8 (z/y = 0.125
# throughout): its image stays in the middle of the picture, on drone 2's straight path, for
# the 40 s and more that 5 m take at 0.12 m/s, whatever its dynamics. Drone 2 (farther, y = 10)
# crosses the whole image at that image height. Its runner starts only once drone 1 flies, so
# drone 1 is neither on the ground nor arrived when drone 2 gets there: drone 2's start-up,
# take-off (PX4's vary by seconds: 9 to 13 s recorded) and the 3.5 m to the crossing take 15
# to 30 s, against the 40 s drone 1 still moves. The nearer detours, the farther waits.
NEAR_START, NEAR_DEST = (0.0, 3.0, 0.375), (0.0, 8.0, 1.0)
NEAR_SPEED_MPS = 0.12
FAR_START, FAR_DEST = (4.5, 10.0, 1.25), (-4.5, 10.0, 1.25)


async def test_two_drones_crossing_nearer_detours_farther_waits_no_overlap(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    async with Field(mosquitto, tmp_path, [NEAR_START, FAR_START], backend=backend) as field:
        near = await field.start_runner(
            1, NEAR_DEST, "--hold-for", "1", "--speed", f"{NEAR_SPEED_MPS:g}"
        )
        await field.wait_until(lambda: field.phase_reached(1, "fly"), 90, "drone 1 flying")
        far = await field.start_runner(2, FAR_DEST, "--hold-for", "1")
        assert await far.wait(120) == 0, far.output()
        assert await near.wait(180) == 0, near.output()  # 55 to 84 s after "fly" seen
        assert field.overlap_frames() == [], field.min_clearance_px()
        assert len(field.flying_samples()) > 40  # they did fly together
        assert "DETOUR" in modes_flown(near), modes_flown(near)
        assert "WAIT" in modes_flown(far), modes_flown(far)
        assert "WAIT" not in modes_flown(near)
        assert distance(field.position(1), NEAR_DEST) < AT_DESTINATION_M
        assert distance(field.position(2), FAR_DEST) < AT_DESTINATION_M


async def test_broker_killed_mid_flight_all_hover_and_resume_after_restart(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    # Both must still cruise when the broker dies, whatever the take-offs take (PX4's vary by
    # seconds): drone 2 starts first and crosses its 6 m slowly (40 s), drone 1 starts once
    # drone 2 flies and crosses at 0.3 m/s; the broker dies once both have left their starts.
    starts = [(-3.0, 5.0, 2.0), (-3.0, 7.0, 4.0)]
    dests = [(3.0, 5.0, 2.0), (3.0, 7.0, 4.0)]
    async with Field(mosquitto, tmp_path, starts, backend=backend) as field:
        second = await field.start_runner(2, dests[1], "--hold-for", "1", "--speed", "0.15")
        await field.wait_until(lambda: field.phase_reached(2, "fly"), 90, "drone 2 flying")
        first = await field.start_runner(1, dests[0], "--hold-for", "1", "--speed", "0.3")
        runners = [first, second]

        def both_cruising() -> bool:
            s = field.samples[-1] if field.samples else None
            return (
                s is not None
                and all(m == "OFFBOARD" for m in s.modes)
                and all(abs(s.positions[k][0] - starts[k][0]) > 0.5 for k in range(2))
            )

        await field.wait_until(both_cruising, 60, "both drones cruising")
        mosquitto.kill()
        killed_at = len(field.samples)
        await asyncio.sleep(4.0)
        # Hovering: from 1.5 s after the kill (0.5 s to notice, one period, braking) on,
        # neither vehicle moves more than its hover wander.
        outage = field.samples[killed_at + 30 :]
        assert len(outage) > 30
        for k in range(2):
            xs = np.array([s.positions[k] for s in outage])
            assert np.ptp(xs[:, 0]) < STILL_HOVERING_M, (k, np.ptp(xs[:, 0]))
            assert distance(xs[-1], dests[k]) > 0.8  # still on the way: it stopped, not arrived
        mosquitto.start()
        for r in runners:
            assert await r.wait(90) == 0, r.output()
        assert field.overlap_frames() == [], field.min_clearance_px()
        for k in range(2):
            assert distance(field.position(k + 1), dests[k]) < AT_DESTINATION_M
            ticks = runners[k].ticks()
            lost = [t for t in ticks if t["phase"] == "fly" and not t["bus_connected"]]
            assert lost, "the runner never noticed the broker was gone"
            # Every tick flown while the broker was lost commanded a hover.
            assert all(t["cmd_camera"] == [0.0, 0.0, 0.0] for t in lost)
            assert all("broker lost" in t["reason"] for t in lost)
            assert runners[k].summary()["bus"]["reconnects"] >= 1


async def test_one_runner_killed_the_other_keeps_clear_of_its_last_position(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    # Drone 2 takes off into drone 1's path across the image and climbs on very slowly, still
    # in that path; drone 1 is started once drone 2 flies, and drone 2's runner is killed as
    # soon as drone 1 flies, far before drone 1 gets to it (phases, not timing, order this).
    # Drone 2's vehicle stops (offboard loss, then PX4's failsafe) near its last published
    # position, and the broker publishes its last will.
    starts = [(-3.0, 5.0, 2.5), (0.2, 7.0, 3.5)]
    dests = [(3.0, 5.0, 2.5), (0.2, 7.0, 3.8)]
    async with Field(mosquitto, tmp_path, starts, backend=backend) as field:
        victim = await field.start_runner(2, dests[1], "--speed", "0.1")
        await field.wait_until(lambda: field.phase_reached(2, "fly"), 90, "drone 2 flying")
        survivor = await field.start_runner(1, dests[0], "--hold-for", "1", "--speed", "0.4")
        await field.wait_until(lambda: field.phase_reached(1, "fly"), 90, "drone 1 flying")
        assert field.position(1)[0] < -2.0  # drone 1 has not come near drone 2 yet
        victim.signal(signal.SIGKILL)
        killed_at = len(field.samples)
        killed_pos = field.position(2)
        await victim.wait(10)
        assert await survivor.wait(120) == 0, survivor.output()
        assert field.overlap_frames([1, 2]) == [], field.min_clearance_px([1, 2])
        assert distance(field.position(1), dests[0]) < AT_DESTINATION_M
        # It learnt live that drone 2 was gone and flew around it as an obstacle.
        ticks = [t for t in survivor.ticks() if t["phase"] == "fly"]
        offline = [t for t in ticks if any(p["id"] == 2 and not p["online"] for p in t["peers"])]
        assert offline, "drone 1 never saw drone 2 go offline"
        after = [t["mode"] for t in ticks if t["mono"] >= offline[0]["mono"]]
        assert "DETOUR" in after, set(after)
        # The orphan went to HOLD by itself (the offboard-loss action the runner set before
        # arming, COM_OBL_RC_ACT = Hold: PX4's default fell back to Descend, which drifted
        # 2.4 m on the way down) and stayed where its peers avoid it.
        after = field.samples[killed_at:]
        assert after[-1].modes[1] == "HOLD" and after[-1].in_air[1]
        assert max(distance(s.positions[1], killed_pos) for s in after) < STILL_HOVERING_M


async def test_malformed_mqtt_payloads_are_dropped_and_counted(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    async with Field(mosquitto, tmp_path, [(0.0, 5.0, 2.0)], backend=backend) as field:
        runner = await field.start_runner(1, (2.0, 5.0, 3.0), "--hold-for", "1")
        await field.wait_until(
            lambda: bool(field.samples) and field.samples[-1].modes[0] == "OFFBOARD",
            60, "drone 1 in offboard",
        )  # fmt: skip
        good = (
            b'{"v":1,"kind":"state","id":7,"session":"abc","seq":1,"stamp":1.0,'
            b'"pos":[0.0,5.0,2.0],"vel":[0.0,0.0,0.0],"dest":[0.0,5.0,2.0],'
            b'"mode":"CRUISE","online":true}'
        )
        topic = "vlc/default/drones/7/state"
        bad = {
            "malformed": (b"\xff\xfe not json", topic),
            "oversized": (b"{" + b" " * 5000 + b"}", topic),
            "version": (good.replace(b'"v":1', b'"v":9'), topic),
            "id_mismatch": (good, "vlc/default/drones/8/state"),
            "non_finite": (good.replace(b"5.0,2.0]", b"5.0,1e999]", 1), topic),
        }  # fmt: skip
        async with aiomqtt.Client(mosquitto.host, mosquitto.port) as client:
            for _ in range(3):
                for payload, topic in bad.values():
                    await client.publish(topic, payload, qos=1)
        assert await runner.wait(90) == 0, runner.output()
        stats = runner.summary()["bus"]
        for reason in bad:
            assert stats[f"dropped_{reason}"] >= 3, (reason, stats)
        assert stats["received"] == 0  # nothing bad became a peer
        assert distance(field.position(1), (2.0, 5.0, 3.0)) < AT_DESTINATION_M


async def test_a_drone_that_ended_holding_is_flown_around_and_freezes_nobody(
    mosquitto: MosquittoBroker, tmp_path: Path, backend: str
) -> None:
    # Issue 10, finding 2, as seen: drone 1 flown to (-2, 6, 2) with --hold-for 1 ends its
    # mission holding there (a real obstacle), its retained state left on the broker; then
    # drone 2's runner, on the same broker, must fly past it (the old runner held on every
    # tick: "state not finite: hold (drone 1)") without their images overlapping.
    starts = [(-2.0, 6.0, 1.5), (-3.5, 8.0, 2.2)]
    dests = [(-2.0, 6.0, 2.0), (0.5, 8.0, 2.8)]
    async with Field(mosquitto, tmp_path, starts, backend=backend) as field:
        first = await field.start_runner(1, dests[0], "--hold-for", "1")
        assert await first.wait(90) == 0, first.output()
        assert await field.mode_reported(1, "HOLD", 2.5) == "HOLD"
        second = await field.start_runner(2, dests[1], "--hold-for", "1")
        assert await second.wait(120) == 0, second.output()
        assert field.overlap_frames() == [], field.min_clearance_px()
        assert len(field.flying_samples()) > 40
        assert distance(field.position(2), dests[1]) < AT_DESTINATION_M
        ticks = [t for t in second.ticks() if t["phase"] == "fly"]
        assert not any("not finite" in (t["reason"] or "") for t in ticks)
        assert any(p["id"] == 1 and not p["online"] for t in ticks for p in t["peers"])
