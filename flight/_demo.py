"""``flight demo``: the whole swarm in SITL on the paper's scenario, then a report.

On a fresh machine: an embedded Mosquitto (Debian's ``mosquitto`` on a free loopback port with
a temporary configuration) unless ``--broker`` is given; N headless vehicles (the built-in
PX4-compatible simulator, or real PX4 SITL with ``--px4-dir``), each spawned on the ground
below its drone's start position; N ``flight run`` processes, one per drone, each taking off to
its start height and flying to its destination, holding there :data:`DEMO_HOLD_S` and ending
its mission itself (``--hold-for``: it hands over to PX4's HOLD at a moment the drone is slow at
its destination). Once every runner has ended (at ``--max-time`` the rest are stopped by
SIGTERM) a report is written from the vehicles' ground truth: trajectories, the camera's image
over time and the metrics of ``flight simulate`` (overlap frames, arrived, added distance, wait
time).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from flight._mosquitto import MosquittoBroker, find_mosquitto
from flight._state import Mode
from flight.camera import Camera
from flight.errors import UsageError
from flight.frames import CameraFrame
from flight.overlap import overlap_matrix
from flight.scenario import DroneSpec, Scenario, load_scenario


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "demo",
        help="the whole swarm in SITL: broker, vehicles, one runner per drone, then a report",
        description="Fly the paper's scenario (random starts and destinations in a 6 m area) with "
        "one `flight run` per drone against headless vehicles, and write a report from their "
        "ground truth.",
    )
    p.add_argument("--drones", type=int, default=None, help="number of drones (default 8)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random scenario (default 0)")
    p.add_argument("--scenario", type=Path, help="scenario TOML (camera, area, drones, planner)")
    p.add_argument("--broker", help="use this MQTT broker instead of starting one")
    p.add_argument("--px4-dir", help="fly real PX4 SITL from this build (default $PX4_DIR unset: "
                   "the built-in simulator)")  # fmt: skip
    p.add_argument("--speed", type=float, default=None, help="cruise speed m/s (default 1)")
    p.add_argument("--rate", type=float, default=20.0, help="control rate Hz (default 20)")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="report folder")
    p.add_argument("--max-time", type=float, default=180.0,
                   help="stop the flight after this many seconds (default 180)")  # fmt: skip
    p.add_argument(
        "--ready-delay",
        type=float,
        default=5.0,
        help="built-in vehicles: seconds from boot to ready (default 5, as PX4)",
    )
    p.add_argument(
        "--local-port-base",
        type=int,
        default=14580,
        help="built-in vehicles: instance k binds this+k (default 14580, as PX4)",
    )
    p.add_argument(
        "--remote-port-base",
        type=int,
        default=14540,
        help="built-in vehicles: instance k sends to this+k (default 14540, as PX4)",
    )


# --------------------------------------------------------------------------------------------
# The embedded broker
# --------------------------------------------------------------------------------------------


class EmbeddedBroker(MosquittoBroker):
    """The demo's broker: anonymous, no persistence, on a free loopback port, configured in a
    temporary folder, logging to ``log_path``, in a session of its own (the demo's Ctrl-C is
    the demo's to handle)."""

    def __init__(self, log_path: Path) -> None:
        self.binary = find_mosquitto()  # refused at once, before anything starts
        self._dir = tempfile.TemporaryDirectory(prefix="flight-demo-mqtt-")
        super().__init__(Path(self._dir.name), verbose=False, log_path=log_path,
                         new_session=True)

    def start(self, timeout_s: float = 10.0, *, port_wait_s: float = 5.0) -> None:
        try:
            super().start(timeout_s, port_wait_s=port_wait_s)
        except RuntimeError:
            raise UsageError(f"the embedded mosquitto did not start; see {self.log_path}") from None

    def close(self) -> None:
        self.stop()
        self._dir.cleanup()


# --------------------------------------------------------------------------------------------
# Ground truth and its evaluation
# --------------------------------------------------------------------------------------------


@dataclass
class Truth:
    """Vehicle positions over time in the camera frame, as the simulator (or PX4) reported."""

    times: np.ndarray  # (T,) seconds
    walls: np.ndarray  # (T,) wall clock (time.time()) when sampled
    positions: np.ndarray  # (T, N, 3)
    modes: list[list[str]]  # (T, N) PX4 flight modes
    in_air: np.ndarray  # (T, N) bool


def read_truth(path: Path, frame: CameraFrame, n: int) -> Truth:
    """Read the built-in simulator's ``--truth`` JSON lines (a torn last line is skipped)."""
    times, walls, positions, modes, in_air = [], [], [], [], []
    with path.open(encoding="utf-8") as handle:
        for line in handle:
            try:
                sample = json.loads(line)
            except json.JSONDecodeError:
                continue
            vehicles = sorted(sample["vehicles"], key=lambda v: v["sys_id"])[:n]
            if len(vehicles) < n:
                continue
            times.append(float(sample["t"]))
            walls.append(float(sample["wall"]))
            positions.append([frame.from_geodetic(v["lat"], v["lon"], v["alt"]) for v in vehicles])
            modes.append([v["mode"] for v in vehicles])
            in_air.append([v["landed_state"] != "ON_GROUND" for v in vehicles])
    return Truth(np.array(times), np.array(walls), np.array(positions).reshape(-1, n, 3), modes,
                 np.array(in_air, dtype=bool).reshape(-1, n))  # fmt: skip


#: How long each runner holds its destination before it ends its mission (``--hold-for``).
#: Each ends by itself, at a moment its drone is slow at its destination: stopped all at once
#: by SIGTERM instead, on PX4 a runner caught mid-sway (PX4's hold swings about 0.7 m) had at
#: most the stop's 2 s to find one, and its vehicle ended 1.1 to 1.2 m away (session 13).
DEMO_HOLD_S = 3.0

#: How near its destination a vehicle must end, on ground truth, to count as arrived: the
#: runner's 0.3 m arrival tolerance plus the largest hover sway recorded on PX4 v1.16 SIH
#: (0.64 m from its mean, tests/data/px4/figures.json), which the stand-in reproduces.
DEMO_ARRIVAL_M = 1.0


def evaluate_flight(
    truth: Truth,
    drones: Sequence[DroneSpec],
    camera: Camera,
    logs: Sequence[list[dict[str, Any]]],
    *,
    seed: int,
    rate_hz: float,
    arrival_m: float = DEMO_ARRIVAL_M,
) -> Any:
    """A :class:`flight.sim.RunResult` from ground truth, judged like ``flight simulate``.

    Overlap is judged with the true drone radius and no margin on the samples at which every
    drone is in the air and none is still taking off (the climb from the ground is excused,
    as the simulator excuses start-up overlaps). A drone arrived if its runner reached its
    destination and its vehicle ended within ``arrival_m`` of it. Detours and waits come from
    the runners' logs; the flown distance is the path length of the vehicle between the start
    and the end of its planned flight, sampled at 2 Hz (it includes the hover wander of a SIH
    vehicle, a few centimetres per second).
    """
    from flight.sim import RunResult

    n = len(drones)
    t = truth.times
    flying = truth.in_air.all(axis=1) & np.array(
        [all(m != "TAKEOFF" for m in row) for row in truth.modes], dtype=bool
    )
    overlaps = np.zeros((t.size, n, n), dtype=bool)
    for k in np.nonzero(flying)[0]:
        p = truth.positions[k]
        if (p[:, 1] > 0).all():
            overlaps[k] = overlap_matrix(p, camera, 0.12, 0.0)
    overlap_frames = int(sum(bool(np.triu(o, 1).any()) for o in overlaps))
    flown = np.zeros(n)
    straight = np.zeros(n)
    detoured = np.zeros(n, dtype=bool)
    waited = np.zeros(n)
    arrived = np.zeros(n, dtype=bool)
    for i, log in enumerate(logs):
        ticks = [r for r in log if "phase" in r]
        fly = [r for r in ticks if r["phase"] == "fly"]
        detoured[i] = any(r["mode"] == Mode.DETOUR for r in fly)
        waited[i] = sum(1 for r in fly if r["mode"] == Mode.WAIT) / rate_hz
        reached = any(r["phase"] == "hold" for r in ticks) or any(
            r.get("kind") == "summary" and r.get("arrived") for r in log
        )
        if fly:
            # The planned flight's wall-clock span (runners and simulator share the clock).
            t0, t1 = fly[0]["t"], fly[-1]["t"]
            sel = (truth.walls >= t0) & (truth.walls <= t1)
            path = truth.positions[sel, i, :]
            if path.shape[0] > 1:
                step = max(1, int(round(path.shape[0] / max((t1 - t0) * 2.0, 1.0))))
                sub = np.vstack([path[::step], path[-1:]])
                flown[i] = float(np.linalg.norm(np.diff(sub, axis=0), axis=1).sum())
                straight[i] = float(np.linalg.norm(path[-1] - path[0]))
        end = truth.positions[-1, i] if t.size else np.full(3, np.nan)
        arrived[i] = (
            reached and float(np.linalg.norm(end - np.array(drones[i].destination))) <= arrival_m
        )
    return RunResult(
        seed=seed,
        policy="paper",
        drones=tuple(drones),
        dt_s=float(np.median(np.diff(t))) if t.size > 1 else 0.1,
        times=t - (t[0] if t.size else 0.0),
        positions=truth.positions,
        modes=[],  # PX4 flight modes are not the planner's; the runners' logs hold those
        overlap_frames=overlap_frames,
        overlap_pairs=overlaps,
        arrived=arrived,
        blocked=np.zeros(n, dtype=bool),
        deadlock=not bool(arrived.all()),
        flown_m=flown,
        straight_m=straight,
        detoured=detoured,
        wait_s=waited,
        sim_seconds=float(t[-1] - t[0]) if t.size else 0.0,
        end_positions=truth.positions[-1] if t.size else np.zeros((n, 3)),
    )


# --------------------------------------------------------------------------------------------
# flight demo
# --------------------------------------------------------------------------------------------


def _scenario(args: argparse.Namespace) -> tuple[Scenario, tuple[DroneSpec, ...], Any]:
    from flight.runner import flight_params
    from flight.scenario import random_drones

    scenario = load_scenario(args.scenario) if args.scenario else Scenario()
    params = flight_params(scenario.planner, args.rate, args.speed)
    # Drawn with the runner's margins, so that the starts and destinations are far enough
    # apart for drones that wander and report with a delay.
    scenario = dataclasses.replace(scenario, planner=params)
    if scenario.drones:
        if args.drones is not None and args.drones != len(scenario.drones):
            raise UsageError(f"--drones {args.drones} contradicts the scenario's "
                                f"{len(scenario.drones)} drones")  # fmt: skip
        drones = scenario.drones
    else:
        n = args.drones if args.drones is not None else scenario.sim.drones
        if not 1 <= n <= 64:
            raise UsageError(f"--drones {n} is not allowed: 1 to 64")
        drones = random_drones(scenario, n, np.random.default_rng(args.seed))
    return scenario, drones, params


def cmd_demo(args: argparse.Namespace) -> int:  # noqa: C901 - the demo's one linear flow: launch, fly, judge, report
    from flight.report import comparison_table, write_plots
    from flight.sim import Evaluation
    from sitl import Geodetic, launch

    scenario, drones, params = _scenario(args)
    camera, pose = scenario.camera, scenario.geodetic
    if camera.pose.pitch_deg != pose.pitch_deg:
        pose = dataclasses.replace(pose, pitch_deg=camera.pose.pitch_deg)
    frame = CameraFrame(pose)
    ground = pose.alt_amsl_m - camera.pose.height_m
    spawns = [Geodetic(*frame.ground_below(d.start, ground)) for d in drones]
    px4_dir = args.px4_dir or os.environ.get("PX4_DIR") or None
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    run_dir = out / "sitl"
    truth_path = (out / "truth.jsonl").resolve()
    truth_path.unlink(missing_ok=True)
    n = len(drones)
    print(f"flight demo: {n} drones, seed {args.seed}, "
          f"{'PX4 SITL' if px4_dir else 'built-in simulator'}; report in {out}/")  # fmt: skip

    broker: EmbeddedBroker | None = None
    recorder: _GcsRecorder | None = None
    procs: list[subprocess.Popen[bytes]] = []
    handles: list[IO[bytes]] = []
    try:
        if args.broker:
            broker_url = args.broker
        else:
            broker = EmbeddedBroker(out / "mosquitto.log")
            broker.start()
            broker_url = broker.url
        print(f"  broker {broker_url}")
        if px4_dir:
            recorder = _GcsRecorder(truth_path, n)
            recorder.start()
            state, warnings = launch.up_px4(n, px4_dir=px4_dir, starts=spawns, run_dir=run_dir)
        else:
            state, warnings = launch.up_builtin(
                n, starts=spawns, run_dir=run_dir, truth=truth_path,
                local_port_base=args.local_port_base, remote_port_base=args.remote_port_base,
                ready_delay_s=args.ready_delay, extra_args=["--truth-hz", "20"],
            )  # fmt: skip
        for w in warnings:
            print(f"  warning: {w}", file=sys.stderr)
        # The swarm takes the camera's pose from the broker, as in the field (flight
        # camera-pose, docs/runner.md): no runner is given --camera.
        share = subprocess.run(
            [sys.executable, "-m", "flight.cli", "camera-pose", "--broker", broker_url,
             "--camera", f"{pose.lat_deg},{pose.lon_deg},{pose.alt_amsl_m},"
                         f"{pose.heading_deg},{pose.pitch_deg}"],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
        if share.returncode != 0:
            raise RuntimeError(f"could not share the camera pose: {share.stderr.strip()}")
        print(f"  {n} vehicles ready; camera pose shared on the broker; starting {n} runners")
        logs_dir = out / "runners"
        logs_dir.mkdir(exist_ok=True)
        for k, d in enumerate(drones):
            log = logs_dir / f"drone{d.drone_id}.jsonl"
            log.unlink(missing_ok=True)
            height = float(camera.height_above_ground(np.array(d.start)))
            argv = [
                sys.executable, "-m", "flight.cli", "run",
                "--drone-id", str(d.drone_id),
                "--dest=" + ",".join(f"{c:.4f}" for c in d.destination),
                "--connect", state.endpoints[k].url,
                "--broker", broker_url,
                "--takeoff-alt", f"{max(1.0, height):.3f}",
                "--rate", f"{args.rate:g}",
                "--speed", f"{params.speed_mps:g}",
                "--log", str(log),
                "--hold-for", f"{DEMO_HOLD_S:g}",
            ]  # fmt: skip
            if args.scenario:
                argv += ["--scenario", str(args.scenario)]
            handle = (logs_dir / f"drone{d.drone_id}.out").open("wb")
            handles.append(handle)
            procs.append(subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=handle,
                                          stderr=subprocess.STDOUT))  # fmt: skip
        t0 = time.monotonic()
        logs = [logs_dir / f"drone{d.drone_id}.jsonl" for d in drones]
        while time.monotonic() - t0 < args.max_time:
            if all(p.poll() is not None for p in procs):
                break
            time.sleep(0.5)
        else:
            print(f"  time limit {args.max_time:g} s reached", file=sys.stderr)
        time.sleep(1.0)  # one more second of everybody holding in the record
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        codes = []
        for p in procs:
            try:
                codes.append(p.wait(30))
            except subprocess.TimeoutExpired:
                p.kill()
                codes.append(p.wait())
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        for h in handles:
            h.close()
        with contextlib.suppress(Exception):
            launch.down(run_dir)
        if recorder is not None:
            recorder.stop()
        if broker is not None:
            broker.close()

    records = [_read_log(log) for log in logs]
    truth = read_truth(truth_path, frame, n)
    run = evaluate_flight(truth, drones, camera, records, seed=args.seed, rate_hz=args.rate)
    evaluation = Evaluation([run], "paper", args.seed)
    summary = evaluation.summary()
    summary["backend"] = "px4" if px4_dir else "builtin"
    summary["exit_codes"] = {str(d.drone_id): c for d, c in zip(drones, codes, strict=True)}
    summary["judged_from"] = "PX4 estimate (GCS link)" if px4_dir else "simulator ground truth"
    summary["drones_spec"] = [dataclasses.asdict(d) for d in drones]
    (out / "metrics.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    figures = write_plots(evaluation, out, camera, None, run)
    print(comparison_table(summary, None))
    print(
        f"  exit codes: {' '.join(f'{d.drone_id}:{c}' for d, c in zip(drones, codes, strict=True))}"
    )
    print(f"  metrics: {out / 'metrics.json'}; figures: {', '.join(f.name for f in figures)}")
    ok = all(c == 0 for c in codes) and bool(run.arrived.all()) and run.overlap_frames == 0
    return 0 if ok else 1


def _read_log(path: Path) -> list[dict[str, Any]]:
    out = []
    with contextlib.suppress(OSError), path.open(encoding="utf-8") as handle:
        for line in handle:
            with contextlib.suppress(json.JSONDecodeError):
                out.append(json.loads(line))
    return out


class _GcsRecorder:
    """Against real PX4: listen where every instance's ground-station link sends (UDP 14550)
    and write what PX4 reports (GLOBAL_POSITION_INT, HEARTBEAT, EXTENDED_SYS_STATE) in the
    built-in simulator's truth format. PX4 SIH keeps its true state internal; its estimate is
    the closest record a test can read.

    Each record is flushed as it is written, and :meth:`latest` gives the last one in memory:
    a reader that follows the flight (a SITL test's judge, the synthetic camera filming it)
    must see where the vehicles are now. Left to the file's buffer, records reached a reader
    in bursts about 1.3 s apart, so the filmed drones jumped by up to 1.6 m between frames
    and the edge server's tracks lost them."""

    def __init__(self, path: Path, n: int, port: int = 14550) -> None:
        import threading

        self.path = path
        self.n = n
        self.port = port
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._latest: dict[str, Any] | None = None
        self._thread = threading.Thread(target=self._run, name="gcs-recorder", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def latest(self) -> dict[str, Any] | None:
        """The last record written (``t``, ``wall``, ``vehicles``), or None before the first."""
        with self._lock:
            return self._latest

    def _run(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        from sitl import FlightMode, encode_custom_mode

        names = {encode_custom_mode(m): m.value for m in FlightMode}

        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", self.port))
        sock.settimeout(0.1)
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        latest: dict[int, dict[str, Any]] = {}
        t0 = time.monotonic()
        next_write = t0
        with sock, self.path.open("w", encoding="utf-8") as out:
            while not self._stop.is_set():
                with contextlib.suppress(TimeoutError):
                    data = sock.recv(65536)
                    for msg in parser.parse_buffer(data) or []:
                        sid = msg.get_srcSystem()
                        if msg.get_srcComponent() != 1 or not 1 <= sid <= self.n:
                            continue
                        v = latest.setdefault(
                            sid,
                            {
                                "sys_id": sid,
                                "mode": "UNKNOWN",
                                "landed_state": "ON_GROUND",
                                "armed": False,
                            },
                        )
                        kind = msg.get_type()
                        if kind == "GLOBAL_POSITION_INT":
                            v.update(lat=msg.lat / 1e7, lon=msg.lon / 1e7, alt=msg.alt / 1e3)
                        elif kind == "HEARTBEAT":
                            v["armed"] = bool(msg.base_mode & 128)
                            v["mode"] = names.get(msg.custom_mode, "OTHER")
                        elif kind == "EXTENDED_SYS_STATE":
                            v["landed_state"] = {
                                1: "ON_GROUND",
                                2: "IN_AIR",
                                3: "TAKEOFF",
                                4: "LANDING",
                            }.get(msg.landed_state, "UNDEFINED")
                now = time.monotonic()
                if (
                    now >= next_write
                    and len(latest) == self.n
                    and all("lat" in v for v in latest.values())
                ):
                    next_write = now + 0.05
                    record = {
                        "t": now - t0,
                        "wall": time.time(),
                        "vehicles": [dict(v) for v in latest.values()],
                    }
                    out.write(json.dumps(record) + "\n")
                    out.flush()
                    with self._lock:
                        self._latest = record
