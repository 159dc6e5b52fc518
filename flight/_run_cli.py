"""Options and dispatch of ``flight run`` (one drone's mission runner) and ``flight demo``.

Everything a user types is checked before anything connects: a bad destination, camera pose,
broker option or connection URL is refused at once with a message naming the value and what is
allowed (exit code 2).
"""

from __future__ import annotations

import argparse
import asyncio
import importlib
import logging
import math
import os
import signal
import sys
import threading
from collections.abc import Coroutine
from pathlib import Path
from typing import Any

from flight._led import check_led_source
from flight.errors import UsageError
from flight.scenario import (
    GeodeticPose,
    Scenario,
    camera_with_pose,
    check_destination,
    load_scenario,
)
from led_tx.modulations import DEFAULT_MODULATION, Modulation
from sitl.conventions import DRONE_IDS
from sitl.gnss import GnssErrorModel, GnssModelError

DEFAULT_BROKER = "mqtt://127.0.0.1:1883"
#: SIGINT/SIGTERM: the runner exits within this (flight.runner.STOP_BOUND_S, hard exit here).
STOP_BOUND_S = 10.0
#: The LED modulations, the default first.
_MODULATIONS = sorted((m.value for m in Modulation), key=lambda v: v != DEFAULT_MODULATION)


def _number(kind: str, allowed: str, lo: float, hi: float, *, integer: bool = False) -> Any:
    def parse(text: str) -> float:
        try:
            v = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{kind} {text!r} is not a number; allowed: {allowed}"
            ) from None
        if not (math.isfinite(v) and lo <= v <= hi):
            raise argparse.ArgumentTypeError(f"{kind} {text!r} is out of range; allowed: {allowed}")
        return v

    return parse


def add_run_parser(sub: Any) -> None:
    p = sub.add_parser(
        "run",
        help="fly one drone: the positioning algorithm on PX4 through MAVSDK, peers over MQTT",
        description="Fly one drone to --dest (camera frame, metres) with the positioning "
        "algorithm, sharing its position with the other drones over MQTT. Exit code 0 only when "
        "the drone reached its destination and held or landed as asked; 2 refused input or "
        "destination, 3 vehicle not found, 4 broker unreachable, 5 vehicle refused, "
        "6 failsafe took over, 7 stopped before arrival, 8 other vehicle failure, "
        "9 landing commanded but the vehicle never reported itself on the ground and disarmed, "
        "10 the broker stayed lost and --link-loss land or rtl ended the mission. "
        "docs/runner.md lists every fault, what the drone does, and its exit code.",
    )
    p.add_argument(
        "--drone-id",
        type=_number("drone id", f"a whole number from {DRONE_IDS[0]} to {DRONE_IDS[1]}",
                     *DRONE_IDS, integer=True),
        required=True,
        help="this drone's id (= MAVLink system id; PX4 SITL instance N-1)",
    )
    p.add_argument(
        "--dest",
        metavar="X,Y,Z",
        help="destination in the camera frame, metres (+y along the optical axis, +z "
        "up), e.g. 3,5,4; may come from --scenario's [[drones]] instead",
    )
    p.add_argument(
        "--connect",
        metavar="URL",
        help="MAVSDK connection URL (default udpin://0.0.0.0:<14540+N-1>, where PX4 "
        "SITL instance N-1 sends)",
    )
    p.add_argument(
        "--led-port",
        metavar="PORT",
        help="serial port of the LED controller (Arduino UNO): stream data as VLC symbols "
        "while flying; a missing or failing controller is reported, never stops the flight",
    )
    p.add_argument(
        "--led-data",
        metavar="FILE|telemetry",
        help="what the LEDs send: a file's bytes, over and over, or 'telemetry' (the drone's "
        "own state once a second; the default with --led-port)",
    )
    p.add_argument(
        "--led-modulation",
        choices=_MODULATIONS,
        metavar="|".join(_MODULATIONS),
        help=f"the LEDs' modulation (default {DEFAULT_MODULATION.value}, what edge decode "
        "expects by default; pilot: the older one, decode it with edge decode --modulation "
        "pilot); only with --led-port",
    )
    p.add_argument(
        "--system-id",
        type=int,
        metavar="ID",
        help="MAVLink system id of this drone's autopilot (default: the drone id on the "
        "default SITL port, where PX4 instance N-1 has MAV_SYS_ID N; any autopilot with "
        "--connect, as a companion computer sees only its own)",
    )
    p.add_argument(
        "--broker",
        default=DEFAULT_BROKER,
        metavar="URL",
        help=f"MQTT broker, mqtt://HOST:PORT or mqtts://HOST:PORT (default {DEFAULT_BROKER})",
    )
    p.add_argument("--username", help="broker user name")
    p.add_argument("--password-file", type=Path, help="file holding the broker password")
    p.add_argument("--tls-ca", type=Path, help="CA certificate (PEM) for mqtts://")
    p.add_argument("--topic-prefix", help="topic prefix (default vlc/<swarm>)")
    p.add_argument("--swarm", default="default", help="swarm name in the default prefix")
    p.add_argument(
        "--camera",
        metavar="LAT,LON,ALT,HEADING[,PITCH]",
        help="the camera's geodetic pose: degrees, metres AMSL of the optical centre, "
        "optical-axis heading in degrees clockwise from north, optional pitch up",
    )
    p.add_argument("--scenario", type=Path, help="scenario TOML (camera, drones, planner)")
    p.add_argument(
        "--speed",
        type=_number("speed", "a number in (0, 15] m/s", 1e-3, 15.0),
        help="cruise speed, m/s (default 1)",
    )
    p.add_argument(
        "--rate",
        type=_number("rate", "a number in (2, 100] Hz", 2.001, 100.0),
        default=20.0,
        help="control loop rate, Hz (default 20)",
    )
    p.add_argument(
        "--takeoff-alt",
        type=_number("takeoff altitude", "1 to 120 m", 1.0, 120.0),
        help="take off to this height above home, m (default: the destination's)",
    )
    p.add_argument(
        "--on-arrival",
        choices=("hold", "land"),
        default="hold",
        help="hold at the destination (default) or land there",
    )
    p.add_argument(
        "--hold-for",
        type=_number("hold time", "0 to 86400 s", 0.0, 86400.0),
        metavar="SECONDS",
        help="finish after holding this long (default: until SIGINT/SIGTERM)",
    )
    p.add_argument(
        "--log",
        type=Path,
        metavar="PATH",
        help="write every tick (own state, peers, mode, command) as JSON lines",
    )
    p.add_argument(
        "--connect-timeout",
        type=_number("timeout", "1 to 600 s", 1.0, 600.0),
        default=30.0,
        help="seconds to find the vehicle (default 30)",
    )
    p.add_argument(
        "--broker-timeout",
        type=_number("timeout", "1 to 600 s", 1.0, 600.0),
        default=10.0,
        help="seconds to reach the broker (default 10)",
    )
    p.add_argument(
        "--land-timeout",
        type=_number("timeout", "10 to 600 s", 10.0, 600.0),
        default=120.0,
        help="seconds from commanding LAND until the vehicle must report itself on the ground "
        "and disarmed, else exit code 9 (default 120)",
    )
    p.add_argument(
        "--link-loss",
        choices=("hover", "land", "rtl"),
        default="land",
        help="what to do once the broker has been lost for --link-loss-after seconds (it hovers "
        "first in any case): hover on, land straight down (default: where peers expect an "
        "orphan to go), or PX4's return to launch; land and rtl end with exit code 10",
    )
    p.add_argument(
        "--link-loss-after",
        type=_number("link-loss time", "1 to 600 s", 1.0, 600.0),
        default=15.0,
        metavar="SECONDS",
        help="seconds without the broker before --link-loss applies (default 15)",
    )
    p.add_argument(
        "--peer-lost-after",
        type=_number("peer-lost time", "0.5 to 60 s", 0.5, 60.0),
        default=5.0,
        metavar="SECONDS",
        help="a peer silent this long is flown around as an obstacle at its last position and "
        "its descent column (default 5)",
    )
    p.add_argument(
        "--leftover-after",
        type=_number("leftover age", "5 to 86400 s", 5.0, 86400.0),
        default=600.0,
        metavar="SECONDS",
        help="a peer state older than this (by its sender's stamp) that nobody refreshes is a "
        "leftover of another mission: ignored and counted (default 600)",
    )
    p.add_argument(
        "--fence-margin",
        type=_number("fence margin", "0.5 to 100 m", 0.5, 100.0),
        default=3.0,
        metavar="METRES",
        help="the camera-frame fence: the box around the take-off column top and the "
        "destination, widened by this (default 3)",
    )
    p.add_argument(
        "--ceiling",
        type=_number("ceiling", "1 to 120 m", 1.0, 120.0),
        metavar="METRES",
        help="altitude ceiling above home (default: the mission's highest point plus the "
        "fence margin)",
    )
    p.add_argument(
        "--gnss-sigma",
        metavar="H[,V]",
        help="the GNSS receiver's 1-sigma error in metres, horizontal per axis and vertical "
        "(default V: half of H), a bias wandering over 60 s: shared with every state, so that "
        "the planners widen this drone's area by it (default: none shared)",
    )
    p.add_argument(
        "--camera-feedback",
        action="store_true",
        help="fuse the camera's measurements of this drone (<prefix>/drones/<id>/measurement, "
        "from edge serve) with GNSS: the image fixes the bearing, GNSS the depth; the corrected "
        "position and its smaller sigma are shared (needs --gnss-sigma)",
    )
    p.add_argument(
        "--camera-max-age",
        type=_number("measurement age", "0.05 to 5 s", 0.05, 5.0),
        default=0.5,
        metavar="SECONDS",
        help="a camera measurement older than this is not used: GNSS alone (default 0.5)",
    )
    p.add_argument(
        "--inject-gnss-error",
        metavar="H[,V]",
        help="TESTING ONLY, for SITL on a simulator whose GNSS has no error of its own (PX4 "
        "SIH): add a consumer receiver's error (a bias of this sigma in metres wandering over "
        "60 s, as python -m sitl up --gnss-bias) to every fix the vehicle reports; never on a "
        "real drone",
    )
    p.add_argument(
        "--camera-frames",
        type=_number("camera frames", "a whole number from 1 to 100", 1, 100, integer=True),
        default=10,
        metavar="N",
        help="how many of the drone's latest camera measurements the fusion takes at once "
        "(the camera's noise averaged, the GNSS drift since the frame predicted); 1: the "
        "latest alone (default 10)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="only the final message")
    p.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="also show MAVSDK's own log (its debug and info lines)",
    )


def add_demo_parser(sub: Any) -> None:
    from flight import _demo

    _demo.add_parser(sub)


def add_camera_pose_parser(sub: Any) -> None:
    p = sub.add_parser(
        "camera-pose",
        help="share the camera's geodetic pose with the swarm (a retained message on the broker)",
        description="Publish the camera's pose, retained, on <prefix>/camera/pose: every "
        "`flight run` without --camera or a scenario pose takes it from there. Run it once per "
        "camera set-up (the broker keeps it until replaced or --clear; a broker without "
        "persistence forgets it when it restarts).",
    )
    p.add_argument("--camera", metavar="LAT,LON,ALT,HEADING[,PITCH]",
                   help="the camera's geodetic pose, as for flight run --camera")  # fmt: skip
    p.add_argument("--clear", action="store_true", help="remove the shared pose instead")
    p.add_argument("--broker", default=DEFAULT_BROKER, metavar="URL")
    p.add_argument("--username")
    p.add_argument("--password-file", type=Path)
    p.add_argument("--tls-ca", type=Path)
    p.add_argument("--topic-prefix")
    p.add_argument("--swarm", default="default")


def cmd_camera_pose(args: argparse.Namespace) -> int:
    import time

    import aiomqtt

    from flight._wire import CameraPoseMessage, camera_topic, encode_camera_pose
    from flight.bus import BrokerConfig, BrokerConfigError

    prog = "flight camera-pose"
    try:
        if args.clear == bool(args.camera):
            raise UsageError("give --camera LAT,LON,ALT,HEADING[,PITCH] or --clear")
        broker = BrokerConfig.from_url(
            args.broker, username=args.username, password_file=args.password_file,
            tls_ca=args.tls_ca, topic_prefix=args.topic_prefix, swarm=args.swarm,
        )  # fmt: skip
        payload = b""
        if args.camera:
            pose = parse_camera(args.camera)
            payload = encode_camera_pose(CameraPoseMessage(
                pose.lat_deg, pose.lon_deg, pose.alt_amsl_m, pose.heading_deg, pose.pitch_deg,
                time.time(),
            ))  # fmt: skip
    except (UsageError, BrokerConfigError, ValueError) as exc:
        print(f"{prog}: refused: {exc}", file=sys.stderr)
        return 2
    topic = camera_topic(broker.prefix)

    async def publish() -> None:
        ca = None if broker.tls_ca is None else str(broker.tls_ca)
        tls = aiomqtt.TLSParameters(ca_certs=ca) if broker.tls else None
        async with aiomqtt.Client(
            broker.host, broker.port, username=broker.username, password=broker.password,
            tls_params=tls, timeout=5.0,
        ) as client:  # fmt: skip
            await client.publish(topic, payload, qos=1, retain=True, timeout=5.0)

    try:
        asyncio.run(publish())
    except (aiomqtt.MqttError, OSError, TimeoutError) as exc:
        print(f"{prog}: cannot publish to {broker.url}: {exc}", file=sys.stderr)
        return 4
    what = "cleared" if args.clear else f"shared: {args.camera}"
    print(f"{prog}: camera pose on {broker.url} {topic} {what}")
    return 0


def dispatch(args: argparse.Namespace) -> int:
    if args.command == "run":
        return cmd_run(args)
    if args.command == "camera-pose":
        return cmd_camera_pose(args)
    if args.command == "demo":
        from flight import _demo

        return _demo.cmd_demo(args)
    raise AssertionError(args.command)


# --------------------------------------------------------------------------------------------
# flight run
# --------------------------------------------------------------------------------------------


def parse_camera(text: str) -> GeodeticPose:
    parts = text.split(",")
    if len(parts) not in (4, 5):
        raise UsageError(
            f"--camera {text!r} must be LAT,LON,ALT,HEADING[,PITCH] (degrees, degrees, metres "
            "AMSL, degrees clockwise from north, degrees up), e.g. 35.6833,139.4833,60,0"
        )
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise UsageError(
            f"--camera {text!r} must be numbers LAT,LON,ALT,HEADING[,PITCH]"
        ) from None
    return GeodeticPose(*values)


def _camera_and_pose(
    args: argparse.Namespace, scenario: Scenario
) -> tuple[Any, GeodeticPose | None]:
    """The camera model and its pose: --camera, else the scenario's [camera.geodetic], else
    None (the runner takes the pose shared on the broker, or refuses)."""
    if args.camera:
        pose: GeodeticPose | None = parse_camera(args.camera)
    elif scenario.geodetic_given:
        pose = scenario.geodetic
    else:
        return scenario.camera, None
    assert pose is not None
    return camera_with_pose(scenario.camera, pose)


def build_runner_config(args: argparse.Namespace) -> tuple[Any, Any, str]:
    """Check every option; returns (RunnerConfig, BrokerConfig, connection URL)."""
    from flight.bus import BrokerConfig, BrokerConfigError
    from flight.runner import RunnerConfig, flight_params
    from flight.vehicle import default_connection_url

    scenario = load_scenario(args.scenario) if args.scenario else Scenario()
    camera, pose = _camera_and_pose(args, scenario)
    params = flight_params(scenario.planner, args.rate, args.speed)
    if args.dest is not None:
        dest = check_destination(camera, params, args.dest)
    else:
        spec = next((d for d in scenario.drones if d.drone_id == args.drone_id), None)
        if spec is None:
            raise UsageError(
                "no destination: give --dest X,Y,Z (metres, camera frame), or a --scenario "
                f"whose [[drones]] list drone {args.drone_id}"
            )
        dest = check_destination(camera, params, ",".join(repr(c) for c in spec.destination))
    try:
        broker = BrokerConfig.from_url(
            args.broker, username=args.username, password_file=args.password_file,
            tls_ca=args.tls_ca, topic_prefix=args.topic_prefix, swarm=args.swarm,
        )  # fmt: skip
    except BrokerConfigError as exc:
        raise UsageError(str(exc)) from None
    url = args.connect or default_connection_url(args.drone_id)
    led_data: str | Path = "telemetry"
    if args.led_data is not None:
        if args.led_port is None:
            raise UsageError("--led-data needs --led-port (the LED controller's serial port)")
        try:
            led_data = check_led_source(args.led_data)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    if args.led_modulation is not None and args.led_port is None:
        raise UsageError("--led-modulation needs --led-port (the LED controller's serial port)")
    config = RunnerConfig(
        drone_id=args.drone_id,
        destination=dest,
        camera=camera,
        pose=pose,
        params=params,
        rate_hz=args.rate,
        takeoff_alt_m=args.takeoff_alt,
        on_arrival=args.on_arrival,
        hold_for_s=args.hold_for,
        connect_timeout_s=args.connect_timeout,
        broker_timeout_s=args.broker_timeout,
        land_timeout_s=args.land_timeout,
        log_path=args.log,
        led_port=args.led_port,
        led_data=led_data,
        led_modulation=args.led_modulation,
        link_loss=args.link_loss,
        link_loss_after_s=args.link_loss_after,
        peer_lost_after_s=args.peer_lost_after,
        leftover_after_s=args.leftover_after,
        area=(
            (scenario.area.x_m, scenario.area.y_m, scenario.area.height_m)
            if scenario.area_given
            else None
        ),
        fence_margin_m=args.fence_margin,
        ceiling_m=args.ceiling,
        receiver=None if args.gnss_sigma is None else parse_gnss_sigma(args.gnss_sigma),
        camera_feedback=args.camera_feedback,
        camera_max_age_s=args.camera_max_age,
        injected_gnss_error=(
            None if args.inject_gnss_error is None
            else parse_gnss_sigma(args.inject_gnss_error, "--inject-gnss-error")
        ),
        camera_frames=args.camera_frames,
    )
    try:
        config.validate()
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    return config, broker, url


def parse_gnss_sigma(text: str, option: str = "--gnss-sigma") -> GnssErrorModel:
    """``H[,V]`` (metres) as the receiver model of ``flight simulate --gnss-bias``: a bias
    of that sigma wandering over 60 s, followed by the estimator with a 1 s lag."""
    parts = text.split(",")
    try:
        values = [float(v) for v in parts]
    except ValueError:
        values = []
    if not 1 <= len(values) <= 2 or not all(math.isfinite(v) and 0 < v <= 100 for v in values):
        raise UsageError(
            f"{option} {text!r} is not H or H,V: one or two numbers of metres in (0, 100]"
        )
    try:
        return GnssErrorModel.from_bias(values[0], values[1] if len(values) > 1 else None,
                                        smoothing_s=1.0)  # fmt: skip
    except GnssModelError as exc:
        raise UsageError(f"{option} {text!r}: {exc}") from None


def _quiet_mavsdk() -> None:
    """Keep MAVSDK's debug and info lines (one per heartbeat found, status text...) off the
    operator's terminal; its warnings and errors still show."""
    import mavsdk

    def handle(level: Any, message: str, file: str | None, line: int) -> bool:
        return bool(level < mavsdk.LogLevel.WARN)  # True: swallowed

    mavsdk.log_subscribe(handle)


def cmd_run(args: argparse.Namespace) -> int:
    from flight.bus import MqttStateBus
    from flight.vehicle import MavsdkVehicle

    prog = f"flight run [drone {args.drone_id}]"
    try:
        config, broker, url = build_runner_config(args)
        system_id = args.system_id
        if system_id is None and args.connect is None:
            system_id = args.drone_id
        if system_id is not None and not 1 <= system_id <= 255:
            raise ValueError(
                f"--system-id must be a MAVLink system id in [1, 255], got {system_id}"
            )
        vehicle = MavsdkVehicle(url, system_id=system_id, telemetry_rate_hz=config.rate_hz)
        event_loop_name()  # a bad FLIGHT_EVENT_LOOP is refused here, before anything connects
    except (UsageError, ValueError) as exc:
        print(f"{prog}: refused: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format=f"{prog}: %(message)s")  # fmt: skip
    if not args.verbose:
        _quiet_mavsdk()

    def say(text: str) -> None:
        if not args.quiet:
            print(f"flight run: {text}", file=sys.stderr, flush=True)  # text names the drone

    async def main() -> int:
        from flight.runner import MissionRunner

        stop = asyncio.Event()
        loop = asyncio.get_running_loop()

        def on_signal() -> None:
            if not stop.is_set():
                stop.set()
                _exit_hard_after(STOP_BOUND_S, prog)

        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, on_signal)
        bus = MqttStateBus.from_config(config.drone_id, broker)
        say(
            f"drone {config.drone_id}: vehicle {url}, broker {broker.url}, destination "
            f"{config.destination}"
        )
        if (injected := config.injected_gnss_error) is not None:
            say(
                f"drone {config.drone_id}: TESTING: GNSS error injected into every fix "
                f"(bias sigma {injected.bias_sigma_h_m:g} m horizontal, "
                f"{injected.bias_sigma_v_m:g} m vertical)"
            )
        outcome = await MissionRunner(config, vehicle, bus, say=say).run(stop)
        stream = sys.stdout if outcome.code == 0 else sys.stderr
        print(f"flight run: {outcome.message}", file=stream, flush=True)
        # Done: the vehicle is safe and the log closed. Leave now, without waiting for the
        # event loop's executor threads (one stuck in MAVSDK or a serial port would hold the
        # exit for ever: issue 10, finding 7).
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(int(outcome.code))

    code = run_event_loop(main())
    # Once the outcome is printed nothing may hold the exit (a thread of the executor stuck in
    # MAVSDK or a serial port would make the interpreter wait for it): leave now.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _exit_hard_after(seconds: float, prog: str) -> None:
    """After a stop request: end the process at ``seconds`` whatever still runs (issue 10,
    finding 7). The vehicle then gets no more setpoints, so PX4's offboard-loss failsafe takes
    it out of offboard if the runner could not."""

    def fire() -> None:
        print(f"{prog}: the stop did not complete within {seconds:g} s: exiting now; the "
              "vehicle gets no more setpoints (PX4's offboard-loss failsafe takes over)",
              file=sys.stderr, flush=True)  # fmt: skip
        os._exit(7)

    timer = threading.Timer(seconds, fire)
    timer.daemon = True
    timer.start()


#: ``FLIGHT_EVENT_LOOP=asyncio`` runs the runner on asyncio's own loop even where uvloop is.
EVENT_LOOP_ENV = "FLIGHT_EVENT_LOOP"


def event_loop_name() -> str:
    """``uvloop`` where it is installed (and not turned off), else ``asyncio``.

    Raises:
        ValueError: ``FLIGHT_EVENT_LOOP`` is set to something other than auto, uvloop or
            asyncio (a typo must not silently pick the other loop).
    """
    choice = os.environ.get(EVENT_LOOP_ENV, "").strip().lower()
    if choice not in ("", "auto", "uvloop", "asyncio"):
        raise ValueError(
            f"{EVENT_LOOP_ENV} must be auto, uvloop or asyncio, got {os.environ[EVENT_LOOP_ENV]!r}"
        )
    if choice == "asyncio":
        return "asyncio"
    try:
        importlib.import_module("uvloop")
    except ImportError:
        return "asyncio"
    return "uvloop"


def run_event_loop(main: Coroutine[Any, Any, int]) -> int:
    """Run a runner's coroutine on uvloop where it is installed, else on asyncio's loop.

    A hovering runner's event loop turns about 200 times a second (the peers' states, its own
    publication, the tick); uvloop's C loop spends about a fifth less CPU per runner on that
    than asyncio's pure-Python one (docs/runner.md, BENCHMARKS.md). Nothing in the runner
    depends on which loop runs it.
    """
    if event_loop_name() == "uvloop":
        uvloop = importlib.import_module("uvloop")
        return int(uvloop.run(main))
    return asyncio.run(main)


__all__ = [
    "add_camera_pose_parser",
    "add_demo_parser",
    "add_run_parser",
    "build_runner_config",
    "cmd_camera_pose",
    "cmd_run",
    "dispatch",
    "event_loop_name",
    "parse_camera",
    "run_event_loop",
]
