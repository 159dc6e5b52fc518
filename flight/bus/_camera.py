"""The camera's measurements on MQTT: what a runner keeps of them, and how they are sent.

The edge server (or ``python -m flight.replay_camera``, or a test) publishes one payload per
identified drone and frame on ``<prefix>/drones/<id>/measurement`` (``flight._wire``). A runner
subscribes to its own drone's topic and hands every message to a :class:`MeasurementTable`,
which refuses and counts what is malformed, keeps the latest measurement per drone, and never
raises for anything a sender can send. ``MeasurementTable.latest(drone_id)`` is the measurement
:func:`flight.estimate.fuse` takes, ``recent(drone_id)`` the latest few that
:func:`flight.estimate.fuse_recent` takes.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from flight._state import CameraMeasurement
from flight._wire import (
    DropReason,
    WireError,
    decode_measurement,
    encode_measurement,
    measurement_topic,
    parse_measurement_topic,
)

_log = logging.getLogger(__name__)

KEPT_PER_DRONE = 100
"""How many of each drone's latest measurements a table keeps (``recent``): 5 s at 20 Hz,
ten times the fusion's age bound."""


@dataclass(slots=True)
class MeasurementStats:
    """Counters of one measurement subscriber. Every message lands in exactly one."""

    received: int = 0
    """Measurements accepted (the newest of their drone)."""
    older: int = 0
    """Measurements older (by frame time) than the one held for their drone, ignored."""
    dropped_malformed: int = 0
    dropped_oversized: int = 0
    dropped_non_finite: int = 0
    dropped_version: int = 0
    dropped_id_mismatch: int = 0
    dropped_bad_topic: int = 0
    dropped_stale_seq: int = 0

    def count_drop(self, reason: DropReason) -> None:
        name = f"dropped_{reason.value}"
        setattr(self, name, getattr(self, name) + 1)

    @property
    def dropped(self) -> int:
        return sum(getattr(self, f"dropped_{r.value}") for r in DropReason)

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


class MeasurementTable:
    """The latest camera measurement of each drone, fed with raw (topic, payload) messages."""

    def __init__(self, prefix: str, stats: MeasurementStats | None = None) -> None:
        self._prefix = prefix
        self.stats = stats if stats is not None else MeasurementStats()
        self._latest: dict[int, CameraMeasurement] = {}
        self._recent: dict[int, deque[CameraMeasurement]] = {}

    def handle(self, topic: str, payload: bytes) -> CameraMeasurement | None:
        """Take one message; return the measurement if it is accepted. Never raises."""
        try:
            drone_id = parse_measurement_topic(self._prefix, topic)
            m = decode_measurement(bytes(payload))
            if m.drone_id != drone_id:
                raise WireError(
                    DropReason.ID_MISMATCH,
                    f"measurement of drone {m.drone_id} on the topic of drone {drone_id}",
                )
        except WireError as exc:
            self.stats.count_drop(exc.reason)
            _log.debug("dropped a measurement on %r: %s", topic, exc)
            return None
        held = self._latest.get(drone_id)
        if held is not None and m.stamp < held.stamp:
            self.stats.older += 1
            return None
        self._latest[drone_id] = m
        kept = self._recent.get(drone_id)
        if kept is None:
            kept = self._recent[drone_id] = deque(maxlen=KEPT_PER_DRONE)
        kept.append(m)
        self.stats.received += 1
        return m

    def latest(self, drone_id: int) -> CameraMeasurement | None:
        """The newest accepted measurement of ``drone_id``, or None."""
        return self._latest.get(drone_id)

    def recent(self, drone_id: int, count: int) -> list[CameraMeasurement]:
        """The ``count`` newest accepted measurements of ``drone_id`` (at most
        ``KEPT_PER_DRONE``), oldest first; empty if none."""
        kept = self._recent.get(drone_id)
        if not kept or count < 1:
            return []
        return list(kept)[-count:]


async def publish_measurements(
    client: Any,
    prefix: str,
    measurements: Iterable[CameraMeasurement],
    *,
    speed: float = 1.0,
    stamp_offset_s: float = 0.0,
) -> int:
    """Publish ``measurements`` (in frame order) through an ``aiomqtt.Client``, each at its
    frame time plus the edge server's latency as a replay sees it: the first goes at once, the
    others as far apart as their stamps (divided by ``speed``; 0: as fast as possible).
    ``stamp_offset_s`` is added to every stamp (a recording's times to today's clock).
    Returns how many were published."""
    if not (speed >= 0):
        raise ValueError(f"speed must be >= 0, got {speed!r}")
    count = 0
    t0_wall = time.monotonic()
    t0_stamp: float | None = None
    for m in measurements:
        if t0_stamp is None:
            t0_stamp = m.stamp
        if speed > 0:
            wait = (m.stamp - t0_stamp) / speed - (time.monotonic() - t0_wall)
            if wait > 0:
                await asyncio.sleep(wait)
        if stamp_offset_s:
            m = dataclasses.replace(m, stamp=m.stamp + stamp_offset_s)
        await client.publish(measurement_topic(prefix, m.drone_id), encode_measurement(m), qos=0)
        count += 1
    return count
