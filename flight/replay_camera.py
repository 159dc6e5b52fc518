"""``python -m flight.replay_camera``: publish camera measurements as the edge server will.

Two sources, one output (``<prefix>/drones/<id>/measurement``, the version-2 payload of
``flight._wire``, docs/mqtt.md):

* ``--scenario FILE --seed N`` (or the paper's scenario): fly the scenario in the simulator with
  camera feedback and publish every measurement its camera model made (pixel noise, missed
  frames, drones measured only while detectable), at the pace of their frames;
* ``--file FILE``: a recording, one payload (JSON object) per line, republished in order at
  the pace of their stamps (malformed lines are reported with their number and skipped).

``--speed`` divides the pace (0: as fast as possible); ``--now`` moves the stamps to today's
clock (the first frame at the time of publishing), as a live edge server stamps them.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from flight._state import CameraMeasurement
from flight._wire import WireError, check_prefix, decode_measurement, default_prefix
from flight.errors import UsageError
from flight.scenario import Scenario, load_scenario


def measurements_from_scenario(scenario: Scenario, seed: int) -> list[CameraMeasurement]:
    """Every measurement the simulator's camera model makes flying ``scenario`` with ``seed``
    (camera feedback on), in frame order; the stamps are simulated seconds from the first
    frame (the one of the drones hovering at their starts)."""
    from flight.sim import simulate_run

    sim = dataclasses.replace(scenario.sim, camera_feedback=True)
    run = simulate_run(dataclasses.replace(scenario, sim=sim), seed, record=True)
    made = sorted(run.measurements, key=lambda m: (m.stamp, m.drone_id))
    first = made[0].stamp if made else 0.0
    return [dataclasses.replace(m, stamp=m.stamp - first) for m in made]


def measurements_from_file(path: Path) -> tuple[list[CameraMeasurement], list[str]]:
    """The measurements of a recording (one payload per line) and a note per refused line."""
    out: list[CameraMeasurement] = []
    refused: list[str] = []
    try:
        lines = path.read_bytes().splitlines()
    except OSError as e:
        raise UsageError(f"cannot read {path}: {e.strerror}") from None
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            out.append(decode_measurement(line))
        except WireError as e:
            refused.append(f"{path}:{number}: {e}")
    return out, refused


async def _publish(host: str, port: int, prefix: str, measurements: list[CameraMeasurement],
                   speed: float, offset: float) -> int:
    import aiomqtt

    from flight.bus import publish_measurements

    async with aiomqtt.Client(host, port, identifier=f"vlc-replay-camera-{time.monotonic_ns()}"
                              ) as client:
        return await publish_measurements(client, prefix, measurements, speed=speed,
                                          stamp_offset_s=offset)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flight.replay_camera",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--broker", default="mqtt://127.0.0.1:1883",
                    help="mqtt://HOST[:PORT] (default mqtt://127.0.0.1:1883)")
    ap.add_argument("--topic-prefix", default=default_prefix(), help="default vlc/default")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--scenario", type=Path, help="scenario TOML (default: the paper's)")
    src.add_argument("--file", type=Path, help="a recording: one measurement payload per line")
    ap.add_argument("--seed", type=int, default=0, help="the simulated run's seed (default 0)")
    ap.add_argument("--speed", type=float, default=1.0, help="pace divisor; 0: at once")
    ap.add_argument("--now", action="store_true", help="stamp the first frame with today's clock")
    args = ap.parse_args(argv)
    from flight.bus import BrokerConfig, BrokerConfigError

    try:
        config = BrokerConfig.from_url(args.broker)
        prefix = check_prefix(args.topic_prefix)
        if not args.speed >= 0:
            raise UsageError(f"--speed must be >= 0, got {args.speed}")
        if args.file is not None:
            measurements, refused = measurements_from_file(args.file)
            for note in refused:
                print(f"replay_camera: skipped {note}", file=sys.stderr)
        else:
            scenario = load_scenario(args.scenario) if args.scenario else Scenario()
            measurements = measurements_from_scenario(scenario, args.seed)
    except (BrokerConfigError, UsageError, ValueError) as e:
        print(f"replay_camera: error: {e}", file=sys.stderr)
        return 2
    offset = time.time() - measurements[0].stamp if args.now and measurements else 0.0
    sent = asyncio.run(_publish(config.host, config.port, prefix, measurements, args.speed,
                                offset))
    print(f"{sent} measurements published on {prefix}/drones/<id>/measurement")
    return 0


if __name__ == "__main__":
    sys.exit(main())
